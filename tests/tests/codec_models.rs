//! The learned codec's cloud commands on the shipped models: the edge half re-exported
//! from the libtorch weights is the shipped ONNX, tract picks libtorch's codewords,
//! `eval` prints its figures, a tampered model is refused, and training runs end to end
//! on a tiny model (and refuses the test sequence).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{bin, fixture, repo_root};

fn shipped_models() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(repo_root().join("models/codec"))
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.join("manifest.json").is_file())
                .collect()
        })
        .unwrap_or_default();
    dirs.sort();
    dirs
}

fn copy_dir(src: &Path, dst: &Path) {
    std::fs::create_dir_all(dst).expect("mkdir");
    for e in std::fs::read_dir(src).expect("read dir") {
        let e = e.expect("entry");
        std::fs::copy(e.path(), dst.join(e.file_name())).expect("copy");
    }
}

fn cloud(args: &[&str]) -> std::process::Output {
    // The defaults (models/codec, ../shared/data) are relative to the repository.
    Command::new(bin("semlink-cloud"))
        .current_dir(repo_root())
        .args(args)
        .output()
        .expect("run semlink-cloud")
}

fn json(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

fn manifest(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).expect("manifest"))
        .expect("manifest JSON")
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("utf8 path")
}

#[test]
fn shipped_models_reexport_identically_and_tract_matches_libtorch() {
    let models = shipped_models();
    assert!(
        models.len() >= 5,
        "models/codec/ should hold ours (2 operating points), the ablation, VQ-VAE, Deep-JSCC"
    );
    let tmp = tempfile::tempdir().expect("tmp");
    let fixture = fixture();
    let mut exported = 0;
    for m in &models {
        let before = manifest(m);
        if before["encoder_file"] != "encoder.onnx" {
            continue; // Deep-JSCC: libtorch only
        }
        let copy = tmp.path().join(m.file_name().expect("name"));
        copy_dir(m, &copy);
        let report = json(&cloud(&[
            "export",
            "--json",
            "--model",
            path_str(&copy),
            "--check-dump",
            path_str(&fixture),
            "--check-frames",
            "5",
        ]));
        let share = report["parity"]["identical_share"]
            .as_f64()
            .expect("parity");
        assert!(share >= 0.999, "{}: {share}", m.display());
        // Same weights, same graph, same hash: the ONNX is reproducible from the weights.
        assert_eq!(report["model_id"], before["model_id"], "{}", m.display());
        assert_eq!(manifest(&copy)["encoder_sha256"], before["encoder_sha256"]);
        exported += 1;
    }
    assert!(exported >= 4, "VQ models exported: {exported}");
}

