//! The learned colour codec's cloud half: `COLOR_CODEC_LEARNED_VQ` payloads (packed
//! codeword grids, `semlink_proto::codewords`) back to RGB through a VQ model's libtorch
//! decoder, at the SNR each frame's header names.
//!
//! - [`LearnedModel`]: a verified model directory (see [`super::model_dir`]) whose net
//!   decodes codeword indices; its weights behind a lock (libtorch tensors are `Send`,
//!   not `Sync`), so one loaded model serves every session.
//! - [`CodecCache`]: the models of the cloud's `--models DIR`, loaded once per
//!   `model_id` and checked against the hash an edge announces.
//! - [`LearnedColorDecoder`]: a session's [`ColorCodec`] (decode only).
//! - [`LearnedRoundTrip`]: both halves in one process (the edge's ONNX encoder in tract,
//!   then pack → unpack → decode) for offline replays (`track/map --codec learned`).
//!
//! A received index at or above the codebook size K (a bit error when K is not a power of
//! two) wraps modulo K, as training's simulated channel does
//! (`semlink_nn::codec::channel::flip_index_bits`).

mod cache;
mod round_trip;

use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use image::RgbImage;
use semlink_nn::codec::{CodecConfig, CodecKind, CodecNet};
use semlink_proto::codewords::{bits_for, CodewordGrid};
use semlink_proto::manifest::{hex_to_bytes, ModelManifest};
use semlink_proto::pb::{ColorCodec as ColorCodecId, ColorPayload};
use semlink_rgbd::color::codeword_rc::{GridStreamDecoder, GridStreamError};
use semlink_rgbd::color::ColorCodec;
use semlink_rgbd::{RgbdError, RgbdResult};
use tch::{Kind, Tensor};

use super::model_dir::{CodecDetails, CodecModel, MANIFEST_FILE};
use crate::{CloudError, CloudResult};

pub use cache::CodecCache;
pub use round_trip::LearnedRoundTrip;

/// Where `semlink-cloud track/map --codec learned` looks for a model by default.
pub const SHIPPED_MODELS: &str = "models/codec";

/// Lower-case hex of raw bytes (a SHA-256 as hellos and headers carry it).
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A loaded VQ codec model, shared by the sessions that use it.
#[derive(Debug)]
pub struct LearnedModel {
    pub model_id: String,
    /// Lower-case hex SHA-256 of the edge half: what a hello must announce.
    pub encoder_sha256: String,
    pub config: CodecConfig,
    pub dir: PathBuf,
    manifest: ModelManifest,
    net: Mutex<CodecModel>,
}

impl LearnedModel {
    /// Loads and verifies `dir` (both hashes, see [`CodecModel::load`]); refuses a
    /// family that sends no codeword indices (Deep-JSCC).
    pub fn load(dir: &Path) -> CloudResult<Self> {
        let model = CodecModel::load(dir)?;
        if !matches!(model.net, CodecNet::Vq(_)) {
            return Err(CloudError::Unsupported(format!(
                "model {} ({}) is a {:?} codec: it sends no codeword indices, so it cannot \
                 decode COLOR_CODEC_LEARNED_VQ frames",
                model.manifest.model_id,
                dir.display(),
                model.details.config.kind
            )));
        }
        Ok(Self {
            model_id: model.manifest.model_id.clone(),
            encoder_sha256: model.manifest.encoder_sha256.to_ascii_lowercase(),
            config: model.details.config,
            dir: dir.to_path_buf(),
            manifest: model.manifest.clone(),
            net: Mutex::new(model),
        })
    }

    /// Whether `sha256` (raw bytes, as in a hello or a frame header) names this
    /// model's edge half.
    pub fn matches_sha256(&self, sha256: &[u8]) -> bool {
        hex_to_bytes(&self.encoder_sha256).is_some_and(|own| own == sha256)
    }

    /// The code grid for a `width x height` frame: `(width, height)` in cells.
    pub fn grid(&self, width: u32, height: u32) -> (u16, u16) {
        let (w, h) = self.config.grid(i64::from(width), i64::from(height));
        (
            u16::try_from(w).unwrap_or(u16::MAX),
            u16::try_from(h).unwrap_or(u16::MAX),
        )
    }

    /// Bits per index on the wire.
    pub fn bits(&self) -> u8 {
        bits_for(self.config.codebook_size as usize)
    }

