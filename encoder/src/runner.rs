//! Runs an exported edge encoder ([`crate::graph`]) with tract: loaded once
//! for one frame size into a typed, optimized, single-threaded plan.

use std::path::Path;
use std::sync::Arc;

use image::RgbImage;
use prost::Message;
use semlink_proto::codewords::{bits_for, CodewordGrid};
use tract_onnx::pb;
use tract_onnx::prelude::*;

use crate::graph::{INPUT_IMAGE, INPUT_SNR, META_CODEBOOK_SIZE, OUTPUT_INDICES};
use crate::weights::MAX_CODEBOOK_SIZE;
use crate::{EncoderError, EncoderResult};

mod distances;
pub use distances::CodeDistanceMap;

type Plan = Arc<TypedRunnableModel>;

/// The edge encoder for one frame size.
#[derive(Debug)]
pub struct OnnxEncoder {
    plan: Plan,
    width: usize,
    height: usize,
    grid_width: u16,
    grid_height: u16,
    codebook_size: usize,
    /// The plan also gives the VQ's distances and its latent (outputs 1, 2).
    with_distances: bool,
}

pub(crate) fn graph_err(why: impl Into<String>) -> EncoderError {
    EncoderError::Graph(why.into())
}

/// Checks the decoded protobuf before tract sees it: the names tract would
/// otherwise trip over, and the codebook size from the metadata.
fn check_proto(proto: &pb::ModelProto) -> EncoderResult<usize> {
    let graph = proto
        .graph
        .as_ref()
        .ok_or_else(|| EncoderError::NotOnnx("the protobuf holds no graph".into()))?;
    if graph.node.is_empty() {
        return Err(EncoderError::NotOnnx("the graph has no nodes".into()));
    }
    let initialized = |name: &str| graph.initializer.iter().any(|t| t.name == name);
    let sources: Vec<&str> = graph
        .input
        .iter()
        .map(|i| i.name.as_str())
        .filter(|n| !initialized(n))
        .collect();
    for needed in [INPUT_IMAGE, INPUT_SNR] {
        if !sources.contains(&needed) {
            return Err(graph_err(format!(
                "no input {needed:?} (inputs: {sources:?}); expected {INPUT_IMAGE:?} f32 [1,3,H,W] and {INPUT_SNR:?} f32 [1,1]"
            )));
        }
    }
    let outputs: Vec<&str> = graph.output.iter().map(|o| o.name.as_str()).collect();
    if !outputs.contains(&OUTPUT_INDICES) {
        return Err(graph_err(format!(
            "no output {OUTPUT_INDICES:?} (outputs: {outputs:?})"
        )));
    }
    let produced = |name: &str| {
        graph
            .node
            .iter()
            .any(|n| n.output.iter().any(|o| o == name))
            || graph.input.iter().any(|i| i.name == name)
            || initialized(name)
    };
    if let Some(missing) = outputs.iter().find(|o| !produced(o)) {
        return Err(graph_err(format!(
            "output {missing:?} is produced by no node"
        )));
    }
    let size = proto
        .metadata_props
        .iter()
        .find(|p| p.key == META_CODEBOOK_SIZE)
        .ok_or_else(|| {
            graph_err(format!(
                "no {META_CODEBOOK_SIZE:?} in metadata_props (export it with semlink_encoder::graph::to_onnx)"
            ))
        })?;
    let k: usize = size
        .value
        .trim()
        .parse()
        .map_err(|_| graph_err(format!("{META_CODEBOOK_SIZE} = {:?}", size.value)))?;
    if k > MAX_CODEBOOK_SIZE {
        return Err(EncoderError::CodebookTooLarge(k));
    }
    if k == 0 {
        return Err(graph_err(format!("{META_CODEBOOK_SIZE} = 0")));
    }
    Ok(k)
}

/// A first convolution without padding and with a stride (a patch stem)
/// would drop a frame's last partial patches, and the grid would no longer be
/// the one the cloud expects: such a model takes only frames whose sides are
/// multiples of its stride.
fn check_patch_stem(proto: &pb::ModelProto, width: usize, height: usize) -> EncoderResult<()> {
    let Some(first) = proto
        .graph
        .iter()
        .flat_map(|g| &g.node)
        .find(|n| n.op_type == "Conv")
    else {
        return Ok(());
    };
    let ints = |name: &str| {
        first
            .attribute
            .iter()
            .find(|a| a.name == name)
            .map(|a| a.ints.clone())
            .unwrap_or_default()
    };
    let unpadded = ints("pads").iter().all(|&p| p == 0);
    let stride = ints("strides").iter().copied().max().unwrap_or(1);
    let stride = usize::try_from(stride).unwrap_or(1);
    if unpadded && stride > 1 && (!width.is_multiple_of(stride) || !height.is_multiple_of(stride)) {
        return Err(EncoderError::FrameSize {
            width,
            height,
            why: format!(
                "this model's first layer reads {stride}x{stride} patches, so both sides must be multiples of {stride}"
            ),
        });
    }
    Ok(())
}

