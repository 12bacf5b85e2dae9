use tonic::Status;

#[derive(Debug, thiserror::Error)]
pub enum CloudError {
    #[error("invalid or missing bearer token")]
    Unauthenticated,
    /// A valid token that does not open this robot.
    #[error("{0}")]
    PermissionDenied(String),
    #[error("{0}")]
    BadHello(String),
    #[error("{0}")]
    Unsupported(String),
    #[error("malformed frame: {0}")]
    MalformedFrame(String),
    /// An inter-coded frame whose reference (the frame before) was not decoded:
    /// refused like a malformed one, and the edge is asked for a keyframe.
    #[error("reference lost: {0}")]
    ReferenceLost(String),
    #[error(transparent)]
    Rgbd(#[from] semlink_rgbd::RgbdError),
    #[error(transparent)]
    Proto(#[from] semlink_proto::ProtoError),
    #[error(transparent)]
    Nn(#[from] semlink_nn::NnError),
    /// A configured limit is reached (the message names it).
    #[error("{0}")]
    ResourceExhausted(String),
    #[error("{0}")]
    Internal(String),
}

pub type CloudResult<T> = Result<T, CloudError>;

impl CloudError {
    /// A failure of the cloud itself (its disk, an internal fault), not of the
    /// input: the same frame may well be taken later, so it must not be
    /// answered as rejected (the edge would drop it).
    pub fn is_retryable(&self) -> bool {
        matches!(
            self,
            CloudError::Internal(_) | CloudError::Rgbd(semlink_rgbd::RgbdError::Io { .. })
        )
    }
}

impl From<CloudError> for Status {
    fn from(e: CloudError) -> Self {
        let msg = e.to_string();
        match e {
            CloudError::Unauthenticated => Status::unauthenticated(msg),
            CloudError::PermissionDenied(_) => Status::permission_denied(msg),
            CloudError::BadHello(_)
            | CloudError::MalformedFrame(_)
            | CloudError::ReferenceLost(_)
            | CloudError::Proto(_) => Status::invalid_argument(msg),
            CloudError::Unsupported(_) => Status::failed_precondition(msg),
            CloudError::Rgbd(_) => Status::invalid_argument(msg),
            CloudError::ResourceExhausted(_) => Status::resource_exhausted(msg),
            CloudError::Internal(_) | CloudError::Nn(_) => Status::internal(msg),
        }
    }
}
