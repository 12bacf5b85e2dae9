//! The segmentation stage's models: which segmenter a command runs ([`choice`]), training
//! ours (`semlink-cloud train-seg`, [`train_cmd`]) and its held-out accuracy
//! (`semlink-cloud eval-seg`, [`eval_cmd`]). The network itself lives in `semlink-nn`.

pub mod choice;
pub mod eval_cmd;
pub mod pseudo;
pub mod train_cmd;

pub use choice::SegmenterChoice;
