//! H.264 through Cisco's OpenH264, which the `openh264` crate builds from source
//! (BSD; no system library, so it cross-builds into the static robot agent).
//! It is what ROS users stream colour with, so semlink carries it both as a
//! baseline in the harness and as a wire codec.
//!
//! Unlike JPEG it is inter-coded: a P frame only decodes on top of the frame
//! before it. The decoder therefore follows the chain by sequence number and
//! refuses a P frame whose predecessor it did not decode ([`H264Error::ReferenceLost`])
//! instead of handing OpenH264 a frame it would "conceal" into garbage; the
//! cloud then asks the edge for a keyframe.

use image::RgbImage;
use openh264::encoder::{
    BitRate, Complexity, Encoder, EncoderConfig, FrameRate, FrameType, IntraFramePeriod, QpRange,
    RateControlMode,
};
use openh264::formats::{RgbSliceU8, YUVBuffer, YUVSource};
use openh264::OpenH264API;
use semlink_proto::pb::{ColorCodec as ColorCodecId, ColorPayload};

use super::{ColorCodec, DEFAULT_KEYFRAME_INTERVAL, MAX_PIXELS};
use crate::{RgbdError, RgbdResult};

/// A mid-range quantizer: ~2-4 KB per 640x480 frame of an indoor scene.
pub const DEFAULT_QP: u8 = 30;
/// H.264's quantizer range.
pub const MAX_QP: u8 = 51;

/// What the encoder is told: a fixed quantizer (so that the bytes follow the
/// picture, not a rate controller's history) and the keyframe interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct H264Settings {
    /// 0 (best) ..= 51 (smallest).
    pub qp: u8,
    /// A keyframe every this many frames (0: only the first and those asked for).
    pub keyframe_interval: u32,
}

impl Default for H264Settings {
    fn default() -> Self {
        Self {
            qp: DEFAULT_QP,
            keyframe_interval: DEFAULT_KEYFRAME_INTERVAL,
        }
    }
}

impl H264Settings {
    pub fn validate(&self) -> RgbdResult<()> {
        if self.qp > MAX_QP {
            return Err(h264_err(format!(
                "quantizer must be 0..={MAX_QP}, got {}",
                self.qp
            )));
        }
        Ok(())
    }
}

/// Why an H.264 frame did not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum H264Error {
    /// A P frame whose reference (the frame before it) was not decoded.
    #[error(
        "frame {sequence} needs frame {needed} as its reference, {}: waiting for a keyframe",
        match last_decoded { Some(l) => format!("the last frame decoded is {l}"), None => "which was not decoded (the chain is broken)".into() }
    )]
    ReferenceLost {
        sequence: u64,
        needed: u64,
        last_decoded: Option<u64>,
    },
    #[error("{0}")]
    Corrupt(String),
}

/// What NAL unit types an Annex B access unit holds: total on any bytes.
fn nal_types(data: &[u8]) -> impl Iterator<Item = u8> + '_ {
    let mut i = 0usize;
    std::iter::from_fn(move || {
        // A start code is 00 00 01 (a 4-byte 00 00 00 01 ends in the same 3).
        while i + 3 < data.len() {
            if data[i] == 0 && data[i + 1] == 0 && data[i + 2] == 1 {
                let header = data[i + 3];
                i += 4;
                return Some(header & 0x1f);
            }
            i += 1;
        }
        None
    })
}

/// NAL unit type 5: a slice of an IDR picture, which references nothing.
const NAL_IDR_SLICE: u8 = 5;

/// True when the access unit is an IDR picture (decodes on its own).
pub fn is_keyframe(data: &[u8]) -> bool {
    nal_types(data).any(|t| t == NAL_IDR_SLICE)
}

/// Decodes one session's H.264 frames in sequence order.
pub struct H264Decoder {
    decoder: openh264::decoder::Decoder,
    width: u32,
    height: u32,
    /// The last frame decoded, its access unit and its picture, while the chain
    /// from its keyframe holds.
    last: Option<(u64, Vec<u8>, RgbImage)>,
}

impl H264Decoder {
    /// A decoder for `width x height` frames; any other size is refused.
    pub fn new(width: u32, height: u32) -> RgbdResult<Self> {
        check_size(width, height)?;
        let decoder = openh264::decoder::Decoder::new().map_err(|e| h264_err(e.to_string()))?;
        Ok(Self {
            decoder,
            width,
            height,
            last: None,
        })
    }

