//! Random, untrained encoder weights of a given architecture: for tests,
//! timings and fixtures before a trained model exists. Deterministic for a
//! seed, with no dependency (splitmix64).

use crate::weights::{ConvWeights, EdgeEncoderWeights, EncoderLayer, SnrAttention};

/// The architecture: stride-2 conv blocks, then stride-2 residual blocks
/// (3x3 stride 2 + 3x3 stride 1, 1x1 stride-2 conv shortcut), then VQ.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticSpec {
    /// `(out_ch, kernel)` of each conv block (ReLU after each).
    pub convs: Vec<(usize, usize)>,
    /// `out_ch` of each residual block; the last is the code dimension and
    /// has no ReLU after it.
    pub residuals: Vec<usize>,
    pub codebook_size: usize,
    pub attention: bool,
    /// The first conv reads its own `kernel`x`kernel` patch (stride = kernel,
    /// no padding) and the second keeps the size (stride 1).
    pub patch_stem: bool,
}

impl SyntheticSpec {
    /// Small widths for fast tests: conv 5x5 → 8, conv 3x3 → 12, residual
    /// → 16, residual → 16 = D, K = 64; downsamples by 16.
    pub fn small(attention: bool) -> Self {
        Self {
            convs: vec![(8, 5), (12, 3)],
            residuals: vec![16, 16],
            codebook_size: 64,
            attention,
            patch_stem: false,
        }
    }

    /// [`small`](Self::small) with a 4x4 stride-4 patch stem and a 1x1 second conv.
    pub fn small_patch(attention: bool) -> Self {
        Self {
            convs: vec![(8, 4), (12, 1)],
            patch_stem: true,
            ..Self::small(attention)
        }
    }

    /// The edge model's widths: C1 = 32 (5x5), C2 = 64, C3 = 96, D = 64, K = 256.
    pub fn edge(attention: bool) -> Self {
        Self {
            convs: vec![(32, 5), (64, 3)],
            residuals: vec![96, 64],
            codebook_size: 256,
            attention,
            patch_stem: false,
        }
    }
}

struct SplitMix(u64);

impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `[-a, a)`.
    fn uniform(&mut self, a: f32) -> f32 {
        let unit = (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        (2.0 * unit - 1.0) * a
    }

    fn fill(&mut self, n: usize, a: f32) -> Vec<f32> {
        (0..n).map(|_| self.uniform(a)).collect()
    }
}

/// He-uniform weights (`gain` scales the std), small biases.
fn conv(
    rng: &mut SplitMix,
    in_ch: usize,
    out_ch: usize,
    kernel: usize,
    stride: usize,
    gain: f32,
) -> ConvWeights {
    let fan_in = (in_ch * kernel * kernel) as f32;
    let bound = gain * (6.0 / fan_in).sqrt();
    ConvWeights {
        out_ch,
        in_ch,
        kernel,
        stride,
        padding: kernel / 2,
        weight: rng.fill(out_ch * in_ch * kernel * kernel, bound),
        bias: rng.fill(out_ch, 0.1),
    }
}

/// Random weights for `spec`: valid ([`EdgeEncoderWeights::validate`]), with
/// a codebook on the scale of the latent so that many codewords get chosen.
pub fn synthetic(spec: &SyntheticSpec, seed: u64) -> EdgeEncoderWeights {
    let mut rng = SplitMix(seed);
    let mut layers = Vec::new();
    let mut ch = 3;
    for (i, &(out, k)) in spec.convs.iter().enumerate() {
        let conv = match (spec.patch_stem, i) {
            (true, 0) => ConvWeights {
                stride: k,
                padding: 0,
                ..conv(&mut rng, ch, out, k, k, 1.0)
            },
            (true, _) => conv(&mut rng, ch, out, k, 1, 1.0),
            (false, _) => conv(&mut rng, ch, out, k, 2, 1.0),
        };
        layers.push(EncoderLayer::Conv { conv, relu: true });
        ch = out;
    }
    for (i, &out) in spec.residuals.iter().enumerate() {
        layers.push(EncoderLayer::Residual {
            main1: conv(&mut rng, ch, out, 3, 2, 1.0),
            main2: conv(&mut rng, out, out, 3, 1, 0.7),
            shortcut: Some(conv(&mut rng, ch, out, 1, 2, 0.7)),
            relu: i + 1 < spec.residuals.len(),
        });
        ch = out;
    }
    let code_dim = ch;
    let attention = spec.attention.then(|| SnrAttention {
        weight: rng.fill(code_dim, 0.1),
        bias: rng.fill(code_dim, 1.0),
    });
    EdgeEncoderWeights {
        input_mean: [0.485, 0.456, 0.406],
        input_std: [0.229, 0.224, 0.225],
        layers,
        attention,
        codebook: rng.fill(spec.codebook_size * code_dim, 1.0),
        codebook_size: spec.codebook_size,
        code_dim,
    }
}

/// A deterministic RGB8 test image (HWC): smooth gradients plus noise, so
/// that neighbouring codewords differ.
pub fn test_image(width: usize, height: usize, seed: u64) -> Vec<u8> {
    let mut rng = SplitMix(seed);
    let mut rgb = Vec::with_capacity(width * height * 3);
    for y in 0..height {
        for x in 0..width {
            for c in 0..3 {
                let smooth = ((x * (c + 1) * 7 + y * (3 - c) * 5) % 256) as f32;
                let noise = rng.uniform(60.0);
                rgb.push((smooth + noise).clamp(0.0, 255.0) as u8);
            }
        }
    }
    rgb
}