    /// The edge half's bytes, verified against the manifest.
    pub fn encoder_bytes(&self) -> CloudResult<Vec<u8>> {
        let path = self.dir.join(&self.manifest.encoder_file);
        let bytes = std::fs::read(&path)
            .map_err(|e| CloudError::Internal(format!("{}: {e}", path.display())))?;
        if !self.manifest.matches(&bytes) {
            return Err(CloudError::Internal(format!(
                "{}: the edge half no longer matches its manifest's SHA-256",
                path.display()
            )));
        }
        Ok(bytes)
    }

    /// Checks a received grid against this model and the frame size.
    pub fn check_grid(&self, grid: &CodewordGrid, width: u32, height: u32) -> CloudResult<()> {
        let (gw, gh) = self.grid(width, height);
        if (grid.width, grid.height) != (gw, gh) {
            return Err(CloudError::MalformedFrame(format!(
                "codeword grid {}x{}, model {} codes a {width}x{height} frame as {gw}x{gh}",
                grid.width, grid.height, self.model_id
            )));
        }
        if grid.bits != self.bits() {
            return Err(CloudError::MalformedFrame(format!(
                "codeword grid of {} bits per index, model {} (K = {}) sends {}",
                grid.bits,
                self.model_id,
                self.config.codebook_size,
                self.bits()
            )));
        }
        Ok(())
    }

    /// A received grid → the `width x height` frame, decoded for a channel of `snr_db`.
    pub fn decode(
        &self,
        grid: &CodewordGrid,
        snr_db: f32,
        width: u32,
        height: u32,
    ) -> CloudResult<RgbImage> {
        self.check_grid(grid, width, height)?;
        if !snr_db.is_finite() {
            return Err(CloudError::MalformedFrame(format!(
                "frame SNR {snr_db} dB is not a finite number"
            )));
        }
        let k = self.config.codebook_size;
        let indices: Vec<i64> = grid.indices.iter().map(|&i| i64::from(i) % k).collect();
        let wrapped = grid.indices.iter().filter(|&&i| i64::from(i) >= k).count();
        if wrapped > 0 {
            tracing::debug!(model = %self.model_id, wrapped, "codeword indices beyond the codebook wrapped");
        }
        let shape = [1, i64::from(grid.height), i64::from(grid.width)];
        let net = self.net.lock().unwrap_or_else(|e| e.into_inner());
        let CodecNet::Vq(vq) = &net.net else {
            return Err(CloudError::Internal(format!(
                "model {} holds no VQ net",
                self.model_id
            )));
        };
        // The inputs are checked above; a libtorch exception (tch panics on one) still
        // rejects the frame rather than ending the run's worker.
        let decoded = std::panic::catch_unwind(AssertUnwindSafe(|| {
            tch::no_grad(|| {
                let indices = Tensor::from_slice(&indices).view(shape);
                let snr = Tensor::from_slice(&[snr_db]);
                let image = vq.decode_indices(&indices, &snr, i64::from(height), i64::from(width));
                to_rgb8(&image, width, height)
            })
        }));
        match decoded {
            Ok(result) => result,
            Err(_) => Err(CloudError::Internal(format!(
                "model {}: libtorch failed decoding a {}x{} grid",
                self.model_id, grid.width, grid.height
            ))),
        }
    }
}

/// `[1, 3, H, W]` float in [0, 1] → RGB8.
fn to_rgb8(image: &Tensor, width: u32, height: u32) -> CloudResult<RgbImage> {
    let want = [1, 3, i64::from(height), i64::from(width)];
    if image.size() != want {
        return Err(CloudError::Internal(format!(
            "the decoder gave {:?}, expected {want:?}",
            image.size()
        )));
    }
    let hwc = (image.clamp(0.0, 1.0) * 255.0)
        .round()
        .to_kind(Kind::Uint8)
        .squeeze_dim(0)
        .permute([1, 2, 0])
        .contiguous()
        .view([-1]);
    let bytes = Vec::<u8>::try_from(&hwc)
        .map_err(|e| CloudError::Internal(format!("reading the decoded image: {e}")))?;
    RgbImage::from_raw(width, height, bytes)
        .ok_or_else(|| CloudError::Internal("decoded image of the wrong length".into()))
}