/// The input outlet named `name`.
fn input_index(model: &InferenceModel, name: &str) -> EncoderResult<usize> {
    let outlets = model
        .input_outlets()
        .map_err(EncoderError::tract("listing the inputs"))?;
    outlets
        .iter()
        .position(|o| model.node(o.node).name == name)
        .ok_or_else(|| graph_err(format!("tract sees no input {name:?}")))
}

fn plan_for(
    proto: &pb::ModelProto,
    width: usize,
    height: usize,
    with_distances: bool,
) -> EncoderResult<TypedModel> {
    let mut model = tract_onnx::onnx()
        .model_for_proto_model(proto)
        .map_err(EncoderError::tract("reading the graph"))?;
    let outputs = model
        .output_outlets()
        .map_err(EncoderError::tract("listing the outputs"))?
        .to_vec();
    let indices = outputs
        .iter()
        .copied()
        .find(|o| model.outlet_label(*o) == Some(OUTPUT_INDICES))
        .ok_or_else(|| graph_err(format!("tract sees no output {OUTPUT_INDICES:?}")))?;
    let mut selected = vec![indices];
    if with_distances {
        selected.extend(distances::outlets(&model)?);
    }
    model
        .select_output_outlets(&selected)
        .map_err(EncoderError::tract("selecting the output"))?;
    let image = input_index(&model, INPUT_IMAGE)?;
    let snr = input_index(&model, INPUT_SNR)?;
    model = model
        .with_input_fact(
            image,
            InferenceFact::dt_shape(f32::datum_type(), tvec!(1, 3, height, width)),
        )
        .and_then(|m| {
            m.with_input_fact(snr, InferenceFact::dt_shape(f32::datum_type(), tvec!(1, 1)))
        })
        .map_err(EncoderError::tract("setting the input sizes"))?;
    model
        .into_optimized()
        .map_err(EncoderError::tract("typing and optimizing the graph"))
}

impl OnnxEncoder {
    /// Loads an `.onnx` file for `width x height` frames.
    pub fn load(path: impl AsRef<Path>, width: usize, height: usize) -> EncoderResult<Self> {
        Self::load_with(path, width, height, false)
    }

