//! RGB-D sources. A source yields associated colour + depth frames: a recorded
//! dump (paced at its recorded rate, to behave like a live camera, or read flat
//! out), an OpenNI2 device or `.oni` file (feature `openni2`), or a V4L2 colour
//! camera paired with a separate depth stream (feature `v4l2`).

mod convert;
mod dump;
mod pair;
pub mod probe;

#[cfg(feature = "openni2")]
pub mod openni2;
#[cfg(feature = "v4l2")]
pub mod v4l2;

use std::path::Path;

use semlink_proto::Intrinsics;
use semlink_rgbd::tum::TumDumpWriter;
use semlink_rgbd::RgbdFrame;

use crate::EdgeResult;

pub use convert::{
    copy_depth_rows, copy_rgb888_rows, mjpeg_to_rgb, yuyv_to_rgb, ConvertError, HostClock,
};
pub use dump::DumpSource;
pub use pair::{ColorStream, DepthStream, PairedSource, StampedColor, StampedDepth};

#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize, serde::Serialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Pace {
    /// Replay at the recorded frame rate, as a live camera would deliver.
    Recorded,
    /// As fast as the pipeline takes frames.
    Fast,
}

pub trait RgbdSource: Send {
    fn describe(&self) -> String;

    fn intrinsics(&self) -> Option<Intrinsics>;

    /// Width and height of every frame, when known before the first one.
    fn frame_size(&self) -> Option<(u32, u32)> {
        None
    }

    /// Frames still to come, when known.
    fn remaining(&self) -> Option<usize>;

    /// A live source cannot wait for a slow link: its frames are dropped instead.
    fn is_live(&self) -> bool;

    /// Frames the source itself let go so far: a device buffer that was full,
    /// colour with no depth in reach.
    fn dropped_at_source(&self) -> u64 {
        0
    }

    /// `Ok(None)` at the end of the source.
    fn next_frame(&mut self) -> EdgeResult<Option<RgbdFrame>>;
}

/// Records any source to a TUM-layout dump (lossless PNGs), at most `limit`
/// frames. Returns the frame count.
pub fn record(source: &mut dyn RgbdSource, limit: Option<usize>, out: &Path) -> EdgeResult<usize> {
    let k = source.intrinsics();
    let mut writer = TumDumpWriter::create(
        out,
        k.as_ref(),
        &format!("semlink-edge record: {}", source.describe()),
    )?;
    while limit.is_none_or(|n| writer.frames_written() < n) {
        let Some(frame) = source.next_frame()? else {
            break;
        };
        writer.write(&frame)?;
    }
    Ok(writer.frames_written())
}
