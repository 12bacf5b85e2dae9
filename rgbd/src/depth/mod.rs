//! Lossless depth codecs. Depth dominates the uplink (a 640x480 Kinect frame is
//! 614 KB raw) and must arrive bit-exact for tracking and mapping, so every
//! codec here is lossless and the round trip is tested on real frames.
//!
//! - [`DepthCodecKind::PaletteRc`]: the default; see [`palette_rc`].
//! - [`DepthCodecKind::RvlZstd`]: RVL (Wilson 2017) then zstd, the classic fast baseline.
//! - [`DepthCodecKind::Png`] and [`DepthCodecKind::Raw`]: references.

pub mod palette_rc;
mod raw_png;
pub mod rvl;

use semlink_proto::pb::{DepthCodec as DepthCodecId, DepthPayload};

use crate::color::MAX_PIXELS;
use crate::frame::DepthImage;
use crate::{RgbdError, RgbdResult};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthCodecKind {
    Raw,
    Png,
    RvlZstd { level: i32 },
    PaletteRc,
}

impl DepthCodecKind {
    pub const DEFAULT: Self = Self::PaletteRc;

    /// The codec a payload says it was written with.
    pub fn from_wire(id: i32) -> RgbdResult<Self> {
        match DepthCodecId::try_from(id) {
            Ok(DepthCodecId::Raw) => Ok(Self::Raw),
            Ok(DepthCodecId::Png) => Ok(Self::Png),
            Ok(DepthCodecId::RvlZstd) => Ok(Self::RvlZstd { level: 1 }),
            Ok(DepthCodecId::PaletteRc) => Ok(Self::PaletteRc),
            _ => Err(RgbdError::Unsupported(format!("depth codec id {id}"))),
        }
    }

    pub fn id(self) -> DepthCodecId {
        match self {
            Self::Raw => DepthCodecId::Raw,
            Self::Png => DepthCodecId::Png,
            Self::RvlZstd { .. } => DepthCodecId::RvlZstd,
            Self::PaletteRc => DepthCodecId::PaletteRc,
        }
    }

    pub fn name(self) -> String {
        match self {
            Self::Raw => "raw".into(),
            Self::Png => "png".into(),
            Self::RvlZstd { level } => format!("rvl+zstd{level}"),
            Self::PaletteRc => "palette-rc".into(),
        }
    }

    pub fn encode(self, depth: &DepthImage) -> RgbdResult<DepthPayload> {
        let data = match self {
            Self::Raw => raw_png::encode_raw(depth),
            Self::Png => raw_png::encode_png(depth)?,
            Self::RvlZstd { level } => rvl::encode_zstd(depth.as_raw(), level)?,
            Self::PaletteRc => palette_rc::encode(depth.as_raw(), depth.width() as usize),
        };
        Ok(DepthPayload {
            codec: self.id() as i32,
            width: depth.width(),
            height: depth.height(),
            data,
        })
    }

    /// Decodes any depth payload, whatever codec wrote it.
    pub fn decode(payload: &DepthPayload) -> RgbdResult<DepthImage> {
        let kind = Self::from_wire(payload.codec)?;
        let (w, h) = (payload.width, payload.height);
        if w == 0 || h == 0 || u64::from(w) * u64::from(h) > MAX_PIXELS {
            return Err(RgbdError::corrupt(
                "depth",
                format!("refusing a {w}x{h} frame"),
            ));
        }
        let n = w as usize * h as usize;
        let pixels = match kind {
            Self::Raw => raw_png::decode_raw(&payload.data, n)?,
            Self::Png => return raw_png::decode_png(&payload.data, w, h),
            Self::RvlZstd { .. } => rvl::decode_zstd(&payload.data, n)?,
            Self::PaletteRc => palette_rc::decode(&payload.data, w as usize, h as usize)?,
        };
        DepthImage::from_raw(w, h, pixels)
            .ok_or_else(|| RgbdError::corrupt("depth", "decoded size mismatch"))
    }
}

impl std::str::FromStr for DepthCodecKind {
    type Err = RgbdError;

    fn from_str(s: &str) -> RgbdResult<Self> {
        match s {
            "raw" => Ok(Self::Raw),
            "png" => Ok(Self::Png),
            "rvl" | "rvl-zstd" | "rvl+zstd" => Ok(Self::RvlZstd { level: 1 }),
            "palette-rc" | "palette" => Ok(Self::PaletteRc),
            other => Err(RgbdError::Unsupported(format!(
                "depth codec `{other}` (expected raw, png, rvl-zstd or palette-rc)"
            ))),
        }
    }
}

