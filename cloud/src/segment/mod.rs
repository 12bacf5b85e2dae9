//! The segmentation stage's model: which segmenter the pipeline runs ([`choice`]). The
//! network itself lives in `semlink-nn`; training it and scoring it are offline tools,
//! in `semlink-cloud-tools`.

pub mod choice;

pub use choice::SegmenterChoice;
