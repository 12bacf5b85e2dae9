//! RGB-D data shared by the semlink edge and cloud.
//!
//! Data path order: [`frame`] (typed RGB-D captures) → [`tum`] (TUM-layout dumps:
//! read, associate, write; [`registration`]: colour registered to depth as a
//! dump's frames load, for cameras whose depth is not) → [`color`] and [`depth`]
//! (the codecs that put a frame on the wire) → [`quality`] (how much a lossy codec
//! changed it).

pub mod color;
pub mod depth;
pub mod error;
pub mod frame;
pub mod labels;
pub mod quality;
/// The adaptive binary range coder under palette-rc depth and the entropy-coded codeword grid.
mod range_coder;
pub mod registration;
pub mod stamp;
pub mod tum;

pub use error::{RgbdError, RgbdResult};
pub use frame::{DepthImage, RgbdFrame};

pub mod prelude {
    pub use crate::color::{ColorCodec, JpegCodec, RawColorCodec};
    pub use crate::depth::DepthCodecKind;
    pub use crate::error::{RgbdError, RgbdResult};
    pub use crate::frame::{DepthImage, RgbdFrame};
    pub use crate::quality::psnr_db;
    pub use crate::tum::{Association, TumDump, TumDumpWriter};
    pub use image::RgbImage;
}
