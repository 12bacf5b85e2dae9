//! semlink edge encoder: the edge half of the learned colour codec.
//!
//! Data path: [`fold`] (BatchNorms folded into their convolutions, in plain
//! Rust so the graph's bytes are the same on every CPU) → [`weights`] (the
//! trained convolutions, SNR attention and VQ codebook as plain data) →
//! [`graph`] (their ONNX graph, what ships to the robot) → [`runner`] (tract
//! runs the graph on a frame: RGB8 → codeword indices, packed by
//! `semlink_proto::codewords`). [`reference`] is the same forward pass in
//! naive loops, which the tests hold tract to; [`synthetic`] makes random
//! weights of a given architecture for tests and timings.
//!
//! No libtorch here: the cloud's decoder lives in `semlink-nn`.

pub mod error;
pub mod fold;
pub mod graph;
pub mod reference;
pub mod runner;
pub mod synthetic;
pub mod weights;

pub use error::{EncoderError, EncoderResult};
pub use graph::to_onnx;
pub use runner::OnnxEncoder;
pub use weights::EdgeEncoderWeights;

pub mod prelude {
    pub use crate::error::{EncoderError, EncoderResult};
    pub use crate::graph::to_onnx;
    pub use crate::runner::OnnxEncoder;
    pub use crate::weights::{
        ConvWeights, EdgeEncoderWeights, EncoderLayer, SnrAttention, MAX_CODEBOOK_SIZE,
    };
    pub use semlink_proto::codewords::{bits_for, CodewordGrid};
}
