//! The edge half (E + SNR attention + VQ) out of libtorch and into ONNX: libtorch only
//! hands over the trained values (a bit-exact copy); each BatchNorm is folded into its
//! convolution and the attention's SNR scaling into its weights by
//! `semlink_encoder::fold`, in plain Rust, so that the ONNX bytes and the model id are
//! the same on every machine; the graph is built by `semlink_encoder::graph`.

use semlink_encoder::fold::{fold_batch_norm, snr_attention, ConvBatchNorm};
use semlink_encoder::weights::{ConvWeights, EdgeEncoderWeights, EncoderLayer};
use semlink_nn::codec::blocks::{ConvBn, ResidualDown};
use semlink_nn::codec::model::{SemanticCodec, INPUT_MEAN, INPUT_STD, SNR_SCALE_DB};
use tch::{Kind, Tensor};

use semlink_cloud::{CloudError, CloudResult};

/// tch's BatchNorm default.
const BN_EPS: f64 = 1e-5;

/// The tensor's values, copied (f32 weights: no arithmetic, so exact on any CPU).
fn floats(t: &Tensor) -> CloudResult<Vec<f32>> {
    if t.kind() != Kind::Float {
        return Err(CloudError::Internal(format!(
            "a weight tensor is {:?}, the export reads f32",
            t.kind()
        )));
    }
    Vec::<f32>::try_from(t.detach().flatten(0, -1))
        .map_err(|e| CloudError::Internal(format!("reading a weight tensor: {e}")))
}

fn dim(size: &[i64], i: usize) -> CloudResult<usize> {
    size.get(i)
        .and_then(|&d| usize::try_from(d).ok())
        .ok_or_else(|| CloudError::Internal(format!("a conv weight of shape {size:?}")))
}

/// `bn(conv(x))` as one convolution, folded by [`fold_batch_norm`].
pub fn fold(at: &str, block: &ConvBn) -> CloudResult<ConvWeights> {
    let size = block.conv.ws.size();
    let bn = &block.bn;
    let conv_weight = floats(&block.conv.ws)?;
    let conv_bias = block.conv.bs.as_ref().map(floats).transpose()?;
    let gamma = bn.ws.as_ref().map(floats).transpose()?;
    let beta = bn.bs.as_ref().map(floats).transpose()?;
    let running_mean = floats(&bn.running_mean)?;
    let running_var = floats(&bn.running_var)?;
    let layer = ConvBatchNorm {
        out_ch: dim(&size, 0)?,
        in_ch: dim(&size, 1)?,
        kernel: dim(&size, 2)?,
        stride: usize::try_from(block.stride).map_err(|e| CloudError::Internal(e.to_string()))?,
        padding: usize::try_from(block.padding).map_err(|e| CloudError::Internal(e.to_string()))?,
        conv_weight: &conv_weight,
        conv_bias: conv_bias.as_deref(),
        gamma: gamma.as_deref(),
        beta: beta.as_deref(),
        running_mean: &running_mean,
        running_var: &running_var,
        eps: BN_EPS,
    };
    fold_batch_norm(at, &layer).map_err(|e| CloudError::Internal(format!("folding: {e}")))
}

fn residual(at: &str, block: &ResidualDown) -> CloudResult<EncoderLayer> {
    Ok(EncoderLayer::Residual {
        main1: fold(&format!("{at}.main1"), &block.main1)?,
        main2: fold(&format!("{at}.main2"), &block.main2)?,
        shortcut: block
            .shortcut
            .as_ref()
            .map(|s| fold(&format!("{at}.shortcut"), s))
            .transpose()?,
        relu: block.relu,
    })
}

/// The edge half of a trained VQ codec as plain weights.
pub fn edge_weights(model: &SemanticCodec) -> CloudResult<EdgeEncoderWeights> {
    let e = &model.encoder;
    let attention = match &model.edge_attention {
        // The net feeds the FC snr / SNR_SCALE_DB; the graph takes dB.
        Some(a) => Some(
            snr_attention(
                &floats(&a.fc.ws)?,
                a.fc.bs.as_ref().map(floats).transpose()?.as_deref(),
                SNR_SCALE_DB,
            )
            .map_err(|e| CloudError::Internal(format!("attention: {e}")))?,
        ),
        None => None,
    };
    let weights = EdgeEncoderWeights {
        input_mean: [INPUT_MEAN; 3],
        input_std: [INPUT_STD; 3],
        layers: vec![
            EncoderLayer::Conv {
                conv: fold("encoder.conv1", &e.conv1)?,
                relu: true,
            },
            EncoderLayer::Conv {
                conv: fold("encoder.conv2", &e.conv2)?,
                relu: true,
            },
            residual("encoder.res1", &e.res1)?,
            residual("encoder.res2", &e.res2)?,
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
