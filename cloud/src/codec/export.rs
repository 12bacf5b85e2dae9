//! The edge half (E + SNR attention + VQ) out of libtorch and into ONNX: each BatchNorm
//! folded into its convolution, the attention's SNR scaling folded into its weights, the
//! graph built by `semlink_encoder::graph` (tract_onnx's protobuf types).

use semlink_encoder::weights::{ConvWeights, EdgeEncoderWeights, EncoderLayer, SnrAttention};
use semlink_nn::codec::blocks::{ConvBn, ResidualDown};
use semlink_nn::codec::model::{SemanticCodec, INPUT_MEAN, INPUT_STD, SNR_SCALE_DB};
use tch::{Kind, Tensor};

use crate::{CloudError, CloudResult};

/// tch's BatchNorm default.
const BN_EPS: f64 = 1e-5;

fn floats(t: &Tensor) -> CloudResult<Vec<f32>> {
    Vec::<f32>::try_from(t.detach().to_kind(Kind::Float).flatten(0, -1))
        .map_err(|e| CloudError::Internal(format!("reading a weight tensor: {e}")))
}

/// `bn(conv(x))` as one convolution: `W' = W·γ/√(σ²+ε)`, `b' = β − μ·γ/√(σ²+ε)`.
pub fn fold(block: &ConvBn) -> CloudResult<ConvWeights> {
    let w = &block.conv.ws;
    let size = w.size();
    let bn = &block.bn;
    let out_ch = size[0];
    let ones = Tensor::ones([out_ch], (Kind::Float, w.device()));
    let gamma = bn.ws.as_ref().map_or(ones.shallow_clone(), |g| g.detach());
    let beta = bn.bs.as_ref().map_or(ones.zeros_like(), |b| b.detach());
    let scale = &gamma / (bn.running_var.detach() + BN_EPS).sqrt();
    let conv_bias = block
        .conv
        .bs
        .as_ref()
        .map_or(ones.zeros_like(), |b| b.detach());
    let weight = w.detach() * scale.view([out_ch, 1, 1, 1]);
    let bias = beta + (conv_bias - bn.running_mean.detach()) * &scale;
    Ok(ConvWeights {
        out_ch: out_ch as usize,
        in_ch: size[1] as usize,
        kernel: size[2] as usize,
        stride: block.stride as usize,
        padding: block.padding as usize,
        weight: floats(&weight)?,
        bias: floats(&bias)?,
    })
}

fn residual(block: &ResidualDown) -> CloudResult<EncoderLayer> {
    Ok(EncoderLayer::Residual {
        main1: fold(&block.main1)?,
        main2: fold(&block.main2)?,
        shortcut: block.shortcut.as_ref().map(fold).transpose()?,
        relu: block.relu,
    })
}

/// The edge half of a trained VQ codec as plain weights.
pub fn edge_weights(model: &SemanticCodec) -> CloudResult<EdgeEncoderWeights> {
    let e = &model.encoder;
    let attention = match &model.edge_attention {
        Some(a) => Some(SnrAttention {
            // The net feeds the FC snr / 20 dB; the graph takes dB.
            weight: floats(&(a.fc.ws.detach() / SNR_SCALE_DB))?,
            bias: match &a.fc.bs {
                Some(b) => floats(b)?,
                None => vec![0.0; model.cfg.code_dim as usize],
            },
        }),
        None => None,
    };
    let weights = EdgeEncoderWeights {
        input_mean: [INPUT_MEAN; 3],
        input_std: [INPUT_STD; 3],
        layers: vec![
            EncoderLayer::Conv {
                conv: fold(&e.conv1)?,
                relu: true,
            },
            EncoderLayer::Conv {
                conv: fold(&e.conv2)?,
                relu: true,
            },
            residual(&e.res1)?,
            residual(&e.res2)?,
        ],
        attention,
        codebook: floats(&model.vq.codebook)?,
        codebook_size: model.vq.k as usize,
        code_dim: model.vq.d as usize,
    };
    weights
        .validate()
        .map_err(|e| CloudError::Internal(format!("exported edge weights: {e}")))?;
    Ok(weights)
}

/// The edge half as ONNX bytes.
pub fn edge_onnx(model: &SemanticCodec) -> CloudResult<Vec<u8>> {
    semlink_encoder::graph::to_onnx(&edge_weights(model)?)
        .map_err(|e| CloudError::Internal(format!("building the ONNX graph: {e}")))
}