    /// [`load`](Self::load); `with_distances`: for
    /// [`encode_with_distances`](Self::encode_with_distances) too.
    pub fn load_with(
        path: impl AsRef<Path>,
        width: usize,
        height: usize,
        with_distances: bool,
    ) -> EncoderResult<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| EncoderError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes_with(&bytes, width, height, with_distances).map_err(|e| match e {
            EncoderError::NotOnnx(why) => {
                EncoderError::NotOnnx(format!("{}: {why}", path.display()))
            }
            EncoderError::Graph(why) => EncoderError::Graph(format!("{}: {why}", path.display())),
            other => other,
        })
    }

    /// Loads an ONNX model from memory for `width x height` frames.
    pub fn from_bytes(bytes: &[u8], width: usize, height: usize) -> EncoderResult<Self> {
        Self::from_bytes_with(bytes, width, height, false)
    }

    /// [`from_bytes`](Self::from_bytes); `with_distances`: for
    /// [`encode_with_distances`](Self::encode_with_distances) too.
    pub fn from_bytes_with(
        bytes: &[u8],
        width: usize,
        height: usize,
        with_distances: bool,
    ) -> EncoderResult<Self> {
        let proto =
            pb::ModelProto::decode(bytes).map_err(|e| EncoderError::NotOnnx(e.to_string()))?;
        let codebook_size = check_proto(&proto)?;
        if width == 0 || height == 0 {
            return Err(EncoderError::FrameSize {
                width,
                height,
                why: "no pixels".into(),
            });
        }
        check_patch_stem(&proto, width, height)?;
        let model = plan_for(&proto, width, height, with_distances)?;
        let fact = model
            .output_fact(0)
            .map_err(EncoderError::tract("reading the output fact"))?;
        let shape = fact.shape.as_concrete().map(<[usize]>::to_vec);
        let (grid_height, grid_width) = match (fact.datum_type, shape.as_deref()) {
            (DatumType::I64, Some(&[1, h, w])) => (h, w),
            (dt, _) => {
                return Err(graph_err(format!(
                    "output {OUTPUT_INDICES:?} is {dt:?} {:?} for a {width}x{height} image, expected I64 [1, h, w]",
                    fact.shape
                )))
            }
        };
        let to_u16 = |v: usize| {
            u16::try_from(v).map_err(|_| EncoderError::FrameSize {
                width,
                height,
                why: format!("a code grid side of {v} cells does not fit 16 bits"),
            })
        };
        let (grid_width, grid_height) = (to_u16(grid_width)?, to_u16(grid_height)?);
        let options = RunOptions {
            executor: Some(multithread::Executor::SingleThread),
            ..RunOptions::default()
        };
        let plan = model
            .into_runnable_with_options(&options)
            .map_err(EncoderError::tract("planning"))?;
        tracing::debug!(
            width,
            height,
            grid_width,
            grid_height,
            codebook_size,
            "edge encoder loaded"
        );
        Ok(Self {
            plan,
            width,
            height,
            grid_width,
            grid_height,
            codebook_size,
            with_distances,
        })
    }

    /// The frame size this encoder was loaded for: `(width, height)`.
    pub fn input_size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The code grid: `(width, height)`.
    pub fn grid_size(&self) -> (u16, u16) {
        (self.grid_width, self.grid_height)
    }

    pub fn codebook_size(&self) -> usize {
        self.codebook_size
    }

    /// Bits per index on the wire.
    pub fn bits(&self) -> u8 {
        bits_for(self.codebook_size)
    }

    /// The graph's raw output: `grid_height * grid_width` indices, row-major.
    pub fn indices(&self, rgb: &[u8], snr_db: f32) -> EncoderResult<Vec<i64>> {
        let out = self.run(rgb, snr_db)?;
        let view = out
            .first()
            .ok_or_else(|| graph_err("the plan gave no output"))?
            .to_plain_array_view::<i64>()
            .map_err(EncoderError::tract("reading the indices"))?;
        Ok(view.iter().copied().collect())
    }

    pub(crate) fn run(&self, rgb: &[u8], snr_db: f32) -> EncoderResult<TVec<TValue>> {
        let expected = self.width * self.height * 3;
        if rgb.len() != expected {
            return Err(EncoderError::BufferLength {
                width: self.width,
                height: self.height,
                expected,
                found: rgb.len(),
            });
        }
        if !snr_db.is_finite() {
            return Err(EncoderError::Snr(snr_db));
        }
        let n = self.width * self.height;
        let mut planar = vec![0f32; 3 * n];
        for (i, px) in rgb.chunks_exact(3).enumerate() {
            planar[i] = f32::from(px[0]) / 255.0;
            planar[n + i] = f32::from(px[1]) / 255.0;
            planar[2 * n + i] = f32::from(px[2]) / 255.0;
        }
        let image = tract_ndarray::Array4::from_shape_vec((1, 3, self.height, self.width), planar)
            .map_err(|e| EncoderError::Tract {
                during: "building the input",
                why: e.to_string(),
            })?;
        let snr = tract_ndarray::Array2::from_elem((1, 1), snr_db);
        self.plan
            .run(tvec!(
                Tensor::from(image).into_tvalue(),
                Tensor::from(snr).into_tvalue()
            ))
            .map_err(EncoderError::tract("running the encoder"))
    }

    /// RGB8, HWC, `width x height` as loaded → the frame's codeword grid.
    pub fn encode(&self, rgb: &[u8], snr_db: f32) -> EncoderResult<CodewordGrid> {
        let raw = self.indices(rgb, snr_db)?;
        self.grid(raw)
    }

    /// The graph's indices, checked, as a grid.
    pub(crate) fn grid(&self, raw: Vec<i64>) -> EncoderResult<CodewordGrid> {
        let cells = usize::from(self.grid_width) * usize::from(self.grid_height);
        if raw.len() != cells {
            return Err(graph_err(format!(
                "{} indices for a {}x{} grid",
                raw.len(),
                self.grid_width,
                self.grid_height
            )));
        }
        let indices = raw
            .into_iter()
            .map(|i| {
                u16::try_from(i)
                    .ok()
                    .filter(|&v| usize::from(v) < self.codebook_size)
                    .ok_or(EncoderError::IndexOutOfRange {
                        index: i,
                        codebook_size: self.codebook_size,
                    })
            })
            .collect::<EncoderResult<Vec<u16>>>()?;
        Ok(CodewordGrid::new(
            self.grid_width,
            self.grid_height,
            self.bits(),
            indices,
        )?)
    }

    pub(crate) fn check_size(&self, rgb: &RgbImage) -> EncoderResult<()> {
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        if (w, h) != (self.width, self.height) {
            return Err(EncoderError::ImageSize {
                expected_w: self.width,
                expected_h: self.height,
                found_w: w,
                found_h: h,
            });
        }
        Ok(())
    }

    /// [`encode`](Self::encode) for an image, checked against the loaded size.
    pub fn encode_image(&self, rgb: &RgbImage, snr_db: f32) -> EncoderResult<CodewordGrid> {
        self.check_size(rgb)?;
        self.encode(rgb.as_raw(), snr_db)
    }
}
