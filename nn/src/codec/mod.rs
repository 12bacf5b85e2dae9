//! The learned semantic codec (the paper's Sections II–III) and its baselines in
//! libtorch: [`model::SemanticCodec`] (ours, its no-attention ablation and VQ-VAE),
//! [`deepjscc::DeepJscc`], the simulated [`channel`], training ([`train`]) and the
//! model directory ([`manifest`]).

pub mod blocks;
pub mod channel;
pub mod config;
pub mod deepjscc;
pub mod distill;
pub mod images;
pub mod model;
pub mod net;
pub mod quality;
pub mod quantizer;
pub mod train;

pub use config::{CodecConfig, CodecKind};
pub use model::{Path, SemanticCodec};
pub use net::CodecNet;
