//! The learned codec on the cloud side: its decoder and the models it serves
//! ([`learned`]), and the model directory and its checks ([`model_dir`]). Training,
//! export to ONNX and the comparison with the baselines are offline tools, in
//! `semlink-cloud-tools`.

pub mod learned;
pub mod model_dir;
