//! The reference depth encodings: raw little-endian u16 and 16-bit PNG.

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::DynamicImage;

use crate::frame::DepthImage;
use crate::{RgbdError, RgbdResult};

pub fn encode_raw(depth: &DepthImage) -> Vec<u8> {
    depth
        .as_raw()
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

pub fn decode_raw(data: &[u8], pixels: usize) -> RgbdResult<Vec<u16>> {
    if data.len() != 2 * pixels {
        return Err(RgbdError::corrupt(
            "raw",
            format!("{} bytes for {pixels} pixels", data.len()),
        ));
    }
    Ok(data
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect())
}

pub fn encode_png(depth: &DepthImage) -> RgbdResult<Vec<u8>> {
    let mut out = Vec::new();
    let encoder =
        PngEncoder::new_with_quality(&mut out, CompressionType::Default, FilterType::Adaptive);
    DynamicImage::ImageLuma16(depth.clone())
        .write_with_encoder(encoder)
        .map_err(|e| RgbdError::corrupt("png", e.to_string()))?;
    Ok(out)
}

pub fn decode_png(data: &[u8], w: u32, h: u32) -> RgbdResult<DepthImage> {
    // The PNG header may claim any size: allocate no more than the payload's
    // declared 16-bit frame (plus the decoder's row buffers).
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(w);
    limits.max_image_height = Some(h);
    limits.max_alloc = Some(4 * u64::from(w) * u64::from(h) + (1 << 20));
    let mut reader =
        image::ImageReader::with_format(std::io::Cursor::new(data), image::ImageFormat::Png);
    reader.limits(limits);
    let img = reader
        .decode()
        .map_err(|e| RgbdError::corrupt("png", e.to_string()))?;
    match img {
        DynamicImage::ImageLuma16(d) if d.dimensions() == (w, h) => Ok(d),
        DynamicImage::ImageLuma16(d) => Err(RgbdError::corrupt(
            "png",
            format!(
                "image is {}x{}, payload says {w}x{h}",
                d.width(),
                d.height()
            ),
        )),
        other => Err(RgbdError::corrupt(
            "png",
            format!("not 16-bit grey: {:?}", other.color()),
        )),
    }
}
