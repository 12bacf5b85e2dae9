//! Frames to network input tensors.

use image::RgbImage;
use semlink_rgbd::DepthImage;
use tch::{Kind, Tensor};

use crate::{NnError, NnResult};

/// Depth reaches the network in metres divided by this, so that indoor ranges sit in 0..1.
pub const DEPTH_NORM_M: f32 = 5.0;
const RGB_MEAN: f32 = 0.45;
const RGB_STD: f32 = 0.25;

/// How a network wants its input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputLayout {
    /// RGB in [0, 1], nothing else (user TorchScript models: they normalise themselves).
    Rgb01,
    /// Normalised RGB plus depth / [`DEPTH_NORM_M`] (0 where invalid): our net.
    RgbdNormalized,
}

impl InputLayout {
    pub fn channels(self) -> i64 {
        match self {
            InputLayout::Rgb01 => 3,
            InputLayout::RgbdNormalized => 4,
        }
    }
}

/// `[3, H, W]` u8 RGB.
pub fn rgb_u8_tensor(rgb: &RgbImage) -> Tensor {
    let (w, h) = rgb.dimensions();
    Tensor::from_slice(rgb.as_raw())
        .view([h as i64, w as i64, 3])
        .permute([2, 0, 1])
        .contiguous()
}

/// `[3, H, W]` float RGB in [0, 1].
pub fn rgb_tensor(rgb: &RgbImage) -> Tensor {
    rgb_u8_tensor(rgb).to_kind(Kind::Float) / 255.0
}

/// `[1, H, W]` depth in metres / [`DEPTH_NORM_M`].
pub fn depth_tensor(depth: &DepthImage, depth_scale: f32) -> Tensor {
    let (w, h) = depth.dimensions();
    let metres: Vec<f32> = depth
        .as_raw()
        .iter()
        .map(|&d| d as f32 / depth_scale / DEPTH_NORM_M)
        .collect();
    Tensor::from_slice(&metres).view([1, h as i64, w as i64])
}

/// Normalises a `[N, 3 or 4, H, W]` batch of [`rgb_tensor`] (+ [`depth_tensor`]) in place of
/// the network (RGB only; depth is already scaled).
pub fn normalize_rgb(x: &Tensor) -> Tensor {
    let rgb = (x.narrow(1, 0, 3) - RGB_MEAN as f64) / RGB_STD as f64;
    if x.size()[1] > 3 {
        Tensor::cat(&[rgb, x.narrow(1, 3, x.size()[1] - 3)], 1)
    } else {
        rgb
    }
}

/// One frame as a `[1, C, height, width]` network input.
pub fn frame_input(
    rgb: &RgbImage,
    depth: Option<(&DepthImage, f32)>,
    layout: InputLayout,
    width: u32,
    height: u32,
) -> NnResult<Tensor> {
    let size = [height as i64, width as i64];
    let rgb_in = rgb_tensor(rgb)
        .unsqueeze(0)
        .f_upsample_bilinear2d(size, false, None, None)?;
    match layout {
        InputLayout::Rgb01 => Ok(rgb_in),
        InputLayout::RgbdNormalized => {
            let (depth, scale) = depth.ok_or(NnError::Input(
                "this segmentation model takes depth as a fourth channel".into(),
            ))?;
            if depth.dimensions() != rgb.dimensions() {
                return Err(NnError::Input(format!(
                    "colour is {:?} but depth is {:?}",
                    rgb.dimensions(),
                    depth.dimensions()
                )));
            }
            // Nearest, so invalid (0) readings are not blended into their neighbours.
            let d = depth_tensor(depth, scale)
                .unsqueeze(0)
                .f_upsample_nearest2d(size, None, None)?;
            Ok(normalize_rgb(&Tensor::cat(&[rgb_in, d], 1)))
        }
    }
}