#[test]
fn eval_prints_the_named_figures() {
    let tmp = tempfile::tempdir().expect("tmp");
    let fixture = fixture();
    let out = tmp.path().join("plots");
    let report = json(&cloud(&[
        "eval",
        "--json",
        "--dump",
        path_str(&fixture),
        "--frames",
        "2",
        "--snrs",
        "0,20",
        "--jpeg-qualities",
        "1,5,50",
        "--sizes",
        "640x480",
        "--h264-qps",
        "30,46",
        "--task-jpeg-qualities",
        "50",
        "--task-h264-qps",
        "30",
        "--rate-tolerances",
        "3",
        "--task-rate-tolerances",
        "3",
        "--out",
        path_str(&out),
    ]));
    for m in [
        "ours",
        "ours-no-attention",
        "deep-jscc",
        "vq-vae",
        "jpeg",
        "h264",
    ] {
        let high = report["psnr_vs_snr"][m]["20"].as_f64().unwrap_or(0.0);
        assert!(high > 15.0, "{m} at 20 dB: {high}");
    }
    // Noise costs quality on the digital paths.
    let jpeg = &report["psnr_vs_snr"]["jpeg"];
    assert!(jpeg["0"].as_f64() < jpeg["20"].as_f64(), "{jpeg}");
    assert!(report["rd"]["ours"].as_array().map_or(0, Vec::len) >= 2);
    assert_eq!(report["rd"]["jpeg"].as_array().map_or(0, Vec::len), 3);
    // H.264: the quantizer orders bytes and quality; ours is compared at each point.
    let h264 = report["rd"]["h264"].as_array().expect("rd.h264");
    assert_eq!(h264.len(), 2);
    assert!(h264[0]["bytes_per_frame"].as_f64() > h264[1]["bytes_per_frame"].as_f64());
    assert!(h264[0]["psnr_db"].as_f64() > h264[1]["psnr_db"].as_f64());
    let per_point = report["h264_ratio_per_point"]
        .as_array()
        .expect("h264 ratios");
    let rate_aware = report["rd"]["ours-rate-aware"]
        .as_array()
        .expect("rd.ours-rate-aware");
    assert_eq!(
        per_point.len(),
        report["rd"]["ours"].as_array().map_or(0, Vec::len) + rate_aware.len()
    );
    // Rate-aware choice: one point per VQ model, fewer bytes than its plain stream.
    let plain = report["codeword_bytes"]
        .as_object()
        .expect("codeword_bytes");
    assert_eq!(rate_aware.len(), plain.len());
    for (m, c) in plain {
        let point = &report["rate_aware"][m][0];
        assert_eq!(point["tolerance"].as_f64(), Some(3.0), "{m}");
        let (cheap, full) = (
            point["bytes_per_frame"].as_f64().unwrap_or(f64::MAX),
            c["stream_bytes_per_frame"].as_f64().unwrap_or(0.0),
        );
        assert!(cheap < full, "{m}: {cheap} B with choice, {full} B without");
        assert!(
            point["psnr_db"].as_f64().unwrap_or(0.0) > 10.0,
            "{m}: {point}"
        );
    }
    // Against H.264's smallest stream, qp 46's here.
    for p in per_point {
        let (ratio, ours) = (
            p["smallest_h264_ratio"].as_f64(),
            p["bytes_per_frame"].as_f64(),
        );
        let smallest = h264[1]["bytes_per_frame"].as_f64();
        assert!(
            matches!((ratio, ours, smallest), (Some(r), Some(o), Some(s)) if (r * o - s).abs() < 1e-6 * s),
            "{p}"
        );
        assert_eq!(p["smallest_h264_psnr_db"], h264[1]["psnr_db"], "{p}");
    }
    assert!(
        report["encode_ms_640x480"]["h264-qp30"]
            .as_f64()
            .unwrap_or(0.0)
            > 0.0
    );
    // Rate–task: every operating point tracked; bytes and PSNR from its rd point.
    let task = &report["task"];
    for (m, n) in [("raw", 1), ("jpeg", 1), ("h264", 1)] {
        let pts = task[m]
            .as_array()
            .unwrap_or_else(|| panic!("task.{m}: {task}"));
        assert_eq!(pts.len(), n, "{m}");
        assert!(pts[0]["ate_rmse_m"].as_f64().is_some(), "{m}: {}", pts[0]);
        assert!(pts[0]["miou"].is_null(), "no labelled dump given");
    }
    assert_eq!(task["h264"][0]["label"], "qp30");
    assert!(task["h264"][0]["bytes_per_frame"].as_f64().unwrap_or(0.0) > 0.0);
    assert!(task["ours"].as_array().map_or(0, Vec::len) >= 2, "{task}");
    let cheap = task["ours-rate-aware"]
        .as_array()
        .expect("task.ours-rate-aware");
    assert!(!cheap.is_empty(), "{task}");
    assert!(cheap[0]["ate_rmse_m"].as_f64().is_some(), "{}", cheap[0]);
    for m in ["ours", "jpeg-q90", "vq-vae", "deep-jscc"] {
        assert!(
            report["encode_ms_640x480"][m].as_f64().unwrap_or(0.0) > 0.0,
            "{m}"
        );
    }
    let usage = report["codebook_usage"]["ours"].as_f64().unwrap_or(0.0);
    assert!(usage > 0.05 && usage <= 1.0, "{usage}");
    assert!(report.get("jpeg_bytes_ratio_at_equal_psnr").is_some());
    for p in [
        "psnr_vs_snr.png",
        "ms_ssim_vs_snr.png",
        "rd.png",
        "time_vs_size.png",
        "ate_vs_bytes.png",
    ] {
        assert!(image::open(out.join(p)).is_ok(), "{p}");
    }
}

