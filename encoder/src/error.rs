use std::path::PathBuf;

use semlink_proto::codewords::CodewordError;

/// Everything that can go wrong describing, exporting or running the edge encoder.
#[derive(Debug, thiserror::Error)]
pub enum EncoderError {
    #[error("encoder weights, {at}: {why}")]
    Weights { at: String, why: String },
    #[error("a codebook of {0} entries does not fit the 16-bit codeword indices (at most 65536)")]
    CodebookTooLarge(usize),
    #[error("a {width}x{height} frame does not fit the encoder: {why}")]
    FrameSize {
        width: usize,
        height: usize,
        why: String,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("not an ONNX model: {0}")]
    NotOnnx(String),
    #[error("not a semlink edge encoder graph: {0}")]
    Graph(String),
    #[error("tract, {during}: {why}")]
    Tract { during: &'static str, why: String },
    #[error("image is {found_w}x{found_h}, the encoder was loaded for {expected_w}x{expected_h}")]
    ImageSize {
        expected_w: usize,
        expected_h: usize,
        found_w: usize,
        found_h: usize,
    },
    #[error("RGB8 buffer of {found} bytes, expected {expected} ({width}x{height}x3)")]
    BufferLength {
        width: usize,
        height: usize,
        expected: usize,
        found: usize,
    },
    #[error("rate-aware code choice: {0}")]
    CodeChoice(#[from] semlink_rgbd::color::codeword_choice::CodeChoiceError),
    #[error("snr_db must be finite, got {0}")]
    Snr(f32),
    #[error(
        "the encoder produced codeword index {index}, outside its codebook of {codebook_size}"
    )]
    IndexOutOfRange { index: i64, codebook_size: usize },
    #[error(transparent)]
    Codewords(#[from] CodewordError),
}

pub type EncoderResult<T> = Result<T, EncoderError>;

impl EncoderError {
    pub(crate) fn weights(at: impl Into<String>, why: impl Into<String>) -> Self {
        Self::Weights {
            at: at.into(),
            why: why.into(),
        }
    }

    pub(crate) fn tract(
        during: &'static str,
    ) -> impl FnOnce(tract_onnx::prelude::TractError) -> Self {
        move |e| Self::Tract {
            during,
            why: format!("{e:#}"),
        }
    }
}
