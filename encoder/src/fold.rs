//! Training-time layers turned into the inference weights the ONNX graph holds:
//! a BatchNorm folded into the convolution before it, and the attention's input
//! scaling folded into its weights.
//!
//! Done here in plain Rust, not in libtorch, so that the exported graph's bytes (and
//! so the model id, its SHA-256) depend only on the trained values: libtorch's
//! kernels differ in the last bits between CPUs (AVX2, AVX-512, the scalar path),
//! IEEE 754 basic operations do not. Every value is computed in f64 in one fixed
//! order and rounded to f32 once; no fused multiply-add, no reassociation (Rust
//! emits neither on its own).

use crate::weights::{ConvWeights, SnrAttention};
use crate::{EncoderError, EncoderResult};

/// A convolution (OIHW, square kernel) followed by an inference-mode BatchNorm,
/// with the values as trained.
#[derive(Debug, Clone, Copy)]
pub struct ConvBatchNorm<'a> {
    pub out_ch: usize,
    pub in_ch: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
    /// OIHW, `out_ch * in_ch * kernel * kernel`.
    pub conv_weight: &'a [f32],
    /// `None`: a convolution without bias.
    pub conv_bias: Option<&'a [f32]>,
    /// `None`: γ = 1 (no affine weight).
    pub gamma: Option<&'a [f32]>,
    /// `None`: β = 0 (no affine bias).
    pub beta: Option<&'a [f32]>,
    pub running_mean: &'a [f32],
    pub running_var: &'a [f32],
    pub eps: f64,
}

fn per_channel<'a>(
    at: &str,
    what: &str,
    v: Option<&'a [f32]>,
    n: usize,
) -> EncoderResult<Option<&'a [f32]>> {
    match v {
        Some(v) if v.len() != n => Err(EncoderError::weights(
            at,
            format!("{what} has {} values, out_ch is {n}", v.len()),
        )),
        v => Ok(v),
    }
}

/// `bn(conv(x))` as one convolution: `W' = W·s`, `b' = β + (b − μ)·s` with
/// `s = γ / √(σ² + ε)`, per output channel. `at` names the layer in errors.
pub fn fold_batch_norm(at: &str, layer: &ConvBatchNorm<'_>) -> EncoderResult<ConvWeights> {
    let n = layer.out_ch;
    let per_out = layer
        .in_ch
        .checked_mul(layer.kernel)
        .and_then(|v| v.checked_mul(layer.kernel))
        .ok_or_else(|| EncoderError::weights(at, "in_ch × kernel² overflows"))?;
    if n.checked_mul(per_out) != Some(layer.conv_weight.len()) {
        return Err(EncoderError::weights(
            at,
            format!(
                "conv weight has {} values, OIHW {}x{}x{}x{} needs {}",
                layer.conv_weight.len(),
                n,
                layer.in_ch,
                layer.kernel,
                layer.kernel,
                n.saturating_mul(per_out)
            ),
        ));
    }
    let conv_bias = per_channel(at, "conv bias", layer.conv_bias, n)?;
    let gamma = per_channel(at, "BatchNorm weight", layer.gamma, n)?;
    let beta = per_channel(at, "BatchNorm bias", layer.beta, n)?;
    per_channel(at, "running mean", Some(layer.running_mean), n)?;
    per_channel(at, "running variance", Some(layer.running_var), n)?;
    if layer.eps.is_nan() || layer.eps <= 0.0 {
        return Err(EncoderError::weights(
            at,
            format!("BatchNorm eps {} is not positive", layer.eps),
        ));
    }

    let mut weight = Vec::with_capacity(layer.conv_weight.len());
    let mut bias = Vec::with_capacity(n);
    for o in 0..n {
        let g = gamma.map_or(1.0, |g| f64::from(g[o]));
        let var = f64::from(layer.running_var[o]);
        if var < 0.0 {
            return Err(EncoderError::weights(
                at,
                format!("running variance of channel {o} is negative ({var})"),
            ));
        }
        let scale = g / (var + layer.eps).sqrt();
        let w = &layer.conv_weight[o * per_out..(o + 1) * per_out];
        weight.extend(w.iter().map(|&x| (f64::from(x) * scale) as f32));
        let b = conv_bias.map_or(0.0, |b| f64::from(b[o]));
        let beta = beta.map_or(0.0, |b| f64::from(b[o]));
        let mean = f64::from(layer.running_mean[o]);
        bias.push((beta + (b - mean) * scale) as f32);
    }
    Ok(ConvWeights {
        out_ch: n,
        in_ch: layer.in_ch,
        kernel: layer.kernel,
        stride: layer.stride,
        padding: layer.padding,
        weight,
        bias,
    })
}