    /// The frame the chain stands at: a P frame decodes only as its successor.
    pub fn last_decoded(&self) -> Option<u64> {
        self.last.as_ref().map(|(s, ..)| *s)
    }

    /// Decodes frame `sequence`'s access unit. A P frame is decoded only if frame
    /// `sequence - 1` was; any failure breaks the chain until the next keyframe.
    ///
    /// Allocation is bounded by OpenH264 itself, which decodes at most level 5.2
    /// (36 864 macroblocks, 9.4 Mpixel) whatever a stream's SPS claims; the
    /// picture is then checked against the session's size before conversion.
    pub fn decode(&mut self, data: &[u8], sequence: u64) -> Result<RgbImage, H264Error> {
        // The frame just decoded, sent again byte for byte (the cloud decoded
        // it, then could not store it and asked for it again): its picture, not
        // a second decode on top of itself, which would break the chain.
        if let Some((s, unit, img)) = &self.last {
            if *s == sequence && unit.as_slice() == data {
                return Ok(img.clone());
            }
        }
        let needed = sequence.saturating_sub(1);
        let last_decoded = self.last_decoded();
        if !is_keyframe(data) && (sequence == 0 || last_decoded != Some(needed)) {
            self.last = None;
            return Err(H264Error::ReferenceLost {
                sequence,
                needed,
                last_decoded,
            });
        }
        self.last = None;
        let (w, h) = (self.width as usize, self.height as usize);
        let yuv = self
            .decoder
            .decode(data)
            .map_err(|e| H264Error::Corrupt(e.to_string()))?
            .ok_or_else(|| H264Error::Corrupt("no picture in the access unit".into()))?;
        if yuv.dimensions() != (w, h) {
            let (fw, fh) = yuv.dimensions();
            return Err(H264Error::Corrupt(format!(
                "the stream is {fw}x{fh}, the session is {w}x{h}"
            )));
        }
        let mut rgb = vec![0u8; 3 * w * h];
        yuv.write_rgb8(&mut rgb);
        let img = RgbImage::from_raw(self.width, self.height, rgb)
            .ok_or_else(|| H264Error::Corrupt("decoded buffer has the wrong size".into()))?;
        self.last = Some((sequence, data.to_vec(), img.clone()));
        Ok(img)
    }
}

/// The edge's encoder (and, for round trips and the harness, a decoder that
/// takes frames in the order they were encoded).
pub struct H264Codec {
    settings: H264Settings,
    encoder: Option<(u32, u32, Encoder, YUVBuffer)>,
    decoder: Option<H264Decoder>,
    /// The next frame `decode` takes (stream order, from 1).
    decoded: u64,
    keyframe_wanted: bool,
    last_frame_type: Option<FrameType>,
}

impl H264Codec {
    pub fn new(settings: H264Settings) -> RgbdResult<Self> {
        settings.validate()?;
        Ok(Self {
            settings,
            encoder: None,
            decoder: None,
            decoded: 0,
            keyframe_wanted: false,
            last_frame_type: None,
        })
    }

    pub fn settings(&self) -> H264Settings {
        self.settings
    }

    /// Whether the last frame encoded was a keyframe.
    pub fn last_was_keyframe(&self) -> bool {
        self.last_frame_type == Some(FrameType::IDR)
    }

    fn encoder_for(&mut self, w: u32, h: u32) -> RgbdResult<&mut (u32, u32, Encoder, YUVBuffer)> {
        if self
            .encoder
            .as_ref()
            .is_none_or(|(ew, eh, ..)| (*ew, *eh) != (w, h))
        {
            check_size(w, h)?;
            let qp = self.settings.qp;
            let config = EncoderConfig::new()
                // Quality mode clamped to one quantizer: constant quality, and
                // never a skipped frame (the rate controller's skip would leave
                // the cloud without a picture for that frame).
                .rate_control_mode(RateControlMode::Quality)
                .qp(QpRange::new(qp, qp))
                // A rate (near the level's 288 Mbit/s cap) that no frame at a
                // usable quantizer reaches, so that frame skipping, which
                // OpenH264 wants on in this mode, never drops a frame.
                .bitrate(BitRate::from_bps(240_000_000))
                .max_frame_rate(FrameRate::from_hz(30.0))
                .skip_frames(true)
                .complexity(Complexity::Low)
                // Background detection marks static-looking blocks as skipped,
                // which on a robot's moving camera drops real motion.
                .background_detection(false)
                .scene_change_detect(false)
                .intra_frame_period(IntraFramePeriod::from_num_frames(
                    self.settings.keyframe_interval,
                ))
                // One thread: the edge's encode thread is the budget.
                .num_threads(1);
            let encoder = Encoder::with_api_config(OpenH264API::from_source(), config)
                .map_err(|e| h264_err(e.to_string()))?;
            let yuv = YUVBuffer::new(w as usize, h as usize);
            self.encoder = Some((w, h, encoder, yuv));
        }
        self.encoder
            .as_mut()
            .ok_or_else(|| h264_err("encoder not initialised"))
    }
}

