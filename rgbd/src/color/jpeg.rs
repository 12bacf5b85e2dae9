//! Baseline JPEG through libjpeg-turbo.

use image::RgbImage;
use semlink_proto::pb::{ColorCodec as ColorCodecId, ColorPayload};
use turbojpeg::{Compressor, Decompressor, Image, PixelFormat, Subsamp};

use super::{ColorCodec, MAX_PIXELS};
use crate::{RgbdError, RgbdResult};

pub struct JpegCodec {
    quality: i32,
    compressor: Compressor,
    decompressor: Decompressor,
    /// Decode only images of this size (a session's frames).
    expected: Option<(u32, u32)>,
}

impl JpegCodec {
    /// `quality` in 1..=100; 4:2:0 chroma subsampling, as cameras and browsers use.
    pub fn new(quality: u8) -> RgbdResult<Self> {
        if !(1..=100).contains(&quality) {
            return Err(RgbdError::Jpeg(format!(
                "quality must be 1..=100, got {quality}"
            )));
        }
        let mut compressor = Compressor::new().map_err(jpeg_err)?;
        compressor
            .set_quality(i32::from(quality))
            .map_err(jpeg_err)?;
        compressor.set_subsamp(Subsamp::Sub2x2).map_err(jpeg_err)?;
        Ok(Self {
            quality: i32::from(quality),
            compressor,
            decompressor: Decompressor::new().map_err(jpeg_err)?,
            expected: None,
        })
    }

    /// Decodes only `width x height` images: a file whose header says
    /// otherwise is refused from the header, before any pixel buffer is
    /// allocated (a few bytes can claim 4096x4096).
    pub fn expecting(mut self, width: u32, height: u32) -> Self {
        self.expected = Some((width, height));
        self
    }

    pub fn quality(&self) -> i32 {
        self.quality
    }
}

impl ColorCodec for JpegCodec {
    fn id(&self) -> ColorCodecId {
        ColorCodecId::Jpeg
    }

    fn name(&self) -> String {
        format!("jpeg-q{}", self.quality)
    }

    fn encode(&mut self, rgb: &RgbImage) -> RgbdResult<ColorPayload> {
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let image = Image {
            pixels: rgb.as_raw().as_slice(),
            width: w,
            pitch: 3 * w,
            height: h,
            format: PixelFormat::RGB,
        };
        let data = self.compressor.compress_to_vec(image).map_err(jpeg_err)?;
        Ok(ColorPayload {
            codec: ColorCodecId::Jpeg as i32,
            data,
        })
    }

    fn decode(&mut self, payload: &ColorPayload) -> RgbdResult<RgbImage> {
        decode_with(&mut self.decompressor, &payload.data, self.expected)
    }
}

/// Decodes a JPEG file's bytes to RGB8 (also used to read JPEG dumps).
pub fn decode_jpeg(bytes: &[u8]) -> RgbdResult<RgbImage> {
    let mut d = Decompressor::new().map_err(jpeg_err)?;
    decode_with(&mut d, bytes, None)
}

fn decode_with(
    d: &mut Decompressor,
    bytes: &[u8],
    expected: Option<(u32, u32)>,
) -> RgbdResult<RgbImage> {
    let header = d.read_header(bytes).map_err(jpeg_err)?;
    let (w, h) = (header.width, header.height);
    if w == 0 || h == 0 || (w as u64) * (h as u64) > MAX_PIXELS {
        return Err(RgbdError::Jpeg(format!("refusing a {w}x{h} image")));
    }
    if let Some((ew, eh)) = expected {
        if (w as u64, h as u64) != (u64::from(ew), u64::from(eh)) {
            return Err(RgbdError::Jpeg(format!(
                "the JPEG is {w}x{h}, the frame is {ew}x{eh}"
            )));
        }
    }
    let mut pixels = vec![0u8; 3 * w * h];
    let image = Image {
        pixels: pixels.as_mut_slice(),
        width: w,
        pitch: 3 * w,
        height: h,
        format: PixelFormat::RGB,
    };
    d.decompress(bytes, image).map_err(jpeg_err)?;
    RgbImage::from_raw(w as u32, h as u32, pixels)
        .ok_or_else(|| RgbdError::Jpeg("decoded buffer has the wrong size".into()))
}

fn jpeg_err(e: turbojpeg::Error) -> RgbdError {
    RgbdError::Jpeg(e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::quality::psnr_db;

    fn gradient(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 4) as u8, ((x + y) * 2) as u8])
        })
    }

    #[test]
    fn round_trip_is_close_and_quality_orders_size() {
        let img = gradient(64, 48);
        let mut lo = JpegCodec::new(20).unwrap();
        let mut hi = JpegCodec::new(95).unwrap();
        let (p_lo, p_hi) = (lo.encode(&img).unwrap(), hi.encode(&img).unwrap());
        assert!(p_lo.data.len() < p_hi.data.len());
        let back = hi.decode(&p_hi).unwrap();
        assert_eq!(back.dimensions(), (64, 48));
        assert!(psnr_db(&img, &back).unwrap() > 35.0);
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        let mut c = JpegCodec::new(75).unwrap();
        for data in [vec![], vec![0xFF, 0xD8, 0xFF], vec![7u8; 1000]] {
            let payload = ColorPayload {
                codec: ColorCodecId::Jpeg as i32,
                data,
            };
            assert!(c.decode(&payload).is_err());
        }
        let good = c.encode(&gradient(32, 32)).unwrap();
        let truncated = ColorPayload {
            data: good.data[..good.data.len() / 2].to_vec(),
            ..good
        };
        // libjpeg-turbo may decode a truncated file with grey fill or fail; either way no panic.
        let _ = c.decode(&truncated);
        assert!(JpegCodec::new(0).is_err());
    }

    #[test]
    fn a_decoder_for_a_frame_size_refuses_other_sizes_from_the_header() {
        let mut c = JpegCodec::new(75).unwrap().expecting(32, 32);
        let good = c.encode(&gradient(32, 32)).unwrap();
        assert_eq!(c.decode(&good).unwrap().dimensions(), (32, 32));
        let big = c.encode(&gradient(64, 48)).unwrap();
        let e = c.decode(&big).unwrap_err().to_string();
        assert!(e.contains("64x48") && e.contains("32x32"), "{e}");
    }
}