#[cfg(test)]
pub(crate) mod test_frames {
    use crate::frame::DepthImage;

    /// A Kinect-like synthetic frame: a tilted plane quantised to disparity
    /// steps, noise, holes and a foreground box with a sharp edge.
    pub fn kinect_like(w: u32, h: u32, seed: u64) -> DepthImage {
        let mut s = seed | 1;
        let mut rnd = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        DepthImage::from_fn(w, h, |x, y| {
            let r = rnd();
            if r % 23 == 0 || (x < w / 8 && y > h / 2) {
                return image::Luma([0]);
            }
            let metres = if x > w / 2 && x < 3 * w / 4 && y > h / 3 {
                0.9
            } else {
                1.5 + 0.002 * f64::from(y)
            };
            // Kinect v1 depth from 11-bit disparity: z = 1 / (a - b d).
            let disparity = (1.0 / metres - 0.0) / 0.0029 + (r % 3) as f64 - 1.0;
            let z = 1.0 / (disparity.round() * 0.0029);
            image::Luma([(z * 5000.0).round() as u16])
        })
    }
}

#[cfg(test)]
mod tests {
    use super::test_frames::kinect_like;
    use super::*;

    #[test]
    fn every_codec_is_bit_exact() {
        for seed in [1, 2, 3] {
            let depth = kinect_like(97, 61, seed);
            for kind in [
                DepthCodecKind::Raw,
                DepthCodecKind::Png,
                DepthCodecKind::RvlZstd { level: 3 },
                DepthCodecKind::PaletteRc,
            ] {
                let payload = kind.encode(&depth).unwrap();
                let back = DepthCodecKind::decode(&payload).unwrap();
                assert_eq!(back, depth, "{}", kind.name());
            }
        }
    }

    #[test]
    fn edge_cases_round_trip() {
        let cases = [
            DepthImage::new(1, 1),
            DepthImage::from_pixel(5, 3, image::Luma([u16::MAX])),
            DepthImage::from_fn(17, 9, |x, y| {
                image::Luma([((x * 7919 + y * 104_729) % 65_536) as u16])
            }),
            DepthImage::from_fn(300, 2, |x, _| image::Luma([x as u16 * 211])),
        ];
        for depth in cases {
            for kind in [
                DepthCodecKind::RvlZstd { level: 1 },
                DepthCodecKind::PaletteRc,
            ] {
                let payload = kind.encode(&depth).unwrap();
                assert_eq!(
                    DepthCodecKind::decode(&payload).unwrap(),
                    depth,
                    "{}",
                    kind.name()
                );
            }
        }
    }

    #[test]
    fn corrupt_payloads_are_errors() {
        let depth = kinect_like(64, 48, 9);
        for kind in [
            DepthCodecKind::Raw,
            DepthCodecKind::Png,
            DepthCodecKind::RvlZstd { level: 1 },
            DepthCodecKind::PaletteRc,
        ] {
            let good = kind.encode(&depth).unwrap();
            let mut bad_sizes = good.clone();
            bad_sizes.width = 1 << 20;
            assert!(DepthCodecKind::decode(&bad_sizes).is_err());
            for cut in [0, 1, 5, good.data.len() / 2] {
                let mut truncated = good.clone();
                truncated.data.truncate(cut);
                // Must not panic; a truncated stream either errors or (range coder) yields other pixels.
                let _ = DepthCodecKind::decode(&truncated);
            }
            let mut flipped = good.clone();
            for (i, b) in flipped.data.iter_mut().enumerate() {
                *b ^= (i as u8).wrapping_mul(37);
            }
            let _ = DepthCodecKind::decode(&flipped);
        }
        let unknown = DepthPayload {
            codec: 99,
            width: 2,
            height: 2,
            data: vec![],
        };
        assert!(DepthCodecKind::decode(&unknown).is_err());
    }

    #[test]
    fn a_png_that_claims_more_pixels_than_the_payload_is_refused_before_decoding() {
        // A 4000x4000 16-bit PNG compresses to a few kB; declared as 64x48 it
        // must be refused from its header, not decoded into 32 MB first.
        let big = DepthImage::new(4000, 4000);
        let mut payload = DepthCodecKind::Png.encode(&big).unwrap();
        assert!(payload.data.len() < 100_000, "{}", payload.data.len());
        payload.width = 64;
        payload.height = 48;
        let e = DepthCodecKind::decode(&payload).unwrap_err().to_string();
        assert!(e.contains("png"), "{e}");
    }
}
