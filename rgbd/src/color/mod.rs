//! Colour codecs: what the edge turns an RGB frame into for the uplink.
//!
//! The learned semantic codec plugs into the same [`ColorCodec`] trait.

pub mod codeword_choice;
pub mod codeword_rc;
pub mod h264;
mod jpeg;
mod raw;

pub use h264::{H264Codec, H264Decoder, H264Settings};
pub use jpeg::{decode_jpeg, JpegCodec};
pub use raw::RawColorCodec;

use image::RgbImage;
use semlink_proto::pb::{ColorCodec as ColorCodecId, ColorPayload};

use crate::RgbdResult;

/// Largest frame either end agrees to decode: guards against a payload that
/// claims a huge size to exhaust memory.
pub const MAX_PIXELS: u64 = 4096 * 4096;

/// Inter-coded colour (H.264, the learned codec's grid stream): a keyframe every
/// this many frames, one a second at 30 fps, as `ffmpeg_image_transport`'s `-g 30`.
pub const DEFAULT_KEYFRAME_INTERVAL: u32 = 30;

pub trait ColorCodec: Send {
    fn id(&self) -> ColorCodecId;

    /// A short name for tables and logs, e.g. `jpeg-q90`.
    fn name(&self) -> String;

    fn encode(&mut self, rgb: &RgbImage) -> RgbdResult<ColorPayload>;

    fn decode(&mut self, payload: &ColorPayload) -> RgbdResult<RgbImage>;

    /// Makes the next frame decodable on its own (an inter-coded codec's
    /// keyframe); intra-only codecs already are.
    fn request_keyframe(&mut self) {}
}
