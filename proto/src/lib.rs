//! semlink wire format.
//!
//! - [`pb`]: the generated protobuf messages and the `Uplink` gRPC service.
//! - [`convert`]: checked conversions from wire messages into domain values.
//! - [`manifest`]: the model manifest both ends check a model against.
//! - [`codewords`]: the learned codec's bit-packed codeword grid (`ColorPayload.data`).

pub mod codewords;
pub mod convert;
pub mod manifest;

/// Generated protobuf types (prost) and gRPC stubs (tonic), package `semlink.v1`.
#[allow(clippy::all, clippy::pedantic, missing_docs)]
pub mod pb {
    tonic::include_proto!("semlink.v1");
}

pub use codewords::{CodewordError, CodewordGrid};
pub use convert::{Intrinsics, ProtoError};

pub mod prelude {
    pub use crate::codewords::{CodewordError, CodewordGrid};
    pub use crate::convert::{Intrinsics, ProtoError};
    pub use crate::pb::{
        AckStatus, CameraIntrinsics, ColorCodec, ColorPayload, DepthCodec, DepthPayload,
        DownlinkMessage, Frame, FrameAck, FrameHeader, SessionAccepted, SessionHello,
        UplinkMessage,
    };
}
