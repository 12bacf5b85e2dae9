//! The learned codec on the cloud side: training (`semlink-cloud train`, [`train_cmd`]),
//! the model directory and its checks ([`model_dir`]).

pub mod model_dir;
pub mod train_cmd;
