//! Turning an RGB-D frame into a wire frame.

use std::time::Instant;

use semlink_proto::pb;
use semlink_proto::Intrinsics;
use semlink_rgbd::color::{ColorCodec, H264Codec, H264Settings, JpegCodec, RawColorCodec};

use semlink_rgbd::depth::DepthCodecKind;
use semlink_rgbd::RgbdFrame;

use crate::model::LocalModel;
use crate::quantize::LearnedColorCodec;
use crate::{EdgeError, EdgeResult};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ColorChoice {
    Jpeg,
    Raw,
    /// The learned semantic codec: the `[model]` encoder, VQ codeword indices.
    Learned,
    /// H.264 (OpenH264): what ROS users stream colour with.
    H264,
}

/// What a colour codec is built from: the choice, its settings, the frame size.
#[derive(Debug, Clone, Copy)]
pub struct ColorSettings<'a> {
    pub choice: ColorChoice,
    pub jpeg_quality: u8,
    pub h264_qp: u8,
    /// Inter-coded codecs (H.264, the learned codec's grids): a keyframe every this many frames.
    pub keyframe_interval: u32,
    pub width: u32,
    pub height: u32,
    /// Channel SNR the learned codec encodes for.
    pub snr_db: f32,
    /// The learned codec's rate-aware code choice (0: the nearest codes).
    pub rate_tolerance: f32,
    /// The verified encoder model; the learned codec needs one.
    pub model: Option<&'a LocalModel>,
}

pub fn make_color_codec(s: &ColorSettings<'_>) -> EdgeResult<Box<dyn ColorCodec>> {
    Ok(match s.choice {
        ColorChoice::Jpeg => Box::new(JpegCodec::new(s.jpeg_quality)?),
        ColorChoice::Raw => Box::new(RawColorCodec {
            width: s.width,
            height: s.height,
        }),
        ColorChoice::H264 => Box::new(H264Codec::new(H264Settings {
            qp: s.h264_qp,
            keyframe_interval: s.keyframe_interval,
        })?),
        ColorChoice::Learned => {
            let model = s.model.ok_or_else(|| {
                EdgeError::Config(
                    "encode.codec = \"learned\" needs an encoder model: set [model] id (or --model)".into(),
                )
            })?;
            Box::new(
                LearnedColorCodec::new(model, s.width, s.height, s.snr_db, s.rate_tolerance)?
                    .with_keyframe_interval(s.keyframe_interval),
            )
        }
    })
}

/// Per-frame encode cost, for the summary.
#[derive(Debug, Clone, Copy, Default)]
pub struct EncodeTiming {
    pub color_ms: f64,
    pub depth_ms: f64,
}

pub struct FrameEncoder {
    color: Box<dyn ColorCodec>,
    depth: DepthCodecKind,
    intrinsics: Intrinsics,
    snr_db: f32,
    /// The learned codec's model: id and manifest SHA-256, in every header.
    model: Option<(String, Vec<u8>)>,
    next_sequence: u64,
}

impl FrameEncoder {
    pub fn new(
        color: Box<dyn ColorCodec>,
        depth: DepthCodecKind,
        intrinsics: Intrinsics,
        snr_db: f32,
    ) -> Self {
        Self {
            color,
            depth,
            intrinsics,
            snr_db,
            model: None,
            next_sequence: 1,
        }
    }

    /// Names the model the colour codec runs in every frame header.
    pub fn with_model(mut self, model_id: String, sha256: Vec<u8>) -> Self {
        self.model = Some((model_id, sha256));
        self
    }

    pub fn color_codec(&self) -> pb::ColorCodec {
        self.color.id()
    }

    pub fn depth_codec(&self) -> DepthCodecKind {
        self.depth
    }

    /// The next colour frame decodes on its own (the cloud lost a reference).
    pub fn request_keyframe(&mut self) {
        self.color.request_keyframe();
    }

    pub fn encode(&mut self, frame: &RgbdFrame) -> EdgeResult<(pb::Frame, EncodeTiming)> {
        let t0 = Instant::now();
        let color = self.color.encode(&frame.rgb)?;
        let t1 = Instant::now();
        let depth = self.depth.encode(&frame.depth)?;
        let t2 = Instant::now();
        let timing = EncodeTiming {
            color_ms: (t1 - t0).as_secs_f64() * 1e3,
            depth_ms: (t2 - t1).as_secs_f64() * 1e3,
        };
        let sequence = self.next_sequence;
        self.next_sequence += 1;
        let header = pb::FrameHeader {
            sequence,
            rgb_stamp_ns: frame.rgb_stamp_ns,
            depth_stamp_ns: frame.depth_stamp_ns,
            intrinsics: Some(pb::CameraIntrinsics::from(&self.intrinsics)),
            color_codec: self.color.id() as i32,
            model_id: self.model.as_ref().map(|m| m.0.clone()).unwrap_or_default(),
            model_sha256: self.model.as_ref().map(|m| m.1.clone()).unwrap_or_default(),
            snr_db: self.snr_db,
            width: frame.width(),
            height: frame.height(),
            edge_dropped_total: 0,
            encode_us: ((t2 - t0).as_micros()).min(u128::from(u32::MAX)) as u32,
            late: false,
        };
        Ok((
            pb::Frame {
                header: Some(header),
                color: Some(color),
                depth: Some(depth),
            },
            timing,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_learned_codec_without_a_model_says_so() {
        let settings = ColorSettings {
            choice: ColorChoice::Learned,
            jpeg_quality: 90,
            h264_qp: 30,
            keyframe_interval: 30,
            width: 64,
            height: 48,
            snr_db: 20.0,
            rate_tolerance: 0.0,
            model: None,
        };
        let err = make_color_codec(&settings).err().expect("no model");
        assert!(err.to_string().contains("[model] id"), "{err}");
    }
}
