use std::path::{Path, PathBuf};
use std::sync::Arc;

use image::RgbImage;
use semlink_nn::codec::{CodecConfig, CodecKind, CodecNet};
use semlink_proto::codewords::CodewordGrid;
use semlink_proto::manifest::hex_to_bytes;
use semlink_proto::pb::{ColorCodec as ColorCodecId, ColorPayload};
use semlink_rgbd::color::ColorCodec;

use super::*;
use crate::codec::model_dir::{save_weights, write_manifest};

fn config(kind: CodecKind, codebook_size: i64, attention: bool) -> CodecConfig {
    CodecConfig {
        kind,
        widths: [8, 12, 16],
        encoder_widths: None,
        code_dim: 16,
        codebook_size,
        downsample: 16,
        channel_symbols: 4,
        attention,
        stem_kernel: 5,
    }
}

/// A model directory of random weights; the edge half is `encoder` (any bytes: only
/// its hash is checked when the decoder loads). Returns the directory, named by its id.
fn model_dir(root: &Path, cfg: CodecConfig, encoder: &[u8]) -> (PathBuf, String) {
    let staging = root.join("staging");
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let _net = CodecNet::new(&vs.root(), cfg);
    save_weights(&staging, &vs).unwrap();
    std::fs::write(staging.join("encoder.onnx"), encoder).unwrap();
    let manifest =
        write_manifest(&staging, cfg, "encoder.onnx", "semvq", Default::default()).unwrap();
    let dir = root.join(&manifest.model_id);
    std::fs::rename(&staging, &dir).unwrap();
    (dir, manifest.model_id)
}

fn payload(grid: &CodewordGrid) -> ColorPayload {
    ColorPayload {
        codec: ColorCodecId::LearnedVq as i32,
        data: grid.pack(),
    }
}

#[test]
fn decodes_grids_at_the_frame_snr_and_refuses_bad_ones() {
    let tmp = tempfile::tempdir().unwrap();
    // K = 48: 6 bits on the wire, so indices 48..63 can arrive.
    let (dir, id) = model_dir(tmp.path(), config(CodecKind::Semantic, 48, true), b"edge");
    let model = Arc::new(LearnedModel::load(&dir).unwrap());
    assert_eq!((model.grid(64, 48), model.bits()), ((4, 3), 6));
    let indices: Vec<u16> = (0..12).map(|i| i * 3).collect();
    let grid = CodewordGrid::new(4, 3, 6, indices.clone()).unwrap();

    let mut dec = LearnedColorDecoder::new(Arc::clone(&model), 64, 48);
    let a = dec.decode_at(&payload(&grid), 20.0, 1).unwrap();
    assert_eq!(a.dimensions(), (64, 48));
    assert_eq!(
        dec.decode_at(&payload(&grid), 20.0, 1).unwrap(),
        a,
        "deterministic"
    );
    assert_ne!(
        dec.decode_at(&payload(&grid), 0.0, 1).unwrap(),
        a,
        "SNR attention"
    );
    // The trait decodes at the SNR last set.
    dec.set_snr_db(20.0);
    assert_eq!(dec.decode(&payload(&grid)).unwrap(), a);

    // Beyond K wraps modulo K.
    let mut beyond = indices.clone();
    beyond[5] += 48;
    beyond[5] %= 64;
    let mut wrapped = indices;
    wrapped[5] = beyond[5] % 48;
    let b = CodewordGrid::new(4, 3, 6, beyond).unwrap();
    let w = CodewordGrid::new(4, 3, 6, wrapped).unwrap();
    assert_eq!(
        dec.decode_at(&payload(&b), 20.0, 1).unwrap(),
        dec.decode_at(&payload(&w), 20.0, 1).unwrap()
    );

    let err = dec
        .decode_at(
            &payload(&CodewordGrid::new(5, 3, 6, vec![0; 15]).unwrap()),
            20.0,
            1,
        )
        .unwrap_err();
    assert!(
        err.to_string().contains("5x3") && err.to_string().contains("4x3"),
        "{err}"
    );
    let err = dec
        .decode_at(
            &payload(&CodewordGrid::new(4, 3, 7, vec![0; 12]).unwrap()),
            20.0,
            1,
        )
        .unwrap_err();
    assert!(err.to_string().contains("7 bits"), "{err}");
    let err = dec.decode_at(&payload(&grid), f32::NAN, 1).unwrap_err();
    assert!(err.to_string().contains("SNR"), "{err}");
    let mut truncated = payload(&grid);
    truncated.data.pop();
    let err = dec.decode_at(&truncated, 20.0, 1).unwrap_err();
    assert!(matches!(err, CloudError::MalformedFrame(_)), "{err}");
    let err = dec.decode(&ColorPayload::default()).unwrap_err();
    assert!(err.to_string().contains(&id), "{err}");
    // Entropy-coded grids: a temporal one decodes after its reference frame only.
    let mut stream = semlink_rgbd::color::codeword_rc::GridStreamEncoder::new(30);
    let (first, second) = (stream.encode(grid.clone()), stream.encode(b.clone()));
    let coded = |data: Vec<u8>| ColorPayload {
        codec: ColorCodecId::LearnedVq as i32,
        data,
    };
    assert_eq!(dec.decode_at(&coded(first), 20.0, 7).unwrap(), a);
    let lost = dec.decode_at(&coded(second.clone()), 20.0, 9).unwrap_err();
    assert!(matches!(lost, CloudError::ReferenceLost(_)), "{lost}");
    let err = dec.encode(&RgbImage::new(64, 48)).unwrap_err();
    assert!(err.to_string().contains("decodes only"), "{err}");
}

