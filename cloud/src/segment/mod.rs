//! The segmentation stage: which segmenter the pipeline runs ([`choice`]) and the
//! thread that runs it for one run ([`stage`]), or the threads the live service's runs
//! share ([`pool`]). The network itself lives in `semlink-nn`;
//! training it and scoring it are offline tools, in `semlink-cloud-tools`.

pub mod choice;
pub mod pool;
pub mod stage;

pub use choice::SegmenterChoice;
pub use pool::SegmentationPool;
pub use stage::{spawn_segmentation_from, SegmentInput, SegmentedFrame};
