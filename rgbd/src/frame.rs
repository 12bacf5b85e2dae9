//! Typed RGB-D captures.

use image::{ImageBuffer, Luma, RgbImage};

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
