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

use super::eval_cmd::{from_tensor, internal, to_tensor};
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

/// One frame at `snr_db`: its nearest-code grid, the squared distances of its
/// embeddings to every codeword (code-major, `[K, cells]`, as the edge
/// encoder's distance convolution gives them) and its mean quantization error.
fn grid_and_distances(
    net: &SemanticCodec,
    bits: u8,
    rgb: &RgbImage,
    snr_db: f32,
) -> CloudResult<(CodewordGrid, Vec<f32>, f32)> {
    let (dist, gh, gw) = tch::no_grad(|| {
        let mut z = net.embed(&to_tensor(rgb), false);
        if let Some(a) = &net.edge_attention {
            z = a.forward(&z, &Tensor::from_slice(&[snr_db]));
        }
        let (d, gh, gw) = (z.size()[1], z.size()[2], z.size()[3]);
        let flat = z.view([d, gh * gw]);
        let cb = &net.vq.codebook;
        // ‖z − e‖² per code and cell, [K, cells].
        let dist = cb.square().sum_dim_intlist(1, true, tch::Kind::Float) - cb.matmul(&flat) * 2.0
            + flat.square().sum_dim_intlist(0, true, tch::Kind::Float);
        (dist, gh, gw)
    });
    let (min, best) = dist.min_dim(0, false);
    let mean_error = min.mean(tch::Kind::Float).double_value(&[]) as f32;
    let idx: Vec<u16> = Vec::<i64>::try_from(best)
        .map_err(internal)?
        .into_iter()
        .map(|v| v as u16)
        .collect();
    let by_code = Vec::<f32>::try_from(dist.flatten(0, -1)).map_err(internal)?;
    let g = CodewordGrid::new(gw as u16, gh as u16, bits, idx).map_err(internal)?;
    Ok((g, by_code, mean_error))
}

/// The stream coded with rate-aware code choice at `tolerance`
/// ([`semlink_rgbd::color::codeword_choice`]): the wire's bytes per frame and
/// the quality of the frames the cloud decodes from it, over the whole stream.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct RateAwarePoint {
    pub tolerance: f32,
    pub bytes_per_frame: f64,
    pub psnr_db: f64,
    pub ms_ssim: f64,
    /// Share of the cells sent with another code than their nearest.
    pub cells_moved: f64,
}

pub fn rate_aware(
    net: &SemanticCodec,
    bits: u8,
    stream: &[RgbImage],
    keyframe_interval: u32,
    tolerance: f32,
) -> CloudResult<RateAwarePoint> {
    use semlink_nn::codec::quality::{ms_ssim, psnr};
    use semlink_rgbd::color::codeword_choice::CodeDistances;
    let mut encoder = GridStreamEncoder::new(keyframe_interval)
        .with_rate_tolerance(tolerance)
        .map_err(internal)?;
    let (mut bytes, mut p, mut s, mut moved, mut cells) = (0.0, 0.0, 0.0, 0usize, 0usize);
    let mut decoder = semlink_rgbd::color::codeword_rc::GridStreamDecoder::default();
    let snr = Tensor::from_slice(&[20.0f32]);
    for (sequence, rgb) in (1u64..).zip(stream) {
        let (nearest, by_code, mean_error) = grid_and_distances(net, bits, rgb, 20.0)?;
        let distances = CodeDistances {
            by_code: &by_code,
            cells: nearest.indices.len(),
            mean_error,
        };
        let data = encoder
            .encode_choosing(nearest.clone(), Some(&distances))
            .map_err(internal)?;
        bytes += data.len() as f64;
        // What the cloud decodes: the grid the wire carries.
        let (w, h) = (nearest.width, nearest.height);
        let sent = decoder
            .decode(&data, (w, h, bits), sequence)
            .map_err(internal)?;
        moved += nearest
            .indices
            .iter()
            .zip(&sent.indices)
            .filter(|(a, b)| a != b)
            .count();
        cells += sent.indices.len();
        let idx: Vec<i64> = sent.indices.iter().map(|&v| i64::from(v)).collect();
        let idx = Tensor::from_slice(&idx).view([1, i64::from(h), i64::from(w)]);
        let x = to_tensor(rgb);
        let (h, w) = (x.size()[2], x.size()[3]);
        let y = tch::no_grad(|| net.decode_indices(&idx, &snr, h, w));
        let y = from_tensor(&y);
        p += psnr(&y, &x);
        s += ms_ssim(&y, &x);
    }
    let n = stream.len().max(1) as f64;
    Ok(RateAwarePoint {
        tolerance,
        bytes_per_frame: bytes / n,
        psnr_db: p / n,
        ms_ssim: s / n,
        cells_moved: moved as f64 / cells.max(1) as f64,
    })
}