impl ColorCodec for H264Codec {
    fn id(&self) -> ColorCodecId {
        ColorCodecId::H264
    }

    fn name(&self) -> String {
        format!(
            "h264-qp{}-g{}",
            self.settings.qp, self.settings.keyframe_interval
        )
    }

    fn encode(&mut self, rgb: &RgbImage) -> RgbdResult<ColorPayload> {
        let (w, h) = rgb.dimensions();
        let force = std::mem::take(&mut self.keyframe_wanted);
        let (_, _, encoder, yuv) = self.encoder_for(w, h)?;
        yuv.read_rgb8(RgbSliceU8::new(rgb.as_raw(), (w as usize, h as usize)));
        if force {
            encoder.force_intra_frame();
        }
        let stream = encoder.encode(&*yuv).map_err(|e| h264_err(e.to_string()))?;
        let frame_type = stream.frame_type();
        let data = stream.to_vec();
        self.last_frame_type = Some(frame_type);
        if data.is_empty() {
            return Err(h264_err(format!(
                "the encoder gave no picture ({frame_type:?})"
            )));
        }
        Ok(ColorPayload {
            codec: ColorCodecId::H264 as i32,
            data,
        })
    }

    fn decode(&mut self, payload: &ColorPayload) -> RgbdResult<RgbImage> {
        let first = self.decoder.is_none();
        if first {
            // The size is the stream's: this path decodes what this codec encoded.
            let (w, h) = self
                .encoder
                .as_ref()
                .map(|(w, h, ..)| (*w, *h))
                .ok_or_else(|| h264_err("decode before any encode: use H264Decoder"))?;
            self.decoder = Some(H264Decoder::new(w, h)?);
        }
        self.decoded += 1;
        let sequence = self.decoded;
        let decoder = self
            .decoder
            .as_mut()
            .ok_or_else(|| h264_err("decoder not initialised"))?;
        decoder
            .decode(&payload.data, sequence)
            .map_err(|e| h264_err(e.to_string()))
    }

    fn request_keyframe(&mut self) {
        self.keyframe_wanted = true;
    }
}

/// OpenH264 takes even sizes up to 3840x2160 (its YUV 4:2:0 planes halve both).
fn check_size(w: u32, h: u32) -> RgbdResult<()> {
    let (big, small) = (w.max(h), w.min(h));
    if w == 0
        || h == 0
        || !w.is_multiple_of(2)
        || !h.is_multiple_of(2)
        || big > 3840
        || small > 2160
    {
        return Err(h264_err(format!(
            "{w}x{h}: H.264 here takes even sizes up to 3840x2160"
        )));
    }
    debug_assert!(u64::from(w) * u64::from(h) <= MAX_PIXELS);
    Ok(())
}

