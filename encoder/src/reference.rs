//! A naive forward pass in plain f32 loops: what the ONNX graph must compute.
//! Slow (no im2col, no SIMD) but obviously right; the tests hold tract to it,
//! and the cloud side can reuse it to check its own decoder's input.

use semlink_proto::codewords::{bits_for, CodewordGrid};

use crate::weights::{ConvWeights, EdgeEncoderWeights, EncoderLayer};
use crate::{EncoderError, EncoderResult};

/// One image's activations, CHW (batch 1).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureMap {
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

impl FeatureMap {
    pub fn zeros(channels: usize, height: usize, width: usize) -> Self {
        Self {
            channels,
            height,
            width,
            data: vec![0.0; channels * height * width],
        }
    }

    /// Channel `c`'s plane, row-major.
    pub fn plane(&self, c: usize) -> &[f32] {
        let n = self.height * self.width;
        &self.data[c * n..(c + 1) * n]
    }

    fn relu(mut self) -> Self {
        for v in &mut self.data {
            *v = v.max(0.0);
        }
        self
    }

    fn add(mut self, other: &Self) -> Self {
        for (a, b) in self.data.iter_mut().zip(&other.data) {
            *a += b;
        }
        self
    }
}

/// `(rgb / 255 - mean) / std`, HWC RGB8 → CHW.
pub fn normalize(
    weights: &EdgeEncoderWeights,
    rgb: &[u8],
    width: usize,
    height: usize,
) -> EncoderResult<FeatureMap> {
    let expected = width * height * 3;
    if rgb.len() != expected {
        return Err(EncoderError::BufferLength {
            width,
            height,
            expected,
            found: rgb.len(),
        });
    }
    let mut x = FeatureMap::zeros(3, height, width);
    let n = width * height;
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        for (c, &value) in px.iter().enumerate() {
            let v = f32::from(value) / 255.0;
            x.data[c * n + i] = (v - weights.input_mean[c]) / weights.input_std[c];
        }
    }
    Ok(x)
}

/// Zero-padded 2D convolution with bias. The caller has checked the shapes.
pub fn conv2d(x: &FeatureMap, conv: &ConvWeights) -> FeatureMap {
    let (oh, ow) = conv.output_size(x.height, x.width).unwrap_or((0, 0));
    let mut y = FeatureMap::zeros(conv.out_ch, oh, ow);
    let k = conv.kernel;
    let (s, p) = (conv.stride as isize, conv.padding as isize);
    for oc in 0..conv.out_ch {
        let out = &mut y.data[oc * oh * ow..(oc + 1) * oh * ow];
        out.fill(conv.bias[oc]);
        for ic in 0..conv.in_ch {
            let plane = x.plane(ic);
            for ky in 0..k {
                for kx in 0..k {
                    let w = conv.weight[((oc * conv.in_ch + ic) * k + ky) * k + kx];
                    for oy in 0..oh {
                        let iy = oy as isize * s + ky as isize - p;
                        if iy < 0 || iy >= x.height as isize {
                            continue;
                        }
                        let row = &plane[iy as usize * x.width..(iy as usize + 1) * x.width];
                        for ox in 0..ow {
                            let ix = ox as isize * s + kx as isize - p;
                            if ix >= 0 && ix < x.width as isize {
                                out[oy * ow + ox] += w * row[ix as usize];
                            }
                        }
                    }
                }
            }
        }
    }
    y
}

fn layer(x: &FeatureMap, layer: &EncoderLayer) -> FeatureMap {
    match layer {
        EncoderLayer::Conv { conv, relu } => {
            let y = conv2d(x, conv);
            if *relu {
                y.relu()
            } else {
                y
            }
        }
        EncoderLayer::Residual {
            main1,
            main2,
            shortcut,
            relu,
        } => {
            let main = conv2d(&conv2d(x, main1).relu(), main2);
            let y = match shortcut {
                Some(s) => main.add(&conv2d(x, s)),
                None => main.add(x),
            };
            if *relu {
                y.relu()
            } else {
                y
            }
        }
    }
}

fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + (-v).exp())
}

/// The latent `z` after the SNR attention (when there is one): `code_dim x h x w`.
pub fn latent(
    weights: &EdgeEncoderWeights,
    rgb: &[u8],
    width: usize,
    height: usize,
    snr_db: f32,
) -> EncoderResult<FeatureMap> {
    weights.validate()?;
    weights.grid_size(width, height)?;
    let mut x = normalize(weights, rgb, width, height)?;
    for l in &weights.layers {
        x = layer(&x, l);
    }
    if let Some(a) = &weights.attention {
        let n = x.height * x.width;
        for c in 0..x.channels {
            let scale = sigmoid(a.weight[c] * snr_db + a.bias[c]);
            for v in &mut x.data[c * n..(c + 1) * n] {
                *v *= scale;
            }
        }
    }
    Ok(x)
}

/// Per cell (row-major), the `codebook_size` distances `||e_k||^2 - 2 z·e_k`
/// (the squared distance less `||z||^2`, which is the same for every `k`).
pub fn distances(weights: &EdgeEncoderWeights, z: &FeatureMap) -> Vec<Vec<f32>> {
    let n = z.height * z.width;
    let norms: Vec<f32> = (0..weights.codebook_size)
        .map(|k| weights.codeword(k).iter().map(|e| e * e).sum())
        .collect();
    (0..n)
        .map(|cell| {
            (0..weights.codebook_size)
                .map(|k| {
                    let dot: f32 = weights
                        .codeword(k)
                        .iter()
                        .enumerate()
                        .map(|(c, e)| e * z.data[c * n + cell])
                        .sum();
                    norms[k] - 2.0 * dot
                })
                .collect()
        })
        .collect()
}

/// Index of the smallest value, the first on ties (as ONNX ArgMin).
pub fn argmin(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, v) in values.iter().enumerate() {
        if *v < values[best] {
            best = i;
        }
    }
    best
}

/// The nearest codeword of each cell (Eq. 5), row-major.
pub fn nearest(weights: &EdgeEncoderWeights, z: &FeatureMap) -> Vec<u16> {
    distances(weights, z)
        .iter()
        .map(|d| argmin(d) as u16)
        .collect()
}

/// The whole edge encoder: RGB8 (HWC) → codeword grid.
pub fn encode(
    weights: &EdgeEncoderWeights,
    rgb: &[u8],
    width: usize,
    height: usize,
    snr_db: f32,
) -> EncoderResult<CodewordGrid> {
    let z = latent(weights, rgb, width, height, snr_db)?;
    let indices = nearest(weights, &z);
    let grid_w = u16::try_from(z.width).map_err(|_| too_wide(width, height))?;
    let grid_h = u16::try_from(z.height).map_err(|_| too_wide(width, height))?;
    Ok(CodewordGrid::new(
        grid_w,
        grid_h,
        bits_for(weights.codebook_size),
        indices,
    )?)
}

fn too_wide(width: usize, height: usize) -> EncoderError {
    EncoderError::FrameSize {
        width,
        height,
        why: "the code grid is over 65535 cells along one side".into(),
    }
}
