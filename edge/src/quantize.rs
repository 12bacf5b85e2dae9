//! The learned colour codec on the edge: the verified encoder model run by
//! tract (`semlink-encoder`) turns each frame into VQ codeword indices,
//! entropy-coded against the previous frame's (`semlink_rgbd::color::codeword_rc`)
//! for `COLOR_CODEC_LEARNED_VQ`, with an intra grid every keyframe interval.
//! Its decoder half runs only in the cloud.

use std::path::Path;

use image::RgbImage;
use semlink_encoder::OnnxEncoder;
use semlink_proto::pb::{ColorCodec as ColorCodecId, ColorPayload};
use semlink_rgbd::color::codeword_rc::GridStreamEncoder;
use semlink_rgbd::color::ColorCodec;
use semlink_rgbd::{RgbdError, RgbdResult};

use crate::model::LocalModel;
use crate::{EdgeError, EdgeResult};

pub struct LearnedColorCodec {
    encoder: OnnxEncoder,
    model_id: String,
    snr_db: f32,
    stream: GridStreamEncoder,
}

impl LearnedColorCodec {
    /// The verified model's encoder, planned for `width x height` frames,
    /// encoding for a channel of `snr_db`, with rate-aware code choice at
    /// `rate_tolerance` (`semlink_rgbd::color::codeword_choice`; 0: the
    /// nearest codes).
    pub fn new(
        model: &LocalModel,
        width: u32,
        height: u32,
        snr_db: f32,
        rate_tolerance: f32,
    ) -> EdgeResult<Self> {
        Self::open(
            &model.manifest.model_id,
            &model.encoder_path,
            (width, height),
            snr_db,
            rate_tolerance,
        )
    }

    /// An encoder file, unverified (tests, benchmarks), with rate-aware code
    /// choice at `rate_tolerance`.
    pub fn open(
        model_id: &str,
        path: &Path,
        (width, height): (u32, u32),
        snr_db: f32,
        rate_tolerance: f32,
    ) -> EdgeResult<Self> {
        let stream = GridStreamEncoder::new(semlink_rgbd::color::DEFAULT_KEYFRAME_INTERVAL)
            .with_rate_tolerance(rate_tolerance)
            .map_err(|e| EdgeError::Config(format!("encode.rate_tolerance: {e}")))?;
        if !snr_db.is_finite() {
            return Err(EdgeError::Config(format!(
                "encode.snr_db must be finite, got {snr_db}"
            )));
        }
        let encoder = OnnxEncoder::load_with(
            path,
            width as usize,
            height as usize,
            stream.chooses_codes(),
        )
        .map_err(|e| EdgeError::Model(format!("model {model_id}: {e}")))?;
        let (gw, gh) = encoder.grid_size();
        tracing::info!(model = %model_id, width, height, grid = %format!("{gw}x{gh}"), bits = encoder.bits(), snr_db, rate_tolerance, "learned colour codec ready");
        Ok(Self {
            encoder,
            model_id: model_id.to_string(),
            snr_db,
            stream,
        })
    }

    /// An intra grid every `frames` frames (0: only the first and those asked for).
    pub fn with_keyframe_interval(mut self, frames: u32) -> Self {
        self.stream = self.stream.with_keyframe_interval(frames);
        self
    }

    pub fn encoder(&self) -> &OnnxEncoder {
        &self.encoder
    }
}

impl ColorCodec for LearnedColorCodec {
    fn id(&self) -> ColorCodecId {
        ColorCodecId::LearnedVq
    }

    fn name(&self) -> String {
        format!("learned-{}", self.model_id)
    }

    fn encode(&mut self, rgb: &RgbImage) -> RgbdResult<ColorPayload> {
        let data = self
            .encoder
            .encode_into_stream(&mut self.stream, rgb, self.snr_db)
            .map_err(|e| RgbdError::ColorCodec {
                codec: self.name(),
                why: e.to_string(),
            })?;
        Ok(ColorPayload {
            codec: ColorCodecId::LearnedVq as i32,
            data,
        })
    }

