//! Turning an RGB-D frame into a wire frame.

use std::time::Instant;

use semlink_proto::pb;
use semlink_proto::Intrinsics;
use semlink_rgbd::color::{ColorCodec, JpegCodec, RawColorCodec};
use semlink_rgbd::depth::DepthCodecKind;
use semlink_rgbd::RgbdFrame;

use crate::EdgeResult;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ColorChoice {
    Jpeg,
    Raw,
}

pub fn make_color_codec(
    choice: ColorChoice,
    jpeg_quality: u8,
    width: u32,
    height: u32,
) -> EdgeResult<Box<dyn ColorCodec>> {
    Ok(match choice {
        ColorChoice::Jpeg => Box::new(JpegCodec::new(jpeg_quality)?),
        ColorChoice::Raw => Box::new(RawColorCodec { width, height }),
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
            next_sequence: 1,
        }
    }

    pub fn color_codec(&self) -> pb::ColorCodec {
        self.color.id()
    }

    pub fn depth_codec(&self) -> DepthCodecKind {
        self.depth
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
            model_id: String::new(),
            model_sha256: Vec::new(),
            snr_db: self.snr_db,
            width: frame.width(),
            height: frame.height(),
            edge_dropped_total: 0,
            encode_us: ((t2 - t0).as_micros()).min(u128::from(u32::MAX)) as u32,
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
