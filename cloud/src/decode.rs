//! Wire frame → decoded colour and depth, validated against the session.

use std::sync::Arc;
use std::time::Instant;

use image::RgbImage;
use semlink_proto::pb;
use semlink_proto::Intrinsics;
use semlink_rgbd::color::{ColorCodec, H264Decoder, JpegCodec, RawColorCodec};
use semlink_rgbd::depth::DepthCodecKind;
use semlink_rgbd::DepthImage;

use crate::codec::learned::{LearnedColorDecoder, LearnedModel};
use crate::{CloudError, CloudResult};

/// What a session agreed on in its hello.
#[derive(Debug, Clone)]
pub struct SessionFormat {
    pub color_codec: pb::ColorCodec,
    pub depth_codec: DepthCodecKind,
    pub width: u32,
    pub height: u32,
    /// The learned codec's model, checked against the hello's id and hash.
    pub learned: Option<Arc<LearnedModel>>,
}

impl SessionFormat {
    /// The same stream format: a run's decoder (and an H.264 reference chain)
    /// carries over from one session to the next when this holds.
    pub fn same_as(&self, other: &SessionFormat) -> bool {
        self.color_codec == other.color_codec
            && self.depth_codec == other.depth_codec
            && (self.width, self.height) == (other.width, other.height)
            && match (&self.learned, &other.learned) {
                (None, None) => true,
                (Some(a), Some(b)) => Arc::ptr_eq(a, b),
                _ => false,
            }
    }
}

/// A decoded frame; either half may be absent (they are paired later).
#[derive(Debug, Clone)]
pub struct DecodedFrame {
    pub sequence: u64,
    pub intrinsics: Intrinsics,
    pub rgb: Option<(u64, RgbImage)>,
    pub depth: Option<(u64, DepthImage)>,
    pub color_bytes: usize,
    pub depth_bytes: usize,
    pub edge_dropped_total: u64,
    pub decode_us: u32,
}

/// The session's colour decoder: the learned one decodes at each frame's SNR.
enum ColourDecoder {
    Classical(Box<dyn ColorCodec>),
    Learned(LearnedColorDecoder),
    /// Inter-coded: decodes in sequence order; a frame whose reference was lost
    /// is refused (no resend can fix it) and a keyframe asked for.
    H264(H264Decoder),
}

/// A lost H.264 reference is asked for again after this many frames without a
/// keyframe (the first request or its answer may itself have been lost).
pub const KEYFRAME_REQUEST_REPEAT_FRAMES: u64 = 15;

pub struct FrameDecoder {
    format: SessionFormat,
    color: ColourDecoder,
    /// The sequence a keyframe was last asked for at, while none has come.
    keyframe_asked_at: Option<u64>,
    /// The last frame's colour was lost and the edge should be asked now.
    keyframe_wanted: bool,
}

impl FrameDecoder {
    pub fn new(format: SessionFormat) -> CloudResult<Self> {
        let color = match (format.color_codec, &format.learned) {
            (pb::ColorCodec::Jpeg, _) => ColourDecoder::Classical(Box::new(
                JpegCodec::new(90)?.expecting(format.width, format.height),
            )),
            (pb::ColorCodec::Raw, _) => ColourDecoder::Classical(Box::new(RawColorCodec {
                width: format.width,
                height: format.height,
            })),
            (pb::ColorCodec::H264, _) => {
                ColourDecoder::H264(H264Decoder::new(format.width, format.height)?)
            }
            (pb::ColorCodec::LearnedVq, Some(model)) => ColourDecoder::Learned(
                LearnedColorDecoder::new(Arc::clone(model), format.width, format.height),
            ),
            (other, _) => {
                return Err(CloudError::Unsupported(format!(
                    "colour codec {} is not served by this cloud (no model loaded)",
                    other.as_str_name()
                )))
            }
        };
        Ok(Self {
            format,
            color,
            keyframe_asked_at: None,
            keyframe_wanted: false,
        })
    }

    /// Whether the frame just processed should carry a keyframe request: once
    /// per broken chain, repeated every [`KEYFRAME_REQUEST_REPEAT_FRAMES`].
    pub fn take_keyframe_request(&mut self) -> bool {
        std::mem::take(&mut self.keyframe_wanted)
    }

    fn note_colour_lost(&mut self, sequence: u64) {
        let due = self
            .keyframe_asked_at
            .is_none_or(|at| sequence < at || sequence - at >= KEYFRAME_REQUEST_REPEAT_FRAMES);
        if due {
            self.keyframe_asked_at = Some(sequence);
            self.keyframe_wanted = true;
        }
    }