#[test]
fn cache_loads_once_by_id_and_refuses_unknown_or_mismatched_models() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, id) = model_dir(tmp.path(), config(CodecKind::VqVae, 64, false), b"edge");
    let cache = CodecCache::new(tmp.path().to_path_buf());
    let model = LearnedModel::load(&dir).unwrap();
    let sha = hex_to_bytes(&model.encoder_sha256).unwrap();
    assert!(model.matches_sha256(&sha));

    let a = cache.resolve(&id, &sha).unwrap();
    let b = cache.resolve(&id, &sha).unwrap();
    assert!(Arc::ptr_eq(&a, &b), "loaded once");
    assert_eq!(cache.loaded(), 1);

    let mut wrong = sha.clone();
    wrong[0] ^= 1;
    let err = cache.resolve(&id, &wrong).unwrap_err();
    assert!(
        err.to_string().contains(&id) && err.to_string().contains(&model.encoder_sha256),
        "{err}"
    );
    assert!(matches!(err, CloudError::Unsupported(_)));
    // Refused before loading, too.
    let fresh = CodecCache::new(tmp.path().to_path_buf());
    assert!(fresh.resolve(&id, &wrong).is_err());
    assert_eq!(fresh.loaded(), 0);

    let err = cache.resolve("vq-nope", &sha).unwrap_err();
    assert!(err.to_string().contains("vq-nope") && err.to_string().contains("not known"));
    assert!(cache.resolve("../x", &sha).is_err());
}

#[test]
fn deep_jscc_models_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, _) = model_dir(tmp.path(), config(CodecKind::DeepJscc, 64, false), b"edge");
    let err = LearnedModel::load(&dir).unwrap_err();
    assert!(err.to_string().contains("no codeword indices"), "{err}");
}

#[test]
fn default_model_is_the_first_semantic_one_with_attention() {
    let tmp = tempfile::tempdir().unwrap();
    let err = default_model_dir(tmp.path()).unwrap_err();
    assert!(err.to_string().contains("--codec-model"), "{err}");
    model_dir(tmp.path(), config(CodecKind::VqVae, 64, true), b"a");
    model_dir(tmp.path(), config(CodecKind::Semantic, 64, false), b"b");
    assert!(default_model_dir(tmp.path()).is_err());
    // A distilled fast encoder is used only when named, wherever it sorts.
    let fast = CodecConfig {
        encoder_widths: Some([4, 8, 8]),
        ..config(CodecKind::Semantic, 64, true)
    };
    model_dir(tmp.path(), fast, b"f");
    assert!(default_model_dir(tmp.path()).is_err());
    let (want, _) = model_dir(tmp.path(), config(CodecKind::Semantic, 64, true), b"c");
    assert_eq!(default_model_dir(tmp.path()).unwrap(), want);
    let err = default_model_dir(&tmp.path().join("none")).unwrap_err();
    assert!(err.to_string().contains("none"), "{err}");
}

#[test]
fn round_trip_runs_the_onnx_edge_half_then_the_decoder() {
    use semlink_encoder::synthetic::{synthetic, test_image, SyntheticSpec};
    let tmp = tempfile::tempdir().unwrap();
    let onnx = semlink_encoder::to_onnx(&synthetic(&SyntheticSpec::small(true), 9)).unwrap();
    let (dir, _) = model_dir(tmp.path(), config(CodecKind::Semantic, 64, true), &onnx);
    let mut rt = LearnedRoundTrip::load(&dir, 15.0).unwrap();
    let rgb = RgbImage::from_raw(64, 48, test_image(64, 48, 3)).unwrap();
    let back = rt.apply(&rgb).unwrap();
    assert_eq!(back.dimensions(), (64, 48));
    // A 7-byte header and the range coder's bytes: at most the 9 of 4x3 packed
    // 6-bit indices, plus its 5-byte flush.
    let bytes = rt.last_payload_bytes();
    assert!((8..=7 + 9 + 5).contains(&bytes), "{bytes}");
    // The same frame again: coded against the first, a few bytes.
    assert_eq!(rt.apply(&rgb).unwrap(), back);
    assert!(
        rt.last_payload_bytes() <= bytes,
        "{}",
        rt.last_payload_bytes()
    );
    // Another frame size plans the encoder again.
    let small = RgbImage::from_raw(32, 32, test_image(32, 32, 1)).unwrap();
    assert_eq!(rt.apply(&small).unwrap().dimensions(), (32, 32));

    // An edge half whose codebook differs from the decoder's is refused.
    let (dir, _) = model_dir(tmp.path(), config(CodecKind::Semantic, 128, true), &onnx);
    let err = LearnedRoundTrip::load(&dir, 15.0)
        .unwrap()
        .apply(&rgb)
        .unwrap_err();
    assert!(err.to_string().contains("codebook"), "{err}");
}
