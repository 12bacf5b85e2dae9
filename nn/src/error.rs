//! The crate's one error type.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum NnError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {why}")]
    Invalid { path: PathBuf, why: String },
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    #[error("{path}: libtorch: {source}")]
    TorchAt {
        path: PathBuf,
        source: tch::TchError,
    },
    #[error("tensor shape: {0}")]
    Shape(String),
    #[error("bad input: {0}")]
    Input(String),
    #[error("{0}")]
    Data(String),
    #[error("plot: {0}")]
    Plot(String),
}

impl NnError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        NnError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub fn invalid(path: &Path, why: impl Into<String>) -> Self {
        NnError::Invalid {
            path: path.to_path_buf(),
            why: why.into(),
        }
    }

    pub fn torch(path: &Path, source: tch::TchError) -> Self {
        NnError::TorchAt {
            path: path.to_path_buf(),
            source,
        }
    }
}

pub type NnResult<T> = Result<T, NnError>;
