//! The learned codec's offline tools: training (`train`, [`train_cmd`]), the edge half
//! to ONNX ([`export`], `export`) and the comparison with the baselines (`eval`,
//! [`eval_cmd`]).

mod eval_args;
pub mod eval_cmd;
mod eval_codewords;
mod eval_h264;
mod eval_report;
mod eval_task;
mod eval_timing;
pub mod export;
pub mod export_cmd;
pub mod train_cmd;