/// The attention as the graph runs it, on the SNR in dB, from a net trained on
/// `snr_db / input_scale_db`: the weights divided by the scale; `None` bias is 0.
pub fn snr_attention(
    weight: &[f32],
    bias: Option<&[f32]>,
    input_scale_db: f64,
) -> EncoderResult<SnrAttention> {
    let at = "attention";
    if !(input_scale_db.is_finite() && input_scale_db != 0.0) {
        return Err(EncoderError::weights(
            at,
            format!("input scale {input_scale_db} dB is not a finite non-zero number"),
        ));
    }
    let bias = match per_channel(at, "bias", bias, weight.len())? {
        Some(b) => b.to_vec(),
        None => vec![0.0; weight.len()],
    };
    Ok(SnrAttention {
        weight: weight
            .iter()
            .map(|&w| (f64::from(w) / input_scale_db) as f32)
            .collect(),
        bias,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layer<'a>(w: &'a [f32], mean: &'a [f32], var: &'a [f32]) -> ConvBatchNorm<'a> {
        ConvBatchNorm {
            out_ch: 2,
            in_ch: 1,
            kernel: 1,
            stride: 1,
            padding: 0,
            conv_weight: w,
            conv_bias: None,
            gamma: None,
            beta: None,
            running_mean: mean,
            running_var: var,
            eps: 1e-5,
        }
    }

    #[test]
    fn folding_matches_the_formula_rounded_once() {
        let (w, gamma, beta, mean, var) = (
            [0.5f32, -1.25],
            [2.0f32, 0.1],
            [0.3f32, -0.7],
            [0.2f32, 1.5],
            [4.0f32, 0.09],
        );
        let mut l = layer(&w, &mean, &var);
        l.gamma = Some(&gamma);
        l.beta = Some(&beta);
        let c = fold_batch_norm("t", &l).unwrap();
        for o in 0..2 {
            let s = f64::from(gamma[o]) / (f64::from(var[o]) + 1e-5).sqrt();
            assert_eq!(c.weight[o], (f64::from(w[o]) * s) as f32);
            let b = f64::from(beta[o]) - f64::from(mean[o]) * s;
            assert_eq!(c.bias[o], b as f32);
        }
        // Identity BatchNorm (mean 0, var 1 - eps) keeps the conv as it is.
        let ident = layer(&w, &[0.0, 0.0], &[1.0 - 1e-5, 1.0 - 1e-5]);
        let c = fold_batch_norm("t", &ident).unwrap();
        assert!((c.weight[0] - 0.5).abs() < 1e-7 && c.bias == vec![0.0, 0.0]);
    }

    #[test]
    fn inconsistent_shapes_and_values_are_named() {
        let bad = fold_batch_norm("enc.conv1", &layer(&[1.0], &[0.0, 0.0], &[1.0, 1.0]));
        let e = bad.unwrap_err().to_string();
        assert!(e.contains("enc.conv1") && e.contains("needs 2"), "{e}");
        let neg = fold_batch_norm("x", &layer(&[1.0, 1.0], &[0.0, 0.0], &[1.0, -1.0]));
        assert!(neg.unwrap_err().to_string().contains("negative"));
        let short = fold_batch_norm("x", &layer(&[1.0, 1.0], &[0.0], &[1.0, 1.0]));
        assert!(short.unwrap_err().to_string().contains("running mean"));
        assert!(snr_attention(&[1.0], None, 0.0).is_err());
        assert!(snr_attention(&[1.0, 2.0], Some(&[0.0]), 20.0).is_err());
    }

    #[test]
    fn attention_weights_take_decibels() {
        let a = snr_attention(&[2.0, -0.4], None, 20.0).unwrap();
        assert_eq!(a.weight, vec![0.1, -0.02]);
        assert_eq!(a.bias, vec![0.0, 0.0]);
    }
}
