#[derive(Debug, thiserror::Error)]
pub enum EdgeError {
    #[error(transparent)]
    Rgbd(#[from] semlink_rgbd::RgbdError),
    #[error("no camera intrinsics: put a camera.txt in the dump ({0})")]
    NoIntrinsics(String),
    #[error("cannot connect to {url}: {why}")]
    Connect { url: String, why: String },
    #[error("the cloud refused the session: {0}")]
    Refused(String),
    #[error("gave up after {attempts} connection attempts: {last}")]
    GaveUp { attempts: u32, last: String },
    #[error("{0}")]
    Config(String),
    #[error("source: {0}")]
    Source(String),
    #[error(transparent)]
    Convert(#[from] crate::capture::ConvertError),
    #[error("model: {0}")]
    Model(String),
}

pub type EdgeResult<T> = Result<T, EdgeError>;
