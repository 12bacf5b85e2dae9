//! What rate-aware code choice weighs: the VQ's distance convolution and the
//! latent it reads, selected as extra outputs of the same plan (the shipped
//! ONNX and its hash stay as they are).

use image::RgbImage;
use semlink_proto::codewords::CodewordGrid;
use semlink_rgbd::color::codeword_choice::CodeDistances;
use semlink_rgbd::color::codeword_rc::GridStreamEncoder;
use tract_onnx::prelude::*;

use super::{graph_err, OnnxEncoder};
use crate::graph::VQ_DISTANCE;
use crate::{EncoderError, EncoderResult};

/// A frame's squared distances to every codeword, code-major `[K, cells]`,
/// each cell's short of its own `‖z‖²`, and the frame's mean quantization
/// error `mean ‖z − e_nearest‖²`: what rate-aware code choice weighs.
#[derive(Debug, Clone, PartialEq)]
pub struct CodeDistanceMap {
    pub by_code: Vec<f32>,
    pub mean_error: f32,
}

/// The distance convolution's output and the latent it reads.
pub(super) fn outlets(model: &InferenceModel) -> EncoderResult<[OutletId; 2]> {
    let distance = model
        .nodes()
        .iter()
        .flat_map(|n| (0..n.outputs.len()).map(move |slot| OutletId::new(n.id, slot)))
        .find(|o| model.outlet_label(*o) == Some(VQ_DISTANCE))
        .ok_or_else(|| {
            graph_err(format!(
                "no {VQ_DISTANCE:?} tensor: this encoder cannot weigh codes by rate (export it with semlink_encoder::graph::to_onnx)"
            ))
        })?;
    let latent = model
        .node(distance.node)
        .inputs
        .first()
        .copied()
        .ok_or_else(|| graph_err(format!("{VQ_DISTANCE:?} reads no latent")))?;
    Ok([distance, latent])
}

impl OnnxEncoder {
    /// [`encode`](Self::encode), and the frame's code distances; the encoder
    /// must have been loaded [with them](Self::from_bytes_with).
    pub fn encode_with_distances(
        &self,
        rgb: &[u8],
        snr_db: f32,
    ) -> EncoderResult<(CodewordGrid, CodeDistanceMap)> {
        if !self.with_distances {
            return Err(graph_err(
                "loaded without its code distances (OnnxEncoder::load_with or from_bytes_with)",
            ));
        }
        let out = self.run(rgb, snr_db)?;
        let [indices, distances, latent] = out.as_slice() else {
            return Err(graph_err(format!(
                "the plan gave {} outputs, expected 3",
                out.len()
            )));
        };
        let raw = indices
            .to_plain_array_view::<i64>()
            .map_err(EncoderError::tract("reading the indices"))?;
        let grid = self.grid(raw.iter().copied().collect())?;
        let cells = grid.indices.len();
        let by_code: Vec<f32> = distances
            .to_plain_array_view::<f32>()
            .map_err(EncoderError::tract("reading the code distances"))?
            .iter()
            .copied()
            .collect();
        let latent = latent
            .to_plain_array_view::<f32>()
            .map_err(EncoderError::tract("reading the latent"))?;
        let latent = latent.as_slice().unwrap_or(&[]);
        if by_code.len() != self.codebook_size * cells || cells == 0 || latent.len() % cells != 0 {
            return Err(graph_err(format!(
                "{} code distances and {} latent values for {cells} cells and {} codes",
                by_code.len(),
                latent.len(),
                self.codebook_size
            )));
        }
        // Channel-major latent: ‖z‖² of cell i sums latent[c * cells + i].
        let mut error: Vec<f32> = grid
            .indices
            .iter()
            .enumerate()
            .map(|(i, &k)| by_code[usize::from(k) * cells + i])
            .collect();
        for channel in latent.chunks_exact(cells) {
            for (e, z) in error.iter_mut().zip(channel) {
                *e += z * z;
            }
        }
        let mean_error = error.iter().sum::<f32>() / cells as f32;
        Ok((
            grid,
            CodeDistanceMap {
                by_code,
                mean_error,
            },
        ))
    }

    /// [`encode_with_distances`](Self::encode_with_distances) for an image,
    /// checked against the loaded size.
    pub fn encode_image_with_distances(
        &self,
        rgb: &RgbImage,
        snr_db: f32,
    ) -> EncoderResult<(CodewordGrid, CodeDistanceMap)> {
        self.check_size(rgb)?;
        self.encode_with_distances(rgb.as_raw(), snr_db)
    }
}

impl OnnxEncoder {
    /// The next payload of `stream` for `rgb`: the frame's nearest codes, moved
    /// to cheaper ones when the stream makes the rate-aware choice.
    pub fn encode_into_stream(
        &self,
        stream: &mut GridStreamEncoder,
        rgb: &RgbImage,
        snr_db: f32,
    ) -> EncoderResult<Vec<u8>> {
        if !stream.chooses_codes() {
            return Ok(stream.encode(self.encode_image(rgb, snr_db)?));
        }
        let (grid, d) = self.encode_image_with_distances(rgb, snr_db)?;
        let distances = CodeDistances {
            by_code: &d.by_code,
            cells: grid.indices.len(),
            mean_error: d.mean_error,
        };
        Ok(stream.encode_choosing(grid, Some(&distances))?)
    }
}
