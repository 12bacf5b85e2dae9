//! semlink cloud service.
//!
//! Data path: [`ingest`] (gRPC Uplink: auth, session hello, frames) →
//! [`decode`] (colour and depth payloads back to images) → [`align`] (pair
//! colour with depth by timestamp) → [`record`] (write a TUM-layout dump).
//! [`pipeline`] runs one worker thread per robot (and with `--map` its live map);
//! [`api`] serves `/healthz`, `/metrics`, `/sessions`, the runs and the viewer over
//! HTTP on the same port; [`server`] binds it all, over [`tls`] when configured.
//! Mapping, beside [`localize`]: [`segment`] (which segmentation model) →
//! [`fuse`] (the mapping step: labelled scans into the [`octree`], the semantic map). The offline tools
//! (training, evaluation, benchmarks) are in `semlink-cloud-tools`, not here.

pub mod align;
pub mod api;
pub mod auth;
pub mod cli;
pub mod codec;
pub mod decode;
pub mod error;
pub mod fuse;
pub mod ingest;
pub mod limits;
pub mod localize;
pub mod metrics;
pub mod models;
pub mod octree;
pub mod pipeline;
pub mod record;
pub mod segment;
pub mod server;
pub mod session;
pub mod tls;

pub use error::{CloudError, CloudResult};

pub mod prelude {
    pub use crate::error::{CloudError, CloudResult};
    pub use crate::server::{serve, ServerConfig};
}
