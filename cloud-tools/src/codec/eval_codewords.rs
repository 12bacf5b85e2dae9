//! What the learned codec's codeword grids cost on the wire, coded three ways:
//! plainly bit-packed (format 1), entropy-coded on their own (intra), and as
//! the edge sends them — a stream, each grid against the one before, an intra
//! grid every keyframe interval. Measured on the dump's first frames in a row,
//! as H.264 is.

use image::RgbImage;
use semlink_nn::codec::model::SemanticCodec;
use semlink_proto::codewords::CodewordGrid;
use semlink_rgbd::color::codeword_rc::{self, GridStreamEncoder};
use serde::Serialize;
use tch::Tensor;

use super::eval_cmd::{internal, to_tensor};
use semlink_cloud::CloudResult;

#[derive(Debug, Clone, Copy, Serialize)]
pub struct CodewordBytes {
    pub packed_bytes_per_frame: f64,
    pub intra_bytes_per_frame: f64,
    /// What the edge sends: the wire's bytes per frame.
    pub stream_bytes_per_frame: f64,
}

/// One frame's grid from the net's encoder at `snr_db`.
pub fn grid(
    net: &SemanticCodec,
    bits: u8,
    rgb: &RgbImage,
    snr_db: f32,
) -> CloudResult<CodewordGrid> {
    let q = tch::no_grad(|| net.encode(&to_tensor(rgb), &Tensor::from_slice(&[snr_db]), false));
    let (gh, gw) = (q.indices.size()[1], q.indices.size()[2]);
    let idx: Vec<u16> = Vec::<i64>::try_from(q.indices.flatten(0, -1))
        .map_err(internal)?
        .into_iter()
        .map(|v| v as u16)
        .collect();
    CodewordGrid::new(gw as u16, gh as u16, bits, idx).map_err(internal)
}

pub fn measure(
    net: &SemanticCodec,
    bits: u8,
    stream: &[RgbImage],
    keyframe_interval: u32,
) -> CloudResult<CodewordBytes> {
    let mut encoder = GridStreamEncoder::new(keyframe_interval);
    let (mut packed, mut intra, mut coded) = (0.0, 0.0, 0.0);
    for rgb in stream {
        let g = grid(net, bits, rgb, 20.0)?;
        packed += g.pack().len() as f64;
        intra += codeword_rc::encode(&g, None).len() as f64;
        coded += encoder.encode(g).len() as f64;
    }
    let n = stream.len().max(1) as f64;
    Ok(CodewordBytes {
        packed_bytes_per_frame: packed / n,
        intra_bytes_per_frame: intra / n,
        stream_bytes_per_frame: coded / n,
    })
}
