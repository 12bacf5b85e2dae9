//! `semlink-edge bench`: bytes and milliseconds per frame of every colour and
//! depth codec on a dump, median over frames, every depth round trip checked;
//! with `--model`, the learned encoder as the agent runs it (tract, one thread,
//! entropy-coded grid), which decodes only in the cloud.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use indicatif::ProgressBar;
use serde::Serialize;

use semlink_rgbd::color::{ColorCodec, H264Codec, H264Settings, JpegCodec};
use semlink_rgbd::depth::DepthCodecKind;
use semlink_rgbd::quality::psnr_db;
use semlink_rgbd::tum::TumDump;
use semlink_rgbd::RgbdError;

use crate::model::LocalModel;
use crate::quantize::LearnedColorCodec;
use crate::EdgeResult;

pub const JPEG_QUALITIES: [u8; 7] = [10, 25, 50, 75, 85, 90, 95];
/// H.264 quantizers measured, each with a keyframe a second: the dump's frames
/// are coded in order, so P frames are measured as a stream has them.
pub const H264_QPS: [u8; 3] = [26, 30, 38];

#[derive(Debug, Serialize)]
pub struct ColorRow {
    pub bytes_per_frame: f64,
    pub encode_ms: f64,
    pub decode_ms: f64,
    pub psnr_db: f64,
}

/// The edge half of a learned codec: it has no decoder here, so no PSNR.
#[derive(Debug, Serialize)]
pub struct LearnedRow {
    pub bytes_per_frame: f64,
    pub encode_ms: f64,
    pub encode_ms_p95: f64,
}

#[derive(Debug, Serialize)]
pub struct DepthRow {
    pub bytes_per_frame: f64,
    pub encode_ms: f64,
    pub decode_ms: f64,
    pub ratio_vs_raw: f64,
    pub ratio_vs_png: f64,
    pub lossless: bool,
}

#[derive(Debug, Serialize)]
pub struct BenchReport {
    pub dump: String,
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub color: BTreeMap<String, ColorRow>,
    /// Learned encoders by model id (`--model`), at `snr_db`.
    pub learned: BTreeMap<String, LearnedRow>,
    pub snr_db: f32,
    pub rate_tolerance: f32,
    pub depth: BTreeMap<String, DepthRow>,
}

/// What `semlink-edge bench` measures besides the built-in codecs.
#[derive(Debug, Clone, Default)]
pub struct BenchOptions {
    pub max_frames: Option<usize>,
    /// Learned models' `manifest.json` files.
    pub models: Vec<PathBuf>,
    /// The channel SNR the learned encoders encode for.
    pub snr_db: f32,
    /// Their rate-aware code choice (0: the nearest codes).
    pub rate_tolerance: f32,
    pub progress: bool,
}

#[derive(Default)]
struct Samples {
    bytes: Vec<f64>,
    encode_ms: Vec<f64>,
    decode_ms: Vec<f64>,
    psnr: Vec<f64>,
    lossless: bool,
}

/// Depth baselines measured beside the wire codecs: plain zstd of the raw frame.
#[derive(Clone, Copy)]
enum DepthMethod {
    Wire(DepthCodecKind),
    Zstd(i32),
}

impl DepthMethod {
    fn name(self) -> String {
        match self {
            Self::Wire(k) => k.name(),
            Self::Zstd(level) => format!("zstd{level}"),
        }
    }

    fn round_trip(
        self,
        depth: &semlink_rgbd::frame::DepthImage,
    ) -> EdgeResult<(usize, f64, f64, bool)> {
        let t0 = Instant::now();
        match self {
            Self::Wire(kind) => {
                let payload = kind.encode(depth)?;
                let t1 = Instant::now();
                let back = DepthCodecKind::decode(&payload)?;
                let t2 = Instant::now();
                Ok((payload.data.len(), ms(t1 - t0), ms(t2 - t1), back == *depth))
            }
            Self::Zstd(level) => {
                let raw = DepthCodecKind::Raw.encode(depth)?.data;
                let z = zstd::bulk::compress(&raw, level)
                    .map_err(|e| RgbdError::Unsupported(e.to_string()))?;
                let t1 = Instant::now();
                let back = zstd::bulk::decompress(&z, raw.len())
                    .map_err(|e| RgbdError::Unsupported(e.to_string()))?;
                let t2 = Instant::now();
                Ok((z.len(), ms(t1 - t0), ms(t2 - t1), back == raw))
            }
        }
    }
}