#[test]
fn a_model_whose_weights_differ_from_its_manifest_is_refused() {
    let models = shipped_models();
    let m = models.first().expect("a shipped model");
    let tmp = tempfile::tempdir().expect("tmp");
    let copy = tmp.path().join("m");
    copy_dir(m, &copy);
    let w = copy.join("weights.safetensors");
    let mut bytes = std::fs::read(&w).expect("weights");
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40;
    std::fs::write(&w, bytes).expect("write");
    let fixture = fixture();
    let out = cloud(&[
        "eval",
        "--dump",
        path_str(&fixture),
        "--models",
        path_str(&copy),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("do not match the manifest"), "{err}");
}

#[test]
fn a_tiny_model_trains_exports_and_refuses_the_test_set() {
    let tmp = tempfile::tempdir().expect("tmp");
    let images = tmp.path().join("images");
    std::fs::create_dir_all(&images).expect("mkdir");
    for i in 0..6u32 {
        let img = image::RgbImage::from_fn(80, 64, |u, v| {
            image::Rgb([
                (u * 3 + i * 20) as u8,
                (v * 4) as u8,
                ((u + v) % 50 * 5) as u8,
            ])
        });
        img.save(images.join(format!("{i}.png"))).expect("png");
    }
    let work = tmp.path().join("work");
    let model = tmp.path().join("model");
    let run = |data: &Path| {
        cloud(&[
            "train",
            "--json",
            "--data",
            path_str(data),
            "--out",
            path_str(&work),
            "--model-out",
            path_str(&model),
            "--iterations",
            "12",
            "--batch",
            "2",
            "--crop",
            "32",
            "--widths",
            "8,8,16",
            "--code-dim",
            "8",
            "--codebook-size",
            "16",
            "--channel-symbols",
            "2",
            "--holdout-every",
            "3",
        ])
    };
    let report = json(&run(&images));
    assert_eq!(report["iterations"], 12);
    let m = manifest(&model);
    assert_eq!(m["encoder_file"], "encoder.onnx");
    assert_eq!(m["config"]["codebook_size"], 16);
    for f in ["encoder.onnx", "weights.safetensors", "manifest.json"] {
        assert!(model.join(f).is_file(), "{f}");
    }
    assert!(work.join("curves.csv").is_file() && work.join("psnr.png").is_file());
    // Fine-tuning from that model: its architecture, the PSNR before and after.
    let tuned = tmp.path().join("tuned");
    let out = cloud(&[
        "train",
        "--json",
        "--init",
        path_str(&model),
        "--data",
        path_str(&images),
        "--out",
        path_str(&tmp.path().join("tune-work")),
        "--model-out",
        path_str(&tuned),
        "--iterations",
        "3",
        "--batch",
        "2",
        "--crop",
        "32",
        "--holdout-every",
        "3",
    ]);
    let tune = json(&out);
    assert_eq!(tune["init_model_id"], m["model_id"], "{tune}");
    assert!(
        tune["init_val_psnr_db"]["analog"]["20"].as_f64().is_some(),
        "{tune}"
    );
    let t = manifest(&tuned);
    assert_eq!(
        t["config"]["codebook_size"], 16,
        "the init model's architecture"
    );
    assert_eq!(t["training"]["init_model"], m["model_id"]);
    assert_ne!(t["model_id"], m["model_id"]);
    // The test sequence, even under another path, is never trained on.
    let tum = tmp.path().join("tum_fr1_rpy_head");
    std::os::unix::fs::symlink(&images, &tum).expect("symlink");
    let out = run(&tum);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("test set"), "{err}");
}
