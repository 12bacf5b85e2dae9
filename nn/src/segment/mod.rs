//! Semantic segmentation: the SCTNet-style net, its input and output, loading (ours or a
//! user's TorchScript module), training and evaluation.

pub mod dataset;
pub mod input;
pub mod label_map;
pub mod manifest;
pub mod metrics;
pub mod net;
pub mod segmenter;
pub mod train;

pub use label_map::LabelMap;
pub use manifest::SegModelManifest;
pub use metrics::{ConfusionMatrix, SegmentationReport};
pub use net::{SctNet, SctNetConfig};
pub use segmenter::{SctNetSegmenter, Segmenter, TorchScriptSegmenter};
