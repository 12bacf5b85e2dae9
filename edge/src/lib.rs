//! semlink edge agent.
//!
//! Data path: [`capture`] (RGB-D sources, recording) → [`encode`] (colour and
//! depth codecs into wire frames; [`quantize`]: the learned colour codec, VQ
//! codeword indices from the encoder model) → [`queue`] (bounded send queue,
//! overflowing into the on-disk [`spool`]) → [`uplink`] (gRPC stream with acks and reconnect). [`pipeline`] owns the threads that
//! join them; [`agent`] builds all of it from a [`config`], with the encoder
//! [`model`] fetched and verified first; [`service`] talks to systemd;
//! [`bench`] measures the codecs.

pub mod agent;
pub mod bench;
pub mod capture;
pub mod config;
pub mod encode;
pub mod error;
pub mod model;
pub mod pipeline;
pub mod quantize;
pub mod queue;
pub mod service;
pub mod spool;
pub mod summary;
pub mod uplink;

pub use error::{EdgeError, EdgeResult};

pub mod prelude {
    pub use crate::capture::{DumpSource, Pace, RgbdSource};
    pub use crate::encode::{ColorChoice, FrameEncoder};
    pub use crate::error::{EdgeError, EdgeResult};
    pub use crate::pipeline::{stream, StreamConfig};
    pub use crate::queue::{OverflowPolicy, SendQueue};
    pub use crate::summary::StreamSummary;
    pub use crate::uplink::UplinkConfig;
}
