//! A recorded dump replayed as the cloud would receive it: read, colour through a codec,
//! handed to the pipeline's stages by a decode thread.

use std::path::{Path, PathBuf};

use semlink_rgbd::color::{ColorCodec, H264Codec, H264Settings, JpegCodec};
use semlink_rgbd::tum::TumDump;
use semlink_rgbd::RgbdFrame;
use serde::Serialize;

use crate::codec::learned::{default_model_dir, LearnedRoundTrip, SHIPPED_MODELS};
use crate::localize::tracker::LostFrame;
use crate::{CloudError, CloudResult};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TrackCodec {
    /// The frames as recorded.
    Raw,
    /// JPEG-encoded and decoded, as a JPEG edge sends them.
    Jpeg,
    /// The learned codec: the model's edge half (ONNX, tract), the packed codeword
    /// grid, its decoder (libtorch) at `--snr-db`.
    Learned,
    /// H.264 (OpenH264) at `--h264-qp`, the replayed frames coded as one stream.
    H264,
}

/// H.264's settings for `--codec h264`.
#[derive(Debug, Clone, Copy, PartialEq, clap::Args)]
pub struct H264Args {
    /// H.264 quantizer, 0 (best) ..= 51 (smallest).
    #[arg(long, default_value_t = semlink_rgbd::color::h264::DEFAULT_QP)]
    pub h264_qp: u8,
    /// H.264: a keyframe every this many frames.
    #[arg(long, default_value_t = semlink_rgbd::color::DEFAULT_KEYFRAME_INTERVAL)]
    pub keyframe_interval: u32,
}

impl Default for H264Args {
    fn default() -> Self {
        let s = H264Settings::default();
        Self {
            h264_qp: s.qp,
            keyframe_interval: s.keyframe_interval,
        }
    }
}

/// The learned codec's settings for `--codec learned`.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct LearnedArgs {
    /// The learned codec's model directory (manifest.json, encoder.onnx,
    /// weights.safetensors); default: the first semantic model with SNR attention
    /// under models/codec.
    #[arg(long)]
    pub codec_model: Option<PathBuf>,
    /// Channel SNR the learned codec encodes and decodes at, in dB.
    #[arg(long, default_value_t = 20.0)]
    pub snr_db: f32,
    /// Rate-aware code choice, as `semlink-edge stream --rate-tolerance`: a cell
    /// takes a code the grid coder sends cheaply when it is within this many of
    /// the frame's mean quantization errors of its nearest (0: the nearest).
    #[arg(long, default_value_t = semlink_rgbd::color::codeword_choice::DEFAULT_RATE_TOLERANCE)]
    pub rate_tolerance: f32,
}

impl Default for LearnedArgs {
    fn default() -> Self {
        Self {
            codec_model: None,
            snr_db: 20.0,
            rate_tolerance: semlink_rgbd::color::codeword_choice::DEFAULT_RATE_TOLERANCE,
        }
    }
}

impl LearnedArgs {
    /// `--codec-model`, or the default under [`SHIPPED_MODELS`].
    pub fn model_dir(&self) -> CloudResult<PathBuf> {
        match &self.codec_model {
            Some(dir) => Ok(dir.clone()),
            None => default_model_dir(Path::new(SHIPPED_MODELS)),
        }
    }
}

enum Round {
    Raw,
    Jpeg(JpegCodec),
    Learned(Box<LearnedRoundTrip>),
    H264(Box<H264Codec>),
}

/// The colour round trip of one codec.
pub struct ColourPath {
    round: Round,
}

impl ColourPath {
    pub fn new(
        codec: TrackCodec,
        jpeg_quality: u8,
        learned: &LearnedArgs,
        h264: &H264Args,
    ) -> CloudResult<Self> {
        let round = match codec {
            TrackCodec::Raw => Round::Raw,
            TrackCodec::Jpeg => Round::Jpeg(
                JpegCodec::new(jpeg_quality).map_err(|e| CloudError::Internal(e.to_string()))?,
            ),
            TrackCodec::Learned => {
                let dir = learned.model_dir()?;
                let rt = LearnedRoundTrip::load(&dir, learned.snr_db)?
                    .with_rate_tolerance(learned.rate_tolerance)?;
                tracing::info!(model = %rt.model().model_id, dir = %dir.display(), snr_db = learned.snr_db, rate_tolerance = learned.rate_tolerance, "learned colour round trip");
                Round::Learned(Box::new(rt))
            }
            TrackCodec::H264 => Round::H264(Box::new(
                H264Codec::new(H264Settings {
                    qp: h264.h264_qp,
                    keyframe_interval: h264.keyframe_interval,
                })
                .map_err(|e| CloudError::Internal(e.to_string()))?,
            )),
        };
        Ok(Self { round })
    }

