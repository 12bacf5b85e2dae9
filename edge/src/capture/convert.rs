//! Camera buffers → typed frames. Kept apart from the device code (which
//! cannot run here: no camera, and qemu-user passes no V4L2 ioctls) so that the
//! conversions are tested on recorded and synthetic buffers.

use std::time::{SystemTime, UNIX_EPOCH};

use image::RgbImage;
use semlink_rgbd::DepthImage;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConvertError {
    #[error("{what}: {width}x{height} with a stride of {stride} B needs {need} B, the buffer has {have} B")]
    Short {
        what: &'static str,
        width: u32,
        height: u32,
        stride: usize,
        need: usize,
        have: usize,
    },
    #[error("{what}: stride {stride} B is less than a row ({row} B)")]
    Stride {
        what: &'static str,
        stride: usize,
        row: usize,
    },
    #[error("YUYV needs an even width, got {0}")]
    OddWidth(u32),
    #[error("MJPEG frame does not decode: {0}")]
    Jpeg(String),
    #[error("frame is {got_w}x{got_h}, the stream was set up for {want_w}x{want_h}")]
    Size {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
}

fn check(
    what: &'static str,
    len: usize,
    width: u32,
    height: u32,
    bytes_per_px: usize,
    stride: usize,
) -> Result<(), ConvertError> {
    let row = width as usize * bytes_per_px;
    if stride < row {
        return Err(ConvertError::Stride { what, stride, row });
    }
    // The last row need not be padded to the full stride.
    let need = if height == 0 {
        0
    } else {
        stride * (height as usize - 1) + row
    };
    if len < need {
        return Err(ConvertError::Short {
            what,
            width,
            height,
            stride,
            need,
            have: len,
        });
    }
    Ok(())
}

/// `height` rows of `row` elements, `stride` elements apart, packed (checked by the caller).
fn pack_rows<T: Copy>(buf: &[T], row: usize, height: u32, stride: usize) -> Vec<T> {
    let mut out = Vec::with_capacity(row * height as usize);
    for y in 0..height as usize {
        out.extend_from_slice(&buf[y * stride..y * stride + row]);
    }
    out
}

/// Packed RGB888 rows (OpenNI2 colour, V4L2 `RGB3`), `stride` bytes apart.
pub fn copy_rgb888_rows(
    buf: &[u8],
    width: u32,
    height: u32,
    stride: usize,
) -> Result<RgbImage, ConvertError> {
    check("RGB888", buf.len(), width, height, 3, stride)?;
    let out = pack_rows(buf, width as usize * 3, height, stride);
    // Sizes were checked: from_raw cannot fail here.
    RgbImage::from_raw(width, height, out).ok_or(ConvertError::Stride {
        what: "RGB888",
        stride,
        row: width as usize * 3,
    })
}

/// 16-bit depth rows, `stride_px` pixels apart, values kept in sensor units.
pub fn copy_depth_rows(
    buf: &[u16],
    width: u32,
    height: u32,
    stride_px: usize,
) -> Result<DepthImage, ConvertError> {
    check("depth", buf.len(), width, height, 1, stride_px)?;
    let out = pack_rows(buf, width as usize, height, stride_px);
    DepthImage::from_raw(width, height, out).ok_or(ConvertError::Stride {
        what: "depth",
        stride: stride_px,
        row: width as usize,
    })
}

/// YUYV 4:2:2 (V4L2 `YUYV`, what most UVC cameras give uncompressed) to RGB,
/// BT.601 limited range in integer arithmetic, as libv4lconvert does.
pub fn yuyv_to_rgb(
    buf: &[u8],
    width: u32,
    height: u32,
    stride: usize,
) -> Result<RgbImage, ConvertError> {
    if !width.is_multiple_of(2) {
        return Err(ConvertError::OddWidth(width));
    }
    check("YUYV", buf.len(), width, height, 2, stride)?;
    let mut out = vec![0u8; width as usize * height as usize * 3];
    let clamp = |v: i32| v.clamp(0, 255) as u8;
    for y in 0..height as usize {
        let src = &buf[y * stride..y * stride + width as usize * 2];
        let dst = &mut out[y * width as usize * 3..(y + 1) * width as usize * 3];
        for (quad, px) in src.chunks_exact(4).zip(dst.chunks_exact_mut(6)) {
            let u = quad[1] as i32 - 128;
            let v = quad[3] as i32 - 128;
            for (k, luma) in [quad[0], quad[2]].into_iter().enumerate() {
                let c = 298 * (luma as i32 - 16);
                px[k * 3] = clamp((c + 409 * v + 128) >> 8);
                px[k * 3 + 1] = clamp((c - 100 * u - 208 * v + 128) >> 8);
                px[k * 3 + 2] = clamp((c + 516 * u + 128) >> 8);
            }
        }
    }
    RgbImage::from_raw(width, height, out).ok_or(ConvertError::OddWidth(width))
}

/// A UVC MJPEG frame (libjpeg-turbo supplies the standard Huffman tables that
/// Motion-JPEG frames leave out).
pub fn mjpeg_to_rgb(buf: &[u8], width: u32, height: u32) -> Result<RgbImage, ConvertError> {
    let rgb =
        semlink_rgbd::color::decode_jpeg(buf).map_err(|e| ConvertError::Jpeg(e.to_string()))?;
    if rgb.dimensions() != (width, height) {
        return Err(ConvertError::Size {
            got_w: rgb.width(),
            got_h: rgb.height(),
            want_w: width,
            want_h: height,
        });
    }
    Ok(rgb)
}

/// Maps a device clock (µs, arbitrary origin: OpenNI2 hardware stamps) onto
/// Unix-epoch nanoseconds, anchored at the first frame, so that stamps stay as
/// regular as the device's and comparable with the host's clock.
#[derive(Debug, Default, Clone)]
pub struct HostClock {
    anchor: Option<(u64, u64)>,
}

impl HostClock {
    pub fn to_unix_ns(&mut self, device_us: u64) -> u64 {
        let (dev0, host0) = *self
            .anchor
            .get_or_insert_with(|| (device_us, unix_now_ns()));
        if device_us >= dev0 {
            host0 + (device_us - dev0) * 1000
        } else {
            host0.saturating_sub((dev0 - device_us) * 1000)
        }
    }
}

pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yuyv_greys_and_primaries() {
        // Y=16 is black, Y=235 white, neutral chroma.
        let buf = [16, 128, 235, 128, 81, 90, 81, 240];
        let rgb = yuyv_to_rgb(&buf, 4, 1, 8).expect("converts");
        assert_eq!(rgb.get_pixel(0, 0).0, [0, 0, 0]);
        assert_eq!(rgb.get_pixel(1, 0).0, [255, 255, 255]);
        // BT.601 red is Y=81 U=90 V=240.
        let red = rgb.get_pixel(2, 0).0;
        assert!(red[0] > 250 && red[1] < 5 && red[2] < 5, "{red:?}");
    }

    #[test]
    fn yuyv_honours_the_stride_and_checks_sizes() {
        let mut buf = vec![0u8; 2 * 12];
        buf[..8].copy_from_slice(&[235, 128, 235, 128, 235, 128, 235, 128]);
        buf[12..20].copy_from_slice(&[16, 128, 16, 128, 16, 128, 16, 128]);
        let rgb = yuyv_to_rgb(&buf, 4, 2, 12).expect("converts");
        assert_eq!(rgb.get_pixel(3, 0).0, [255, 255, 255]);
        assert_eq!(rgb.get_pixel(3, 1).0, [0, 0, 0]);
        assert!(matches!(
            yuyv_to_rgb(&buf[..15], 4, 2, 12),
            Err(ConvertError::Short {
                need: 20,
                have: 15,
                ..
            })
        ));
        assert_eq!(yuyv_to_rgb(&buf, 3, 1, 12), Err(ConvertError::OddWidth(3)));
        assert!(matches!(
            yuyv_to_rgb(&buf, 4, 1, 4),
            Err(ConvertError::Stride { .. })
        ));
    }

    #[test]
    fn rgb_and_depth_rows_drop_the_padding() {
        let buf: Vec<u8> = (0..2 * 8).map(|i| i as u8).collect();
        let rgb = copy_rgb888_rows(&buf, 2, 2, 8).expect("copies");
        assert_eq!(rgb.as_raw(), &[0, 1, 2, 3, 4, 5, 8, 9, 10, 11, 12, 13]);
        let depth: Vec<u16> = vec![1, 2, 0, 3, 4];
        let d = copy_depth_rows(&depth, 2, 2, 3).expect("copies");
        assert_eq!(d.as_raw(), &[1, 2, 3, 4]);
        assert!(copy_depth_rows(&depth, 3, 2, 3).is_err());
    }

    #[test]
    fn mjpeg_decodes_and_checks_its_size() {
        let img = RgbImage::from_fn(16, 8, |x, y| image::Rgb([x as u8 * 16, y as u8 * 32, 99]));
        use semlink_rgbd::color::ColorCodec;
        let jpeg = semlink_rgbd::color::JpegCodec::new(95)
            .expect("codec")
            .encode(&img)
            .expect("encodes")
            .data;
        let rgb = mjpeg_to_rgb(&jpeg, 16, 8).expect("decodes");
        assert_eq!(rgb.dimensions(), (16, 8));
        assert!(matches!(
            mjpeg_to_rgb(&jpeg, 32, 8),
            Err(ConvertError::Size { .. })
        ));
        assert!(matches!(
            mjpeg_to_rgb(&[0xff, 0xd8, 0, 1], 16, 8),
            Err(ConvertError::Jpeg(_))
        ));
    }

    #[test]
    fn host_clock_keeps_device_spacing() {
        let mut clock = HostClock::default();
        let a = clock.to_unix_ns(1_000_000);
        let b = clock.to_unix_ns(1_033_333);
        assert_eq!(b - a, 33_333_000);
        assert_eq!(a - clock.to_unix_ns(999_000), 1_000_000);
    }
}
