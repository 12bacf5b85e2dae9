use std::path::PathBuf;

use semlink_rgbd::RgbdError;

/// Everything that can go wrong generating, writing or reading simulated data.
/// Variants that concern a file name it.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: output directory is not empty (pass --force to write into it)")]
    NotEmpty { path: PathBuf },
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("scene generation: {0}")]
    Placement(String),
    #[error(transparent)]
    Rgbd(#[from] RgbdError),
}

pub type SimResult<T> = Result<T, SimError>;

impl SimError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}
