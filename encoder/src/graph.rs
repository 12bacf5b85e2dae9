//! The edge encoder as an ONNX graph (opset 13), weights as initializers.
//!
//! - inputs: `image` f32 `[1, 3, height, width]` (RGB in `[0, 1]`: the runner
//!   divides by 255), `snr_db` f32 `[1, 1]`;
//! - output: `indices` int64 `[1, grid_height, grid_width]`.
//!
//! Nodes: `Sub`/`Div` (mean, std), `Conv` + `Relu` per layer, `Add` for the
//! residuals; the attention as `Gemm(snr_db, W[1,D], b[D])` → `Sigmoid` →
//! `Reshape [1,D,1,1]` → `Mul`; the VQ of Eq. 5 as the nearest codeword:
//! `dist_k = ||e_k||^2 − 2 z·e_k` is a 1x1 `Conv` with weight `−2E`
//! `[K,D,1,1]` and bias `||e_k||^2`, then `ArgMin` axis 1, keepdims 0.
//!
//! The model's `metadata_props` carry [`META_CODEBOOK_SIZE`],
//! [`META_CODE_DIM`] and [`META_DOWNSAMPLE`], which the runner reads.

use prost::Message;
use tract_onnx::pb;
use tract_onnx::pb::attribute_proto::AttributeType;
use tract_onnx::pb::tensor_proto::DataType;
use tract_onnx::pb::tensor_shape_proto::{dimension, Dimension};

use crate::weights::{ConvWeights, EdgeEncoderWeights, EncoderLayer, SnrAttention};
use crate::EncoderResult;

pub const OPSET: i64 = 13;
/// ONNX IR version of opset 13 (ONNX 1.8).
pub const IR_VERSION: i64 = 7;
pub const INPUT_IMAGE: &str = "image";
pub const INPUT_SNR: &str = "snr_db";
pub const OUTPUT_INDICES: &str = "indices";
/// The VQ's distance convolution, `‖e_k‖² − 2 z·e_k` `[1, K, h, w]`: the runner
/// reads it, and the latent it convolves, for rate-aware code choice.
pub const VQ_DISTANCE: &str = "vq.distance";
pub const META_FORMAT: &str = "semlink.format";
pub const FORMAT: &str = "semlink-edge-encoder/1";
pub const META_CODEBOOK_SIZE: &str = "semlink.codebook_size";
pub const META_CODE_DIM: &str = "semlink.code_dim";
pub const META_DOWNSAMPLE: &str = "semlink.downsample_factor";

/// Nodes and initializers, with generated names.
#[derive(Default)]
struct Builder {
    nodes: Vec<pb::NodeProto>,
    initializers: Vec<pb::TensorProto>,
}

fn attr_ints(name: &str, ints: &[i64]) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: AttributeType::Ints as i32,
        ints: ints.to_vec(),
        ..Default::default()
    }
}

fn attr_int(name: &str, i: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: AttributeType::Int as i32,
        i,
        ..Default::default()
    }
}