    fn request_keyframe(&mut self) {
        self.stream.request_keyframe();
    }

    fn decode(&mut self, _: &ColorPayload) -> RgbdResult<RgbImage> {
        Err(RgbdError::ColorCodec {
            codec: self.name(),
            why: "the learned codec decodes only in the cloud: the edge holds the encoder half"
                .into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use semlink_encoder::synthetic::{synthetic, test_image, SyntheticSpec};

    #[test]
    fn encodes_frames_into_entropy_coded_codewords() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("encoder.onnx");
        let weights = synthetic(&SyntheticSpec::small(true), 9);
        std::fs::write(&path, semlink_encoder::to_onnx(&weights).expect("export")).expect("write");
        let mut codec = LearnedColorCodec::open("m1", &path, (64, 48), 15.0, 0.0).expect("codec");
        assert_eq!(
            (codec.id(), codec.name()),
            (ColorCodecId::LearnedVq, "learned-m1".into())
        );
        let rgb = RgbImage::from_raw(64, 48, test_image(64, 48, 3)).expect("image");
        let payload = codec.encode(&rgb).expect("encode");
        assert_eq!(payload.codec, ColorCodecId::LearnedVq as i32);
        let mut stream = semlink_rgbd::color::codeword_rc::GridStreamDecoder::default();
        let grid = stream.decode(&payload.data, (4, 3, 6), 1).expect("decode");
        // The next frame is coded against this one, and decodes only after it.
        let next = codec.encode(&rgb).expect("encode");
        assert_eq!(
            semlink_rgbd::color::codeword_rc::is_temporal(&next.data),
            Some(true)
        );
        assert_eq!(
            stream.decode(&next.data, (4, 3, 6), 2).expect("decode"),
            grid
        );
        let want = semlink_encoder::reference::encode(&weights, rgb.as_raw(), 64, 48, 15.0)
            .expect("reference");
        assert_eq!(grid, want);

        let err = codec.decode(&payload).expect_err("edge cannot decode");
        assert!(err.to_string().contains("only in the cloud"), "{err}");
        let err = codec.encode(&RgbImage::new(32, 32)).expect_err("size");
        assert!(err.to_string().contains("64x48"), "{err}");

        // Rate-aware code choice: the same frames, fewer or equal bytes, and a
        // grid stream the cloud decodes as it does any other.
        let mut cheap = LearnedColorCodec::open("m1", &path, (64, 48), 15.0, 4.0).expect("codec");
        let mut stream = semlink_rgbd::color::codeword_rc::GridStreamDecoder::default();
        let frames: Vec<RgbImage> = (0..4)
            .map(|i| RgbImage::from_raw(64, 48, test_image(64, 48, 3 + i)).expect("image"))
            .collect();
        let mut plain = LearnedColorCodec::open("m1", &path, (64, 48), 15.0, 0.0).expect("codec");
        let (mut plain_bytes, mut cheap_bytes) = (0, 0);
        for (i, rgb) in frames.iter().enumerate() {
            plain_bytes += plain.encode(rgb).expect("encode").data.len();
            let payload = cheap.encode(rgb).expect("encode");
            cheap_bytes += payload.data.len();
            stream
                .decode(&payload.data, (4, 3, 6), i as u64 + 1)
                .expect("decodes");
        }
        assert!(cheap_bytes <= plain_bytes, "{cheap_bytes} > {plain_bytes}");
        let err = LearnedColorCodec::open("m1", &path, (64, 48), 15.0, -1.0)
            .err()
            .expect("negative tolerance");
        assert!(err.to_string().contains("rate_tolerance"), "{err}");

        std::fs::write(&path, b"not a model").expect("write");
        let err = LearnedColorCodec::open("m1", &path, (64, 48), 15.0, 0.0)
            .err()
            .expect("not onnx");
        assert!(err.to_string().contains("not an ONNX model"), "{err}");
    }
}
