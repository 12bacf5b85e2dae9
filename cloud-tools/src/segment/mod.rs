//! The segmentation model's offline tools: training ours (`train-seg`, [`train_cmd`]),
//! its held-out accuracy (`eval-seg`, [`eval_cmd`]) and geometric pseudo-labels for
//! real dumps ([`pseudo`], `pseudo-label`).

pub mod eval_cmd;
pub mod pseudo;
pub mod train_cmd;
