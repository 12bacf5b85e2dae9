//! Typed RGB-D captures.

use image::{ImageBuffer, Luma, RgbImage};

use crate::{RgbdError, RgbdResult};

/// A depth image in sensor units (see `Intrinsics::depth_scale`); 0 means no reading.
pub type DepthImage = ImageBuffer<Luma<u16>, Vec<u16>>;

/// One associated colour + depth capture, as a source yields it.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdFrame {
    pub rgb_stamp_ns: u64,
    pub depth_stamp_ns: u64,
    pub rgb: RgbImage,
    pub depth: DepthImage,
}

impl RgbdFrame {
    pub fn width(&self) -> u32 {
        self.rgb.width()
    }

    pub fn height(&self) -> u32 {
        self.rgb.height()
    }
}

/// A depth image must be its colour image's size: everything downstream reads one
/// at the other's pixels.
pub fn check_depth_matches(rgb: &RgbImage, depth: &DepthImage) -> RgbdResult<()> {
    if rgb.dimensions() == depth.dimensions() {
        return Ok(());
    }
    Err(RgbdError::Dimensions {
        what: "depth image (must match its colour image)",
        expected_w: rgb.width(),
        expected_h: rgb.height(),
        found_w: depth.width(),
        found_h: depth.height(),
    })
}