    /// A learned session's frames must name its model: one whose header names
    /// another model (or hash) is refused, not decoded with the wrong weights.
    fn check_model(&self, header: &pb::FrameHeader) -> CloudResult<()> {
        let ColourDecoder::Learned(dec) = &self.color else {
            return Ok(());
        };
        let model = dec.model();
        if header.model_id != model.model_id || !model.matches_sha256(&header.model_sha256) {
            return Err(CloudError::MalformedFrame(format!(
                "frame header names model `{}` (sha256 {}), the session was opened for `{}` (sha256 {})",
                header.model_id,
                crate::codec::learned::hex(&header.model_sha256),
                model.model_id,
                model.encoder_sha256
            )));
        }
        Ok(())
    }

    pub fn process(&mut self, frame: &pb::Frame) -> CloudResult<DecodedFrame> {
        let t0 = Instant::now();
        let header = frame
            .header
            .as_ref()
            .ok_or(CloudError::MalformedFrame("frame without header".into()))?;
        let intrinsics = header.checked_intrinsics()?;
        let (w, h) = (self.format.width, self.format.height);
        if (header.width, header.height) != (w, h) {
            return Err(CloudError::MalformedFrame(format!(
                "header says {}x{}, the session was opened for {w}x{h}",
                header.width, header.height
            )));
        }
        if frame.color.is_none() && frame.depth.is_none() {
            return Err(CloudError::MalformedFrame(
                "frame carries neither colour nor depth".into(),
            ));
        }
        self.check_model(header)?;
        let rgb = match &frame.color {
            Some(c) => {
                if c.codec != self.format.color_codec as i32 || header.color_codec != c.codec {
                    return Err(CloudError::MalformedFrame(format!(
                        "colour codec {} differs from the session's {}",
                        c.codec,
                        self.format.color_codec.as_str_name()
                    )));
                }
                let decoded = match &mut self.color {
                    ColourDecoder::Classical(codec) => codec.decode(c).map_err(CloudError::from),
                    ColourDecoder::Learned(dec) => dec.decode_at(c, header.snr_db, header.sequence),
                    // Any H.264 failure breaks the chain until a keyframe.
                    ColourDecoder::H264(dec) => dec
                        .decode(&c.data, header.sequence)
                        .map_err(|e| CloudError::ReferenceLost(format!("H.264: {e}"))),
                };
                // The chain bookkeeping of the inter-coded decoders, in one place:
                // a decoded frame ends the wait for a keyframe, a lost reference asks.
                let img = match decoded {
                    Ok(img) => {
                        self.keyframe_asked_at = None;
                        img
                    }
                    Err(e) => {
                        if matches!(e, CloudError::ReferenceLost(_)) {
                            self.note_colour_lost(header.sequence);
                        }
                        return Err(e);
                    }
                };
                check_size("colour image", img.dimensions(), (w, h))?;
                Some((header.rgb_stamp_ns, img))
            }
            None => None,
        };
        let depth = match &frame.depth {
            Some(d) => {
                if d.codec != self.format.depth_codec.id() as i32 {
                    return Err(CloudError::MalformedFrame(format!(
                        "depth codec {} differs from the session's {}",
                        d.codec,
                        self.format.depth_codec.name()
                    )));
                }
                check_size("depth image", (d.width, d.height), (w, h))?;
                Some((header.depth_stamp_ns, DepthCodecKind::decode(d)?))
            }
            None => None,
        };
        Ok(DecodedFrame {
            sequence: header.sequence,
            intrinsics,
            rgb,
            depth,
            color_bytes: frame.color.as_ref().map_or(0, |c| c.data.len()),
            depth_bytes: frame.depth.as_ref().map_or(0, |d| d.data.len()),
            edge_dropped_total: header.edge_dropped_total,
            decode_us: t0.elapsed().as_micros().min(u128::from(u32::MAX)) as u32,
        })
    }
}

fn check_size(what: &'static str, found: (u32, u32), expected: (u32, u32)) -> CloudResult<()> {
    if found == expected {
        return Ok(());
    }
    Err(CloudError::Rgbd(semlink_rgbd::RgbdError::Dimensions {
        what,
        expected_w: expected.0,
        expected_h: expected.1,
        found_w: found.0,
        found_h: found.1,
    }))
}