fn h264_err(why: impl Into<String>) -> RgbdError {
    RgbdError::ColorCodec {
        codec: "H.264".into(),
        why: why.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::quality::psnr_db;

    /// A textured scene panning by `shift` pixels per frame.
    fn scene(w: u32, h: u32, shift: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            let (u, v) = ((x + shift) as f32, y as f32);
            let a = (u * 0.21).sin() * (v * 0.17).cos();
            let b = ((u + v) * 0.09).sin();
            image::Rgb([
                (128.0 + 90.0 * a) as u8,
                (128.0 + 60.0 * b) as u8,
                (128.0 + 50.0 * (a - b)) as u8,
            ])
        })
    }

    fn codec(qp: u8, interval: u32) -> H264Codec {
        H264Codec::new(H264Settings {
            qp,
            keyframe_interval: interval,
        })
        .unwrap()
    }

    #[test]
    fn a_sequence_round_trips_and_p_frames_are_smaller() {
        let mut c = codec(24, 10);
        let mut sizes = Vec::new();
        for i in 0..12 {
            let img = scene(96, 64, i);
            let p = c.encode(&img).unwrap();
            assert_eq!(is_keyframe(&p.data), i % 10 == 0, "frame {i}");
            sizes.push(p.data.len());
            let back = c.decode(&p).unwrap();
            let q = psnr_db(&img, &back).unwrap();
            assert!(q > 30.0, "frame {i}");
        }
        let p_mean = sizes[1..10].iter().sum::<usize>() as f64 / 9.0;
        assert!(p_mean < sizes[0] as f64 * 0.7, "{sizes:?}");
    }

    #[test]
    fn the_quantizer_orders_size_and_quality() {
        let img = scene(96, 64, 0);
        let (mut fine, mut coarse) = (codec(20, 30), codec(44, 30));
        let (a, b) = (fine.encode(&img).unwrap(), coarse.encode(&img).unwrap());
        assert!(b.data.len() < a.data.len());
        let (qa, qb) = (
            psnr_db(&img, &fine.decode(&a).unwrap()).unwrap(),
            psnr_db(&img, &coarse.decode(&b).unwrap()).unwrap(),
        );
        assert!(qa > qb + 3.0, "{qa} vs {qb}");
    }

    #[test]
    fn a_p_frame_without_its_reference_is_refused_until_a_keyframe() {
        let mut enc = codec(30, 0);
        let frames: Vec<_> = (0..4)
            .map(|i| enc.encode(&scene(64, 48, i)).unwrap().data)
            .collect();
        enc.request_keyframe();
        let key = enc.encode(&scene(64, 48, 4)).unwrap().data;
        assert!(enc.last_was_keyframe());
        assert!(is_keyframe(&key));

        let mut dec = H264Decoder::new(64, 48).unwrap();
        dec.decode(&frames[0], 1).unwrap();
        // Frame 2 was lost: frame 3 must not be decoded on top of frame 1.
        let err = dec.decode(&frames[2], 3).unwrap_err();
        assert!(
            matches!(
                err,
                H264Error::ReferenceLost {
                    sequence: 3,
                    needed: 2,
                    last_decoded: Some(1)
                }
            ),
            "{err}"
        );
        // Nor its successor: the chain stays broken.
        assert!(dec.decode(&frames[3], 4).is_err());
        let five = dec.decode(&key, 5).unwrap();
        assert_eq!(dec.last_decoded(), Some(5));
        // Frame 5 sent again (a RETRY): the same picture, and the chain holds.
        assert_eq!(dec.decode(&key, 5).unwrap(), five);
        assert_eq!(dec.last_decoded(), Some(5));
    }

    #[test]
    fn a_stream_of_another_size_or_odd_sizes_is_refused() {
        let mut enc = codec(30, 30);
        let key = enc.encode(&scene(64, 48, 0)).unwrap().data;
        let mut dec = H264Decoder::new(96, 64).unwrap();
        assert!(matches!(dec.decode(&key, 1), Err(H264Error::Corrupt(_))));
        assert!(codec(30, 30).encode(&scene(63, 48, 0)).is_err());
        assert!(H264Decoder::new(0, 48).is_err());
        assert!(H264Settings {
            qp: 52,
            keyframe_interval: 30
        }
        .validate()
        .is_err());
    }

    #[test]
    fn hostile_bytes_give_errors_not_panics() {
        let mut enc = codec(30, 30);
        let key = enc.encode(&scene(64, 48, 0)).unwrap().data;
        let mut dec = H264Decoder::new(64, 48).unwrap();
        let mut rng = 0x9e37_79b9_u32;
        for round in 0..200u64 {
            let mut data = key.clone();
            for _ in 0..(1 + round % 8) {
                rng ^= rng << 13;
                rng ^= rng >> 17;
                rng ^= rng << 5;
                let i = rng as usize % data.len();
                data[i] ^= 1 << (rng % 8);
            }
            if round % 3 == 0 {
                data.truncate(rng as usize % data.len());
            }
            let _ = dec.decode(&data, round + 1);
        }
        for junk in [
            &[][..],
            &[0, 0, 1][..],
            &[0, 0, 1, 0x65, 0xff][..],
            &[0u8; 64][..],
        ] {
            let _ = dec.decode(junk, 1);
        }
        // And it still decodes a good keyframe afterwards.
        dec.decode(&key, 1000).unwrap();
    }

    #[test]
    fn nal_scanning_is_total() {
        assert!(!is_keyframe(&[]));
        assert!(!is_keyframe(&[0, 0, 1]));
        assert!(is_keyframe(&[0, 0, 0, 1, 0x65]));
        assert!(!is_keyframe(&[0, 0, 1, 0x41, 0, 0]));
    }
}
