//! The trained edge half of the learned codec, as plain data: convolution
//! stages (BatchNorm already folded into each conv's weight and bias), an
//! optional SNR attention on the latent, and the VQ codebook.

use crate::{EncoderError, EncoderResult};

/// Largest codebook: indices travel as at most 16 bits.
pub const MAX_CODEBOOK_SIZE: usize = 1 << 16;

/// A 2D convolution, square kernel, no dilation, no groups.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvWeights {
    pub out_ch: usize,
    pub in_ch: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
    /// OIHW: `out_ch * in_ch * kernel * kernel`.
    pub weight: Vec<f32>,
    /// `out_ch`.
    pub bias: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum EncoderLayer {
    /// conv, then ReLU when `relu`.
    Conv { conv: ConvWeights, relu: bool },
    /// `y = act(main2(relu(main1(x))) + shortcut(x))`; shortcut `None` is the
    /// identity; `act` is ReLU when `relu`.
    Residual {
        main1: ConvWeights,
        main2: ConvWeights,
        shortcut: Option<ConvWeights>,
        relu: bool,
    },
}

/// Channel attention on the latent from the channel SNR:
/// `scale_c = sigmoid(weight_c * snr_db + bias_c)`, `z'_c = scale_c * z_c`.
#[derive(Debug, Clone, PartialEq)]
pub struct SnrAttention {
    /// `code_dim`.
    pub weight: Vec<f32>,
    /// `code_dim`.
    pub bias: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct EdgeEncoderWeights {
    /// The network sees `x = (rgb / 255 - mean) / std`, NCHW.
    pub input_mean: [f32; 3],
    pub input_std: [f32; 3],
    pub layers: Vec<EncoderLayer>,
    /// `None`: the ablation without attention.
    pub attention: Option<SnrAttention>,
    /// `codebook_size x code_dim`, row-major.
    pub codebook: Vec<f32>,
    pub codebook_size: usize,
    pub code_dim: usize,
}

/// `(in + 2p - k) / s + 1`, or `None` when the kernel does not fit.
fn conv_out(input: usize, kernel: usize, stride: usize, padding: usize) -> Option<usize> {
    let padded = input + 2 * padding;
    (padded >= kernel && stride > 0).then(|| (padded - kernel) / stride + 1)
}

fn all_finite(v: &[f32]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl ConvWeights {
    /// Output `(height, width)` for an input of `(height, width)`.
    pub fn output_size(&self, height: usize, width: usize) -> Option<(usize, usize)> {
        Some((
            conv_out(height, self.kernel, self.stride, self.padding)?,
            conv_out(width, self.kernel, self.stride, self.padding)?,
        ))
    }

    fn validate(&self, at: &str) -> EncoderResult<()> {
        let err = |why: String| Err(EncoderError::weights(at, why));
        if self.out_ch == 0 || self.in_ch == 0 || self.kernel == 0 || self.stride == 0 {
            return err(format!(
                "out_ch {}, in_ch {}, kernel {}, stride {}: none may be 0",
                self.out_ch, self.in_ch, self.kernel, self.stride
            ));
        }
        if self.padding >= self.kernel {
            return err(format!(
                "padding {} is not below kernel {}",
                self.padding, self.kernel
            ));
        }
        let expected = self.out_ch * self.in_ch * self.kernel * self.kernel;
        if self.weight.len() != expected {
            return err(format!(
                "weight has {} values, OIHW {}x{}x{}x{} needs {expected}",
                self.weight.len(),
                self.out_ch,
                self.in_ch,
                self.kernel,
                self.kernel
            ));
        }
        if self.bias.len() != self.out_ch {
            return err(format!(
                "bias has {} values, out_ch is {}",
                self.bias.len(),
                self.out_ch
            ));
        }
        if !all_finite(&self.weight) || !all_finite(&self.bias) {
            return err("weight or bias holds NaN or infinity".into());
        }
        Ok(())
    }
}

impl EncoderLayer {
    pub fn in_ch(&self) -> usize {
        match self {
            Self::Conv { conv, .. } => conv.in_ch,
            Self::Residual { main1, .. } => main1.in_ch,
        }
    }

    pub fn out_ch(&self) -> usize {
        match self {
            Self::Conv { conv, .. } => conv.out_ch,
            Self::Residual { main2, .. } => main2.out_ch,
        }
    }

    /// Spatial reduction along the main path.
    pub fn stride(&self) -> usize {
        match self {
            Self::Conv { conv, .. } => conv.stride,
            Self::Residual { main1, main2, .. } => main1.stride * main2.stride,
        }
    }

    /// Output `(height, width)` for an input of `(height, width)`; `None` when
    /// a kernel does not fit or the residual's two branches disagree.
    pub fn output_size(&self, height: usize, width: usize) -> Option<(usize, usize)> {
        match self {
            Self::Conv { conv, .. } => conv.output_size(height, width),
            Self::Residual {
                main1,
                main2,
                shortcut,
                ..
            } => {
                let (h1, w1) = main1.output_size(height, width)?;
                let main = main2.output_size(h1, w1)?;
                let short = match shortcut {
                    Some(s) => s.output_size(height, width)?,
                    None => (height, width),
                };
                (main == short).then_some(main)
            }
        }
    }

    fn validate(&self, at: &str) -> EncoderResult<()> {
        match self {
            Self::Conv { conv, .. } => conv.validate(at),
            Self::Residual {
                main1,
                main2,
                shortcut,
                ..
            } => {
                main1.validate(&format!("{at} main1"))?;
                main2.validate(&format!("{at} main2"))?;
                if main2.in_ch != main1.out_ch {
                    return Err(EncoderError::weights(
                        at,
                        format!(
                            "main2 takes {} channels, main1 gives {}",
                            main2.in_ch, main1.out_ch
                        ),
                    ));
                }
                match shortcut {
                    Some(s) => {
                        s.validate(&format!("{at} shortcut"))?;
                        if s.in_ch != main1.in_ch || s.out_ch != main2.out_ch {
                            return Err(EncoderError::weights(
                                at,
                                format!(
                                    "shortcut maps {} → {} channels, the main path {} → {}",
                                    s.in_ch, s.out_ch, main1.in_ch, main2.out_ch
                                ),
                            ));
                        }
                        if s.stride != self.stride() {
                            return Err(EncoderError::weights(
                                at,
                                format!(
                                    "shortcut stride {}, the main path's {}",
                                    s.stride,
                                    self.stride()
                                ),
                            ));
                        }
                    }
                    None => {
                        let same = |c: &ConvWeights| c.stride == 1 && c.kernel == 2 * c.padding + 1;
                        if main1.in_ch != main2.out_ch || !same(main1) || !same(main2) {
                            return Err(EncoderError::weights(
                                at,
                                "an identity shortcut needs a main path that keeps channels and size (stride 1, kernel 2p+1)",
                            ));
                        }
                    }
                }
                Ok(())
            }
        }
    }
}

impl EdgeEncoderWeights {
    /// Shapes agree end to end: RGB in, each layer takes what the one before
    /// gives, the latent has `code_dim` channels, attention and codebook sized
    /// for it, at most [`MAX_CODEBOOK_SIZE`] codewords, no NaN.
    pub fn validate(&self) -> EncoderResult<()> {
        if self.input_std.iter().any(|s| !s.is_finite() || *s <= 0.0)
            || !all_finite(&self.input_mean)
        {
            return Err(EncoderError::weights(
                "input",
                format!(
                    "mean {:?} must be finite and std {:?} finite and positive",
                    self.input_mean, self.input_std
                ),
            ));
        }
        if self.layers.is_empty() {
            return Err(EncoderError::weights("layers", "no layers"));
        }
        let mut channels = 3;
        for (i, layer) in self.layers.iter().enumerate() {
            let at = match layer {
                EncoderLayer::Conv { .. } => format!("layer {i} (conv)"),
                EncoderLayer::Residual { .. } => format!("layer {i} (residual)"),
            };
            layer.validate(&at)?;
            if layer.in_ch() != channels {
                return Err(EncoderError::weights(
                    at,
                    format!(
                        "takes {} channels, the layer before gives {channels}",
                        layer.in_ch()
                    ),
                ));
            }
            channels = layer.out_ch();
        }
        if self.code_dim != channels {
            return Err(EncoderError::weights(
                "codebook",
                format!(
                    "code_dim {} but the last layer gives {channels} channels",
                    self.code_dim
                ),
            ));
        }
        self.validate_codebook()?;
        self.validate_attention()
    }

    fn validate_codebook(&self) -> EncoderResult<()> {
        if self.codebook_size > MAX_CODEBOOK_SIZE {
            return Err(EncoderError::CodebookTooLarge(self.codebook_size));
        }
        if self.codebook_size == 0 || self.codebook.len() != self.codebook_size * self.code_dim {
            return Err(EncoderError::weights(
                "codebook",
                format!(
                    "{} values for {} x {} codewords",
                    self.codebook.len(),
                    self.codebook_size,
                    self.code_dim
                ),
            ));
        }
        if !all_finite(&self.codebook) {
            return Err(EncoderError::weights("codebook", "holds NaN or infinity"));
        }
        Ok(())
    }

    fn validate_attention(&self) -> EncoderResult<()> {
        let Some(a) = &self.attention else {
            return Ok(());
        };
        if a.weight.len() != self.code_dim || a.bias.len() != self.code_dim {
            return Err(EncoderError::weights(
                "attention",
                format!(
                    "weight {} and bias {} values, code_dim is {}",
                    a.weight.len(),
                    a.bias.len(),
                    self.code_dim
                ),
            ));
        }
        if !all_finite(&a.weight) || !all_finite(&a.bias) {
            return Err(EncoderError::weights("attention", "holds NaN or infinity"));
        }
        Ok(())
    }

    /// Product of the main path's strides: about how many pixels one codeword
    /// covers along each axis.
    pub fn downsample_factor(&self) -> usize {
        self.layers.iter().map(EncoderLayer::stride).product()
    }

    /// The code grid `(width, height)` for a `width x height` image: each
    /// conv's `out = (in + 2p - k) / s + 1`, in turn.
    pub fn grid_size(&self, width: usize, height: usize) -> EncoderResult<(usize, usize)> {
        let (mut h, mut w) = (height, width);
        for (i, layer) in self.layers.iter().enumerate() {
            (h, w) = layer
                .output_size(h, w)
                .filter(|&(h, w)| h > 0 && w > 0)
                .ok_or_else(|| EncoderError::FrameSize {
                    width,
                    height,
                    why: format!("layer {i} gets {w}x{h}"),
                })?;
        }
        Ok((w, h))
    }

    /// Codeword `k`: `code_dim` values.
    pub fn codeword(&self, k: usize) -> &[f32] {
        &self.codebook[k * self.code_dim..(k + 1) * self.code_dim]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{synthetic, SyntheticSpec};

    fn small() -> EdgeEncoderWeights {
        synthetic(&SyntheticSpec::small(true), 1)
    }

    #[test]
    fn synthetic_weights_validate_and_downsample_by_16() {
        let w = small();
        w.validate().expect("valid");
        assert_eq!(w.downsample_factor(), 16);
        assert_eq!(w.grid_size(64, 48).expect("grid"), (4, 3));
        assert_eq!(w.grid_size(640, 480).expect("grid"), (40, 30));
        // Odd sizes follow the conv arithmetic: 65 → 33 → 17 → 9 → 5.
        assert_eq!(w.grid_size(65, 49).expect("grid"), (5, 4));
        assert!(matches!(
            w.grid_size(0, 48),
            Err(EncoderError::FrameSize { .. })
        ));
    }

    #[test]
    fn broken_shapes_are_named() {
        let mut w = small();
        w.code_dim += 1;
        let e = w.validate().expect_err("code_dim");
        assert!(e.to_string().contains("code_dim"), "{e}");

        let mut w = small();
        if let EncoderLayer::Conv { conv, .. } = &mut w.layers[1] {
            conv.in_ch += 1;
            conv.weight
                .extend(std::iter::repeat_n(0.0, conv.out_ch * 9));
        }
        let e = w.validate().expect_err("chain");
        assert!(e.to_string().contains("layer 1"), "{e}");

        let mut w = small();
        if let EncoderLayer::Residual { main2, .. } = &mut w.layers[2] {
            main2.bias.pop();
        }
        let e = w.validate().expect_err("bias");
        assert!(e.to_string().contains("layer 2 (residual) main2"), "{e}");

        let mut w = small();
        if let EncoderLayer::Residual { shortcut, .. } = &mut w.layers[3] {
            *shortcut = None;
        }
        let e = w.validate().expect_err("identity with stride");
        assert!(e.to_string().contains("identity"), "{e}");

        let mut w = small();
        if let Some(a) = &mut w.attention {
            a.bias.push(0.0);
        }
        assert!(w.validate().is_err());

        let mut w = small();
        w.codebook_size = MAX_CODEBOOK_SIZE + 1;
        assert!(matches!(
            w.validate(),
            Err(EncoderError::CodebookTooLarge(_))
        ));

        let mut w = small();
        w.codebook[3] = f32::NAN;
        assert!(w.validate().is_err());
    }
}
