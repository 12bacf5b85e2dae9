//! Uncompressed RGB8: the reference every lossy codec is measured against.

use image::RgbImage;
use semlink_proto::pb::{ColorCodec as ColorCodecId, ColorPayload};

use super::ColorCodec;
use crate::{RgbdError, RgbdResult};

/// Raw payloads carry no size, so the decoder is told the frame size.
pub struct RawColorCodec {
    pub width: u32,
    pub height: u32,
}

impl ColorCodec for RawColorCodec {
    fn id(&self) -> ColorCodecId {
        ColorCodecId::Raw
    }

    fn name(&self) -> String {
        "raw".into()
    }

    fn encode(&mut self, rgb: &RgbImage) -> RgbdResult<ColorPayload> {
        Ok(ColorPayload {
            codec: ColorCodecId::Raw as i32,
            data: rgb.as_raw().clone(),
        })
    }

    fn decode(&mut self, payload: &ColorPayload) -> RgbdResult<RgbImage> {
        let expected = 3 * self.width as usize * self.height as usize;
        if payload.data.len() != expected {
            return Err(RgbdError::Unsupported(format!(
                "raw colour payload of {} bytes, expected {expected} for {}x{}",
                payload.data.len(),
                self.width,
                self.height
            )));
        }
        RgbImage::from_raw(self.width, self.height, payload.data.clone())
            .ok_or_else(|| RgbdError::Unsupported("raw colour payload size".into()))
    }
}