impl Builder {
    fn f32s(&mut self, name: String, dims: &[usize], data: &[f32]) -> String {
        self.initializers.push(pb::TensorProto {
            name: name.clone(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: DataType::Float as i32,
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name
    }

    fn i64s(&mut self, name: String, data: &[i64]) -> String {
        self.initializers.push(pb::TensorProto {
            name: name.clone(),
            dims: vec![data.len() as i64],
            data_type: DataType::Int64 as i32,
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name
    }

    /// Adds a node whose single output is named `output`; returns it.
    fn node(
        &mut self,
        op: &str,
        inputs: &[&str],
        output: String,
        attributes: Vec<pb::AttributeProto>,
    ) -> String {
        self.nodes.push(pb::NodeProto {
            name: format!("{output}/{op}"),
            op_type: op.into(),
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.clone()],
            attribute: attributes,
            ..Default::default()
        });
        output
    }

    fn conv(&mut self, name: &str, x: &str, c: &ConvWeights) -> String {
        let k = c.kernel;
        let w = self.f32s(
            format!("{name}.weight"),
            &[c.out_ch, c.in_ch, k, k],
            &c.weight,
        );
        let b = self.f32s(format!("{name}.bias"), &[c.out_ch], &c.bias);
        let (k, s, p) = (k as i64, c.stride as i64, c.padding as i64);
        self.node(
            "Conv",
            &[x, &w, &b],
            name.to_string(),
            vec![
                attr_ints("kernel_shape", &[k, k]),
                attr_ints("strides", &[s, s]),
                attr_ints("pads", &[p, p, p, p]),
                attr_ints("dilations", &[1, 1]),
                attr_int("group", 1),
            ],
        )
    }

    fn relu(&mut self, x: &str) -> String {
        self.node("Relu", &[x], format!("{x}.relu"), vec![])
    }

    fn layer(&mut self, i: usize, x: &str, layer: &EncoderLayer) -> String {
        match layer {
            EncoderLayer::Conv { conv, relu } => {
                let y = self.conv(&format!("layer{i}.conv"), x, conv);
                if *relu {
                    self.relu(&y)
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
                let m1 = self.conv(&format!("layer{i}.main1"), x, main1);
                let m1 = self.relu(&m1);
                let m2 = self.conv(&format!("layer{i}.main2"), &m1, main2);
                let short = match shortcut {
                    Some(s) => self.conv(&format!("layer{i}.shortcut"), x, s),
                    None => x.to_string(),
                };
                let y = self.node("Add", &[&m2, &short], format!("layer{i}.add"), vec![]);
                if *relu {
                    self.relu(&y)
                } else {
                    y
                }
            }
        }
    }
}

fn tensor_type(elem: DataType, dims: &[Dim]) -> pb::TypeProto {
    let dim = dims
        .iter()
        .map(|d| Dimension {
            denotation: String::new(),
            value: Some(match d {
                Dim::Fixed(v) => dimension::Value::DimValue(*v),
                Dim::Named(s) => dimension::Value::DimParam((*s).into()),
            }),
        })
        .collect();
    pb::TypeProto {
        denotation: String::new(),
        value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
            elem_type: elem as i32,
            shape: Some(pb::TensorShapeProto { dim }),
        })),
    }
}

enum Dim {
    Fixed(i64),
    Named(&'static str),
}

fn value_info(name: &str, elem: DataType, dims: &[Dim]) -> pb::ValueInfoProto {
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(tensor_type(elem, dims)),
        ..Default::default()
    }
}

impl Builder {
    /// `(x - mean) / std` on the `image` input.
    fn normalize(&mut self, weights: &EdgeEncoderWeights) -> String {
        let mean = self.f32s("input.mean".into(), &[1, 3, 1, 1], &weights.input_mean);
        let std = self.f32s("input.std".into(), &[1, 3, 1, 1], &weights.input_std);
        let x = self.node("Sub", &[INPUT_IMAGE, &mean], "input.centred".into(), vec![]);
        self.node("Div", &[&x, &std], "input.normalized".into(), vec![])
    }

    /// `z * sigmoid(snr_db * w + b)`, the scale broadcast over the grid.
    fn attention(&mut self, z: &str, a: &SnrAttention, d: usize) -> String {
        let w = self.f32s("attention.weight".into(), &[1, d], &a.weight);
        let bias = self.f32s("attention.bias".into(), &[d], &a.bias);
        let fc = self.node(
            "Gemm",
            &[INPUT_SNR, &w, &bias],
            "attention.fc".into(),
            vec![],
        );
        let scale = self.node("Sigmoid", &[&fc], "attention.scale".into(), vec![]);
        let shape = self.i64s("attention.shape".into(), &[1, d as i64, 1, 1]);
        let scale = self.node(
            "Reshape",
            &[&scale, &shape],
            "attention.scale4d".into(),
            vec![],
        );
        self.node("Mul", &[z, &scale], "latent.attended".into(), vec![])
    }

    /// Eq. 5: `argmin_k ||z - e_k||^2 = argmin_k ||e_k||^2 - 2 z·e_k`, a 1x1
    /// conv then ArgMin over the codeword axis.
    fn vq(&mut self, z: &str, weights: &EdgeEncoderWeights) -> String {
        let (k, d) = (weights.codebook_size, weights.code_dim);
        let minus_2e: Vec<f32> = weights.codebook.iter().map(|e| -2.0 * e).collect();
        let norms: Vec<f32> = (0..k)
            .map(|i| weights.codeword(i).iter().map(|e| e * e).sum())
            .collect();
        let w = self.f32s("vq.minus_2e".into(), &[k, d, 1, 1], &minus_2e);
        let n = self.f32s("vq.norms".into(), &[k], &norms);
        let dist = self.node(
            "Conv",
            &[z, &w, &n],
            VQ_DISTANCE.into(),
            vec![attr_ints("kernel_shape", &[1, 1])],
        );
        self.node(
            "ArgMin",
            &[&dist],
            OUTPUT_INDICES.into(),
            vec![attr_int("axis", 1), attr_int("keepdims", 0)],
        )
    }
}

/// `image` f32 [1,3,height,width], `snr_db` f32 [1,1] → `indices` i64 [1,h,w].
fn inputs_outputs() -> (Vec<pb::ValueInfoProto>, Vec<pb::ValueInfoProto>) {
    let image = value_info(
        INPUT_IMAGE,
        DataType::Float,
        &[
            Dim::Fixed(1),
            Dim::Fixed(3),
            Dim::Named("height"),
            Dim::Named("width"),
        ],
    );
    // The ablation without attention still takes snr_db, so that every
    // encoder is run the same way; the graph just does not read it.
    let snr = value_info(INPUT_SNR, DataType::Float, &[Dim::Fixed(1), Dim::Fixed(1)]);
    let indices = value_info(
        OUTPUT_INDICES,
        DataType::Int64,
        &[
            Dim::Fixed(1),
            Dim::Named("grid_height"),
            Dim::Named("grid_width"),
        ],
    );
    (vec![image, snr], vec![indices])
}

fn metadata(weights: &EdgeEncoderWeights) -> Vec<pb::StringStringEntryProto> {
    [
        (META_FORMAT, FORMAT.to_string()),
        (META_CODEBOOK_SIZE, weights.codebook_size.to_string()),
        (META_CODE_DIM, weights.code_dim.to_string()),
        (META_DOWNSAMPLE, weights.downsample_factor().to_string()),
    ]
    .into_iter()
    .map(|(key, value)| pb::StringStringEntryProto {
        key: key.into(),
        value,
    })
    .collect()
}

/// The graph for `weights`, checked first ([`EdgeEncoderWeights::validate`]).
pub fn to_model_proto(weights: &EdgeEncoderWeights) -> EncoderResult<pb::ModelProto> {
    weights.validate()?;
    let mut b = Builder::default();
    let mut x = b.normalize(weights);
    for (i, layer) in weights.layers.iter().enumerate() {
        x = b.layer(i, &x, layer);
    }
    if let Some(a) = &weights.attention {
        x = b.attention(&x, a, weights.code_dim);
    }
    b.vq(&x, weights);
    let (input, output) = inputs_outputs();
    Ok(pb::ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![pb::OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: "semlink-encoder".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: "semlink edge encoder: RGB frame → VQ codeword indices".into(),
        graph: Some(pb::GraphProto {
            name: "semlink_edge_encoder".into(),
            node: b.nodes,
            initializer: b.initializers,
            input,
            output,
            ..Default::default()
        }),
        metadata_props: metadata(weights),
        ..Default::default()
    })
}

/// [`to_model_proto`], serialized: the bytes of an `.onnx` file.
pub fn to_onnx(weights: &EdgeEncoderWeights) -> EncoderResult<Vec<u8>> {
    Ok(to_model_proto(weights)?.encode_to_vec())
}
