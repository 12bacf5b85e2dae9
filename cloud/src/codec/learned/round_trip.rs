//! Both halves of the learned codec in one process, as an edge and the cloud would run
//! them: the edge half (the model's `encoder.onnx` in tract, as on the robot) → the
//! entropy-coded grid stream → decoded → the cloud half (libtorch). For offline
//! replays, which take frames in stream order.

use std::path::Path;
use std::sync::Arc;

use image::RgbImage;
use semlink_encoder::runner::OnnxEncoder;
use semlink_rgbd::color::codeword_rc::{GridStreamDecoder, GridStreamEncoder};

use super::LearnedModel;
use crate::{CloudError, CloudResult};

pub struct LearnedRoundTrip {
    model: Arc<LearnedModel>,
    onnx: Vec<u8>,
    snr_db: f32,
    /// Planned for the last frame size seen.
    encoder: Option<OnnxEncoder>,
    /// Bytes of the last payload (`ColorPayload.data`).
    last_payload_bytes: usize,
    /// The edge's and the cloud's ends of the grid stream.
    stream: (GridStreamEncoder, GridStreamDecoder),
    frames: u64,
}

impl LearnedRoundTrip {
    /// Loads and verifies the model directory.
    pub fn load(dir: &Path, snr_db: f32) -> CloudResult<Self> {
        Self::new(Arc::new(LearnedModel::load(dir)?), snr_db)
    }

    /// Encodes and decodes at a channel SNR of `snr_db`.
    pub fn new(model: Arc<LearnedModel>, snr_db: f32) -> CloudResult<Self> {
        if !snr_db.is_finite() {
            return Err(CloudError::Internal(format!(
                "SNR {snr_db} dB is not a finite number"
            )));
        }
        let onnx = model.encoder_bytes()?;
        Ok(Self {
            model,
            onnx,
            snr_db,
            encoder: None,
            last_payload_bytes: 0,
            stream: (
                GridStreamEncoder::new(semlink_rgbd::color::DEFAULT_KEYFRAME_INTERVAL),
                GridStreamDecoder::default(),
            ),
            frames: 0,
        })
    }

    /// Rate-aware code choice at `tolerance`, as the edge's `--rate-tolerance`.
    pub fn with_rate_tolerance(mut self, tolerance: f32) -> CloudResult<Self> {
        let stream = GridStreamEncoder::new(semlink_rgbd::color::DEFAULT_KEYFRAME_INTERVAL)
            .with_rate_tolerance(tolerance)
            .map_err(|e| CloudError::Internal(format!("--rate-tolerance: {e}")))?;
        self.stream.0 = stream;
        self.encoder = None;
        Ok(self)
    }

    pub fn model(&self) -> &Arc<LearnedModel> {
        &self.model
    }

    pub fn last_payload_bytes(&self) -> usize {
        self.last_payload_bytes
    }

    /// The edge half for `width x height` frames, planned once per size.
    fn encoder(&mut self, width: u32, height: u32) -> CloudResult<&OnnxEncoder> {
        let (w, h) = (width as usize, height as usize);
        let planned = self.encoder.as_ref().map(OnnxEncoder::input_size);
        if planned != Some((w, h)) {
            let id = &self.model.model_id;
            let enc = OnnxEncoder::from_bytes_with(&self.onnx, w, h, self.stream.0.chooses_codes())
                .map_err(|e| CloudError::Internal(format!("model {id}: edge half: {e}")))?;
            let k = self.model.config.codebook_size as usize;
            if enc.codebook_size() != k {
                return Err(CloudError::Internal(format!(
                    "model {id}: the edge half has {} codebook entries, the decoder {k}",
                    enc.codebook_size()
                )));
            }
            if enc.grid_size() != self.model.grid(width, height) {
                return Err(CloudError::Internal(format!(
                    "model {id}: the edge half codes {width}x{height} as {:?}, the decoder expects {:?}",
                    enc.grid_size(),
                    self.model.grid(width, height)
                )));
            }
            self.encoder = Some(enc);
        }
        self.encoder
            .as_ref()
            .ok_or_else(|| CloudError::Internal("no edge encoder".into()))
    }

    /// The edge's payload for the next frame of the stream.
    pub fn encode(&mut self, rgb: &RgbImage) -> CloudResult<Vec<u8>> {
        let snr_db = self.snr_db;
        self.encoder(rgb.width(), rgb.height())?;
        let encoder = self
            .encoder
            .as_ref()
            .ok_or_else(|| CloudError::Internal("no edge encoder".into()))?;
        encoder
            .encode_into_stream(&mut self.stream.0, rgb, snr_db)
            .map_err(|e| CloudError::Internal(format!("encoding a frame: {e}")))
    }

    /// The next frame of the stream as the cloud receives it from an edge of this model.
    pub fn apply(&mut self, rgb: &RgbImage) -> CloudResult<RgbImage> {
        let payload = self.encode(rgb)?;
        self.last_payload_bytes = payload.len();
        self.frames += 1;
        let (gw, gh) = self.model.grid(rgb.width(), rgb.height());
        let grid = self
            .stream
            .1
            .decode(&payload, (gw, gh, self.model.bits()), self.frames)
            .map_err(|e| CloudError::Internal(format!("decoding our own payload: {e}")))?;
        self.model
            .decode(&grid, self.snr_db, rgb.width(), rgb.height())
    }
}
