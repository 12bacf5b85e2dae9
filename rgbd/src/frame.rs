//! Typed RGB-D captures.

use image::{GrayImage, ImageBuffer, Luma, RgbImage};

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

/// `image::imageops::grayscale` of an RGB image, to the bit (sRGB luma weights,
/// truncated), as one pass over the raw bytes: the generic one goes pixel by
/// pixel through `GenericImageView`, 5 % of the tracking thread's time in a
/// profile of 7-Scenes (this one: 0.6 ms a VGA frame).
pub fn luma(rgb: &RgbImage) -> GrayImage {
    let grey = rgb
        .as_raw()
        .chunks_exact(3)
        .map(|p| {
            let l = 2126 * u32::from(p[0]) + 7152 * u32::from(p[1]) + 722 * u32::from(p[2]);
            (l / 10_000) as u8
        })
        .collect();
    // An `RgbImage` holds three bytes a pixel, so this is the whole image.
    GrayImage::from_raw(rgb.width(), rgb.height(), grey)
        .unwrap_or_else(|| image::imageops::grayscale(rgb))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn luma_is_the_image_crates_grayscale() {
        let rgb = RgbImage::from_fn(37, 11, |u, v| {
            let x = u * 97 + v * 31;
            image::Rgb([(x % 256) as u8, (x * 7 % 256) as u8, (255 - x % 256) as u8])
        });
        let mut extremes = rgb.clone();
        extremes.put_pixel(0, 0, image::Rgb([255, 255, 255]));
        extremes.put_pixel(1, 0, image::Rgb([0, 0, 0]));
        for img in [rgb, extremes] {
            assert_eq!(luma(&img), image::imageops::grayscale(&img));
        }
    }
}
