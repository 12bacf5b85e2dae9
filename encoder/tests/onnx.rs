//! The exported graph run by tract against the naive reference forward pass.

use prost::Message;
use semlink_encoder::graph::{self, META_CODEBOOK_SIZE};
use semlink_encoder::reference;
use semlink_encoder::synthetic::{synthetic, test_image, SyntheticSpec};
use semlink_encoder::{EncoderError, OnnxEncoder};
use semlink_proto::codewords::CodewordGrid;

const W: usize = 64;
const H: usize = 48;

/// Runs `images` random frames through tract and the reference; returns
/// (cells compared, cells equal, distinct indices seen).
fn compare(spec: &SyntheticSpec, seed: u64, images: u64) -> (usize, usize, usize) {
    let weights = synthetic(spec, seed);
    let onnx = semlink_encoder::to_onnx(&weights).expect("export");
    let enc = OnnxEncoder::from_bytes(&onnx, W, H).expect("load");
    assert_eq!(enc.grid_size(), (4, 3));
    assert_eq!(weights.grid_size(W, H).expect("grid"), (4, 3));
    assert_eq!((enc.codebook_size(), enc.bits()), (64, 6));
    let (mut total, mut equal) = (0, 0);
    let mut seen = std::collections::BTreeSet::new();
    for i in 0..images {
        let rgb = test_image(W, H, seed * 1000 + i);
        let snr_db = -5.0 + 3.0 * i as f32;
        let got = enc.encode(&rgb, snr_db).expect("tract");
        let z = reference::latent(&weights, &rgb, W, H, snr_db).expect("reference");
        assert_eq!((z.width, z.height), (4, 3));
        let distances = reference::distances(&weights, &z);
        let want: Vec<u16> = distances
            .iter()
            .map(|d| reference::argmin(d) as u16)
            .collect();
        assert_eq!(
            reference::encode(&weights, &rgb, W, H, snr_db).expect("reference"),
            CodewordGrid::new(4, 3, 6, want.clone()).expect("grid")
        );
        assert_eq!((got.width, got.height, got.bits), (4, 3, 6));
        for (cell, (a, b)) in got.indices.iter().zip(&want).enumerate() {
            total += 1;
            seen.insert(*b);
            if a == b {
                equal += 1;
            } else {
                let d = &distances[cell];
                let gap = (d[usize::from(*a)] - d[usize::from(*b)]).abs();
                eprintln!("cell {cell}: tract {a}, reference {b}, distance gap {gap:e}");
            }
        }
    }
    (total, equal, seen.len())
}

#[test]
fn tract_matches_the_reference_with_and_without_attention() {
    let mut total = 0;
    let mut equal = 0;
    for (spec, seed) in [
        (SyntheticSpec::small(false), 11),
        (SyntheticSpec::small(true), 12),
        (SyntheticSpec::small(true), 13),
        (SyntheticSpec::small_patch(true), 14),
    ] {
        let (t, e, distinct) = compare(&spec, seed, 16);
        eprintln!(
            "attention {}, patch stem {}, seed {seed}: {e}/{t} equal, {distinct} distinct codewords",
            spec.attention, spec.patch_stem
        );
        assert!(
            distinct >= 8,
            "degenerate test: only {distinct} codewords used"
        );
        total += t;
        equal += e;
    }
    assert!(
        equal as f64 >= 0.999 * total as f64,
        "{equal} of {total} indices equal"
    );
}

/// A patch stem would drop a frame's last partial patches: the encoder
/// refuses such a frame size when loaded, naming the multiple it needs.
#[test]
fn a_patch_stem_takes_only_sides_that_are_multiples_of_its_patch() {
    let onnx = semlink_encoder::to_onnx(&synthetic(&SyntheticSpec::small_patch(false), 4))
        .expect("export");
    for (w, h) in [(66, 48), (64, 50)] {
        let err = OnnxEncoder::from_bytes(&onnx, w, h).expect_err("not a multiple of 4");
        assert!(
            matches!(err, EncoderError::FrameSize { .. })
                && err.to_string().contains("multiples of 4"),
            "{err}"
        );
    }
    let enc = OnnxEncoder::from_bytes(&onnx, 80, 48).expect("multiples of 4");
    assert_eq!(enc.grid_size(), (5, 3));
    // The strided stems pad, so any size loads.
    let strided =
        semlink_encoder::to_onnx(&synthetic(&SyntheticSpec::small(false), 4)).expect("export");
    assert_eq!(
        OnnxEncoder::from_bytes(&strided, 66, 50)
            .expect("any size")
            .grid_size(),
        (5, 4)
    );
}

#[test]
fn attention_reads_the_snr() {
    let weights = synthetic(&SyntheticSpec::small(true), 5);
    let enc = OnnxEncoder::from_bytes(&semlink_encoder::to_onnx(&weights).expect("export"), W, H)
        .expect("load");
    let rgb = test_image(W, H, 5);
    let low = enc.encode(&rgb, -20.0).expect("encode");
    let high = enc.encode(&rgb, 40.0).expect("encode");
    assert_ne!(low, high, "the SNR changed no codeword");
    assert!(matches!(
        enc.encode(&rgb, f32::NAN),
        Err(EncoderError::Snr(_))
    ));
}