/// A session's colour decoder for one model and frame size.
pub struct LearnedColorDecoder {
    model: Arc<LearnedModel>,
    width: u32,
    height: u32,
    /// The SNR of the last header seen: what [`ColorCodec::decode`] decodes at.
    snr_db: f32,
    /// The grids' chain: a temporal grid decodes on top of the frame before.
    stream: GridStreamDecoder,
    /// The sequence [`ColorCodec::decode`] gives the next payload (stream order).
    next_sequence: u64,
}

impl LearnedColorDecoder {
    pub fn new(model: Arc<LearnedModel>, width: u32, height: u32) -> Self {
        Self {
            model,
            width,
            height,
            snr_db: 20.0,
            stream: GridStreamDecoder::default(),
            next_sequence: 0,
        }
    }

    pub fn model(&self) -> &Arc<LearnedModel> {
        &self.model
    }

    /// The SNR [`ColorCodec::decode`] decodes at from now on (the frame header's).
    pub fn set_snr_db(&mut self, snr_db: f32) {
        self.snr_db = snr_db;
    }

    /// Decodes frame `sequence`'s payload for a channel of `snr_db`; a temporal
    /// grid whose reference frame was not decoded is [`CloudError::ReferenceLost`].
    pub fn decode_at(
        &mut self,
        payload: &ColorPayload,
        snr_db: f32,
        sequence: u64,
    ) -> CloudResult<RgbImage> {
        if payload.codec != ColorCodecId::LearnedVq as i32 {
            return Err(CloudError::MalformedFrame(format!(
                "colour codec {} given to the learned decoder",
                payload.codec
            )));
        }
        self.snr_db = snr_db;
        let (gw, gh) = self.model.grid(self.width, self.height);
        let expected = (gw, gh, self.model.bits());
        let grid = self
            .stream
            .decode(&payload.data, expected, sequence)
            .map_err(|e| match e {
                GridStreamError::ReferenceLost { .. } => CloudError::ReferenceLost(e.to_string()),
                e => CloudError::MalformedFrame(format!("learned colour payload: {e}")),
            })?;
        self.model.decode(&grid, snr_db, self.width, self.height)
    }
}

impl ColorCodec for LearnedColorDecoder {
    fn id(&self) -> ColorCodecId {
        ColorCodecId::LearnedVq
    }

    fn name(&self) -> String {
        format!("learned-{}", self.model.model_id)
    }

    fn encode(&mut self, _: &RgbImage) -> RgbdResult<ColorPayload> {
        Err(RgbdError::ColorCodec {
            codec: self.name(),
            why:
                "the cloud decodes only: frames are encoded on the edge (offline: LearnedRoundTrip)"
                    .into(),
        })
    }

    fn decode(&mut self, payload: &ColorPayload) -> RgbdResult<RgbImage> {
        let snr_db = self.snr_db;
        self.next_sequence += 1;
        let sequence = self.next_sequence;
        self.decode_at(payload, snr_db, sequence)
            .map_err(|e| RgbdError::ColorCodec {
                codec: self.name(),
                why: e.to_string(),
            })
    }
}

/// Whether the manifest in `dir` describes the semantic codec with SNR attention
/// and the encoder its decoder was trained with (a distilled fast encoder is
/// only used when named).
fn is_semantic_with_attention(dir: &Path) -> bool {
    let Ok(manifest) = ModelManifest::load(&dir.join(MANIFEST_FILE)) else {
        return false;
    };
    serde_json::to_value(&manifest.details)
        .and_then(serde_json::from_value::<CodecDetails>)
        .is_ok_and(|d| {
            d.config.kind == CodecKind::Semantic
                && d.config.attention
                && d.config.encoder_widths.is_none()
        })
}

/// The first model directory under `root`, by name, whose manifest is the semantic codec
/// with SNR attention: the default of `--codec-model`.
pub fn default_model_dir(root: &Path) -> CloudResult<PathBuf> {
    let entries = std::fs::read_dir(root).map_err(|e| {
        CloudError::Internal(format!(
            "no codec models at {}: {e}; pass --codec-model DIR",
            root.display()
        ))
    })?;
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    dirs.into_iter()
        .find(|d| is_semantic_with_attention(d))
        .ok_or_else(|| {
            CloudError::Internal(format!(
                "no model under {} is the semantic codec with SNR attention (kind \"semantic\", \
                 attention true in manifest.json); pass --codec-model DIR",
                root.display()
            ))
        })
}

#[cfg(test)]
mod tests;
