//! The learned codec on the cloud side: training (`semlink-cloud train`, [`train_cmd`]),
//! the model directory and its checks ([`model_dir`]), the edge half to ONNX
//! ([`export`], `semlink-cloud export`) and the comparison with the baselines
//! (`semlink-cloud eval`, [`eval_cmd`]).

pub mod eval_cmd;
mod eval_codewords;
mod eval_h264;
mod eval_report;
mod eval_task;
mod eval_timing;
pub mod export;
pub mod export_cmd;
pub mod learned;
pub mod model_dir;
pub mod train_cmd;