#[test]
fn wrong_sizes_and_foreign_files_are_refused() {
    let weights = synthetic(&SyntheticSpec::small(false), 3);
    let onnx = semlink_encoder::to_onnx(&weights).expect("export");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("encoder.onnx");
    std::fs::write(&path, &onnx).expect("write");
    let enc = OnnxEncoder::load(&path, W, H).expect("load from a file");

    let small = image::RgbImage::new(32, 24);
    let err = enc.encode_image(&small, 10.0).expect_err("size");
    assert!(
        matches!(err, EncoderError::ImageSize { found_w: 32, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("64x48"), "{err}");
    let err = enc.encode(&[0u8; 10], 10.0).expect_err("buffer");
    assert!(
        matches!(err, EncoderError::BufferLength { found: 10, .. }),
        "{err}"
    );
    let ok = enc
        .encode_image(&image::RgbImage::new(W as u32, H as u32), 10.0)
        .expect("right size");
    assert_eq!(ok.indices.len(), 12);

    let png = dir.path().join("not.onnx");
    std::fs::write(&png, b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR garbage").expect("write");
    let err = OnnxEncoder::load(&png, W, H).expect_err("not onnx");
    assert!(matches!(err, EncoderError::NotOnnx(_)), "{err}");
    assert!(err.to_string().contains("not.onnx"), "{err}");
    assert!(matches!(
        OnnxEncoder::from_bytes(b"", W, H),
        Err(EncoderError::NotOnnx(_))
    ));
    let err = OnnxEncoder::load(dir.path().join("missing.onnx"), W, H).expect_err("missing");
    assert!(matches!(err, EncoderError::Io { .. }), "{err}");
}

#[test]
fn graphs_without_the_expected_names_or_metadata_are_refused() {
    let weights = synthetic(&SyntheticSpec::small(true), 4);
    let proto = graph::to_model_proto(&weights).expect("export");

    let mut renamed = proto.clone();
    if let Some(g) = &mut renamed.graph {
        g.input[1].name = "snr".into();
    }
    let err = OnnxEncoder::from_bytes(&renamed.encode_to_vec(), W, H).expect_err("input");
    assert!(matches!(err, EncoderError::Graph(_)), "{err}");
    assert!(err.to_string().contains("snr_db"), "{err}");

    let mut no_output = proto.clone();
    if let Some(g) = &mut no_output.graph {
        g.output[0].name = "attention.scale".into();
    }
    let err = OnnxEncoder::from_bytes(&no_output.encode_to_vec(), W, H).expect_err("output");
    assert!(err.to_string().contains("indices"), "{err}");

    let mut dangling = proto.clone();
    if let Some(g) = &mut dangling.graph {
        g.output.push(g.output[0].clone());
        g.output[1].name = "nowhere".into();
    }
    let err = OnnxEncoder::from_bytes(&dangling.encode_to_vec(), W, H).expect_err("dangling");
    assert!(err.to_string().contains("nowhere"), "{err}");

    let mut huge = proto.clone();
    for p in &mut huge.metadata_props {
        if p.key == META_CODEBOOK_SIZE {
            p.value = "65537".into();
        }
    }
    let err = OnnxEncoder::from_bytes(&huge.encode_to_vec(), W, H).expect_err("codebook");
    assert!(
        matches!(err, EncoderError::CodebookTooLarge(65537)),
        "{err}"
    );

    let mut bare = proto;
    bare.metadata_props.clear();
    let err = OnnxEncoder::from_bytes(&bare.encode_to_vec(), W, H).expect_err("metadata");
    assert!(err.to_string().contains(META_CODEBOOK_SIZE), "{err}");
}

/// The distances tract gives for rate-aware code choice are the reference's
/// (`‖e_k‖² − 2 z·e_k`, code-major), and the mean error is `‖z − e_nearest‖²`'s.
#[test]
fn code_distances_match_the_reference() {
    let weights = synthetic(&SyntheticSpec::small(true), 5);
    let onnx = semlink_encoder::to_onnx(&weights).expect("export");
    let enc = OnnxEncoder::from_bytes_with(&onnx, W, H, true).expect("load");
    let rgb = test_image(W, H, 77);
    let (grid, d) = enc.encode_with_distances(&rgb, 12.0).expect("tract");
    assert_eq!(grid, enc.encode(&rgb, 12.0).expect("plain"));
    let z = reference::latent(&weights, &rgb, W, H, 12.0).expect("reference");
    let want = reference::distances(&weights, &z);
    let cells = grid.indices.len();
    assert_eq!(d.by_code.len(), cells * enc.codebook_size());
    let mut error = 0.0;
    for (cell, row) in want.iter().enumerate() {
        for (k, w) in row.iter().enumerate() {
            let got = d.by_code[k * cells + cell];
            assert!(
                (got - w).abs() <= 1e-3 * (1.0 + w.abs()),
                "cell {cell} code {k}: {got} vs {w}"
            );
        }
        let norm: f32 = (0..z.channels)
            .map(|c| z.data[c * cells + cell].powi(2))
            .sum();
        error += norm + row[usize::from(grid.indices[cell])];
    }
    let error = error / cells as f32;
    assert!(
        (d.mean_error - error).abs() <= 1e-3 * (1.0 + error),
        "{} vs {error}",
        d.mean_error
    );
    // Without them loaded, asking is an error, not a panic.
    let plain = OnnxEncoder::from_bytes(&onnx, W, H).expect("load");
    assert!(plain.encode_with_distances(&rgb, 12.0).is_err());
}
