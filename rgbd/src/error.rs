use std::path::PathBuf;

/// Everything that can go wrong reading, writing or coding RGB-D data.
/// Variants that concern a file name it, so a bad dump points at its culprit.
#[derive(Debug, thiserror::Error)]
pub enum RgbdError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: {why}")]
    Parse {
        path: PathBuf,
        line: usize,
        why: String,
    },
    #[error("{path}: cannot decode image: {why}")]
    Image { path: PathBuf, why: String },
    #[error("{path}: expected {expected}, found {found}")]
    PixelFormat {
        path: PathBuf,
        expected: &'static str,
        found: String,
    },
    #[error("{what}: expected {expected_w}x{expected_h}, found {found_w}x{found_h}")]
    Dimensions {
        what: &'static str,
        expected_w: u32,
        expected_h: u32,
        found_w: u32,
        found_h: u32,
    },
    #[error("JPEG: {0}")]
    Jpeg(String),
    /// A colour codec outside this crate (the learned codec) failed.
    #[error("{codec} colour codec: {why}")]
    ColorCodec { codec: String, why: String },
    #[error("corrupt {codec} depth payload: {why}")]
    CorruptDepth { codec: &'static str, why: String },
    #[error("unsupported codec: {0}")]
    Unsupported(String),
}

pub type RgbdResult<T> = Result<T, RgbdError>;

impl RgbdError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn corrupt(codec: &'static str, why: impl Into<String>) -> Self {
        Self::CorruptDepth {
            codec,
            why: why.into(),
        }
    }
}