    pub fn apply(&mut self, frame: &mut RgbdFrame) -> CloudResult<()> {
        match &mut self.round {
            Round::Raw => {}
            Round::Jpeg(codec) => round_trip(codec, frame)?,
            Round::H264(codec) => round_trip(codec.as_mut(), frame)?,
            Round::Learned(rt) => frame.rgb = rt.apply(&frame.rgb)?,
        }
        Ok(())
    }
}

fn round_trip(codec: &mut dyn ColorCodec, frame: &mut RgbdFrame) -> CloudResult<()> {
    let payload = codec
        .encode(&frame.rgb)
        .map_err(|e| CloudError::Internal(e.to_string()))?;
    frame.rgb = codec
        .decode(&payload)
        .map_err(|e| CloudError::Internal(e.to_string()))?;
    Ok(())
}

/// How fast a dump is replayed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Pace {
    /// At the recorded frame rate, as a live camera delivers frames.
    Recorded,
    /// As fast as the stages take frames.
    Fast,
}

/// Replay speed for [`Pace::Recorded`]: 1 is the recorded rate, 0.5 half of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Speed(pub f64);

/// Which of a dump's frames a replay takes: every `stride`-th (a camera moving
/// `stride` times faster at the same frame rate), at most `limit` of them.
#[derive(Debug, Clone, Copy)]
pub struct FrameSelection {
    pub limit: Option<usize>,
    pub stride: usize,
}

impl FrameSelection {
    pub fn first(limit: Option<usize>) -> Self {
        Self { limit, stride: 1 }
    }

    /// Indices into a dump of `len` frames.
    pub fn indices(&self, len: usize) -> Vec<usize> {
        (0..len)
            .step_by(self.stride.max(1))
            .take(self.limit.unwrap_or(usize::MAX))
            .collect()
    }
}

/// Starts the decode thread over the frames at `indices`; `sink` gets each decoded frame
/// and returns false to stop. Unreadable frames are reported and skipped.
pub fn spawn_decoder(
    dump: TumDump,
    colour: ColourPath,
    indices: Vec<usize>,
    sink: impl FnMut(RgbdFrame) -> bool + Send + 'static,
) -> CloudResult<std::thread::JoinHandle<CloudResult<Vec<LostFrame>>>> {
    spawn_paced_decoder(dump, colour, indices, (Pace::Fast, Speed(1.0)), sink)
}

pub fn spawn_paced_decoder(
    dump: TumDump,
    mut colour: ColourPath,
    indices: Vec<usize>,
    (pace, speed): (Pace, Speed),
    mut sink: impl FnMut(RgbdFrame) -> bool + Send + 'static,
) -> CloudResult<std::thread::JoinHandle<CloudResult<Vec<LostFrame>>>> {
    std::thread::Builder::new()
        .name("decode".into())
        .spawn(move || -> CloudResult<Vec<LostFrame>> {
            // This thread stands in for the sensor, the edge and the link (it reads
            // the dump, registers it, runs the edge's encoder): below the stages'
            // priority, as on another machine, so that on a small server it reads
            // ahead while they wait and does not slow the frame they work on.
            super::priority::background_thread();
            let stamps = dump.associated_stamps();
            let mut unreadable = Vec::new();
            let started = std::time::Instant::now();
            let first = indices
                .first()
                .and_then(|&i| stamps.get(i))
                .map_or(0, |s| s.0);
            for i in indices.into_iter().filter(|&i| i < dump.len()) {
                if pace == Pace::Recorded {
                    let since_first = stamps.get(i).map_or(0, |s| s.0.saturating_sub(first));
                    let due =
                        std::time::Duration::from_secs_f64(since_first as f64 * 1e-9 / speed.0);
                    if let Some(wait) = due.checked_sub(started.elapsed()) {
                        std::thread::sleep(wait);
                    }
                }
                let mut frame = match dump.load(i) {
                    Ok(f) => f,
                    Err(e) => {
                        // A corrupt file is reported and the sequence goes on.
                        tracing::error!(frame = i, error = %e, "unreadable frame");
                        unreadable.push(LostFrame {
                            stamp_ns: stamps.get(i).map_or(0, |s| s.0),
                            why: format!("unreadable image file: {e}"),
                        });
                        continue;
                    }
                };
                colour.apply(&mut frame)?;
                if !sink(frame) {
                    break;
                }
            }
            Ok(unreadable)
        })
        .map_err(|e| CloudError::Internal(e.to_string()))
}

pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// A frame counter on a terminal, nothing otherwise.
pub fn frame_bar(show: bool, n: usize, what: &str) -> Option<indicatif::ProgressBar> {
    show.then(|| {
        let b = indicatif::ProgressBar::new(n as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(&format!(
                "{{bar:30}} {{pos}}/{{len}} frames {what}, {{per_sec}}, eta {{eta}}"
            ))
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    })
}