pub fn run(dump: &TumDump, opts: &BenchOptions) -> EdgeResult<BenchReport> {
    let n = opts.max_frames.unwrap_or(usize::MAX).min(dump.len());
    let models = opts
        .models
        .iter()
        .map(|m| crate::model::from_manifest(m))
        .collect::<EdgeResult<Vec<_>>>()?;
    // Planned for the dump's frame size, known at its first frame.
    let mut learned: Vec<(&LocalModel, Option<LearnedColorCodec>, Samples)> = models
        .iter()
        .map(|m| (m, None, Samples::default()))
        .collect();
    let mut colour_codecs: Vec<Box<dyn ColorCodec>> = Vec::new();
    for &q in &JPEG_QUALITIES {
        colour_codecs.push(Box::new(JpegCodec::new(q)?));
    }
    for &qp in &H264_QPS {
        colour_codecs.push(Box::new(H264Codec::new(H264Settings {
            qp,
            ..H264Settings::default()
        })?));
    }
    let depth_methods = [
        DepthMethod::Wire(DepthCodecKind::Raw),
        DepthMethod::Wire(DepthCodecKind::Png),
        DepthMethod::Zstd(3),
        DepthMethod::Zstd(19),
        DepthMethod::Wire(DepthCodecKind::RvlZstd { level: 1 }),
        DepthMethod::Wire(DepthCodecKind::PaletteRc),
    ];
    let mut color: Vec<Samples> = colour_codecs.iter().map(|_| Samples::default()).collect();
    let mut depth: Vec<Samples> = depth_methods
        .iter()
        .map(|_| Samples {
            lossless: true,
            ..Samples::default()
        })
        .collect();
    let bar = if opts.progress {
        ProgressBar::new(n as u64)
    } else {
        ProgressBar::hidden()
    };
    let (mut width, mut height) = (0, 0);
    for i in 0..n {
        let frame = dump.load(i)?;
        (width, height) = (frame.width(), frame.height());
        let odd = !width.is_multiple_of(2) || !height.is_multiple_of(2);
        for (codec, s) in colour_codecs.iter_mut().zip(&mut color) {
            if odd && codec.id() == semlink_proto::pb::ColorCodec::H264 {
                continue; // 4:2:0 H.264 takes even sizes only
            }
            let t0 = Instant::now();
            let payload = codec.encode(&frame.rgb)?;
            let t1 = Instant::now();
            let back = codec.decode(&payload)?;
            let t2 = Instant::now();
            s.bytes.push(payload.data.len() as f64);
            s.encode_ms.push(ms(t1 - t0));
            s.decode_ms.push(ms(t2 - t1));
            s.psnr.push(psnr_db(&frame.rgb, &back).unwrap_or(0.0));
        }
        for (model, codec, s) in &mut learned {
            let codec = match codec {
                Some(c) => c,
                slot => slot.insert(LearnedColorCodec::new(
                    model,
                    width,
                    height,
                    opts.snr_db,
                    opts.rate_tolerance,
                )?),
            };
            let t0 = Instant::now();
            let payload = codec.encode(&frame.rgb)?;
            s.encode_ms.push(ms(t0.elapsed()));
            s.bytes.push(payload.data.len() as f64);
        }
        for (method, s) in depth_methods.iter().zip(&mut depth) {
            let (bytes, enc, dec, exact) = method.round_trip(&frame.depth)?;
            s.bytes.push(bytes as f64);
            s.encode_ms.push(enc);
            s.decode_ms.push(dec);
            s.lossless &= exact;
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let raw_bytes = median(&mut depth[0].bytes.clone());
    let png_bytes = median(&mut depth[1].bytes.clone());
    Ok(BenchReport {
        dump: dump.dir().display().to_string(),
        frames: n,
        width,
        height,
        color: colour_codecs
            .iter()
            .zip(color)
            .filter(|(_, s)| !s.bytes.is_empty())
            .map(|(c, mut s)| {
                let row = ColorRow {
                    bytes_per_frame: median(&mut s.bytes),
                    encode_ms: median(&mut s.encode_ms),
                    decode_ms: median(&mut s.decode_ms),
                    psnr_db: median(&mut s.psnr),
                };
                (c.name(), row)
            })
            .collect(),
        learned: learned
            .into_iter()
            .filter(|(_, _, s)| !s.bytes.is_empty())
            .map(|(model, _, mut s)| {
                let row = LearnedRow {
                    bytes_per_frame: median(&mut s.bytes),
                    encode_ms: median(&mut s.encode_ms),
                    encode_ms_p95: quantile(&mut s.encode_ms, 0.95),
                };
                (model.manifest.model_id.clone(), row)
            })
            .collect(),
        snr_db: opts.snr_db,
        rate_tolerance: opts.rate_tolerance,
        depth: depth_methods
            .iter()
            .zip(depth)
            .map(|(m, mut s)| {
                let bytes = median(&mut s.bytes);
                let row = DepthRow {
                    bytes_per_frame: bytes,
                    encode_ms: median(&mut s.encode_ms),
                    decode_ms: median(&mut s.decode_ms),
                    ratio_vs_raw: raw_bytes / bytes.max(1.0),
                    ratio_vs_png: png_bytes / bytes.max(1.0),
                    lossless: s.lossless,
                };
                (m.name(), row)
            })
            .collect(),
    })
}

impl BenchReport {
    pub fn table(&self) -> String {
        let mut s = format!(
            "semlink-edge bench: {} ({} frames, {}x{}), medians per frame\n\ncolour codec     bytes/frame  encode ms  decode ms  PSNR dB\n",
            self.dump, self.frames, self.width, self.height
        );
        for (name, r) in &self.color {
            s.push_str(&format!(
                "{name:<16} {:>11.0} {:>10.2} {:>10.2} {:>8.2}\n",
                r.bytes_per_frame, r.encode_ms, r.decode_ms, r.psnr_db
            ));
        }
        if !self.learned.is_empty() {
            s.push_str(&format!(
                "\nlearned encoder (tract, 1 thread, {} dB, rate tolerance {})  bytes/frame  encode ms  p95 ms\n",
                self.snr_db, self.rate_tolerance
            ));
            for (id, r) in &self.learned {
                s.push_str(&format!(
                    "{id:<40} {:>11.0} {:>10.2} {:>7.2}\n",
                    r.bytes_per_frame, r.encode_ms, r.encode_ms_p95
                ));
            }
        }
        s.push_str(
            "\ndepth codec      bytes/frame  encode ms  decode ms  ×raw    ×png   lossless\n",
        );
        for (name, r) in &self.depth {
            s.push_str(&format!(
                "{name:<16} {:>11.0} {:>10.2} {:>10.2} {:>6.1} {:>7.2}   {}\n",
                r.bytes_per_frame,
                r.encode_ms,
                r.decode_ms,
                r.ratio_vs_raw,
                r.ratio_vs_png,
                r.lossless
            ));
        }
        s
    }
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// The `q` quantile (nearest rank) of `v`, sorted in place.
fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}
