//! Edge and cloud as two processes on loopback, streaming a recorded dump:
//! every associated frame arrives, depth is bit-identical, the cloud's dump
//! re-reads with the same association, and the JPEG PSNR of each frame is reported.

#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;

use common::{stream, token_file, Cloud};
use semlink_rgbd::quality::psnr_db;
use semlink_rgbd::tum::TumDump;

fn stream_and_verify(dump_dir: &Path, min_frames: usize) {
    let work = tempfile::tempdir().unwrap();
    let cloud = Cloud::start(work.path());
    let source = TumDump::open(dump_dir).unwrap();
    assert!(
        source.len() >= min_frames,
        "{} associated frames",
        source.len()
    );

    let out = stream(&cloud, dump_dir, &token_file(work.path()), 1);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "edge failed: {stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    assert_eq!(summary["frames_acked"], source.len() as u64, "{summary}");
    assert_eq!(summary["frames_dropped"], 0);
    assert_eq!(summary["frames_rejected"], 0);

    let received = TumDump::open(cloud.out.join("robot/run-1")).expect("cloud dump re-reads");
    assert_eq!(
        received.len(),
        source.len(),
        "every associated frame arrived"
    );
    assert_eq!(
        received.associated_stamps(),
        source.associated_stamps(),
        "same association"
    );
    assert_eq!(received.intrinsics(), source.intrinsics());

    let mut psnrs = Vec::new();
    for i in 0..source.len() {
        let (a, b) = (source.load(i).unwrap(), received.load(i).unwrap());
        assert!(a.depth == b.depth, "frame {i}: depth not bit-identical");
        let p = psnr_db(&a.rgb, &b.rgb).unwrap();
        println!("frame {i:3} rgb {} JPEG PSNR {p:.2} dB", a.rgb_stamp_ns);
        psnrs.push(p);
    }
    let mean = psnrs.iter().sum::<f64>() / psnrs.len() as f64;
    let min = psnrs.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "JPEG PSNR over {} frames: mean {mean:.2} dB, min {min:.2} dB",
        psnrs.len()
    );
    assert!(min > 28.0, "JPEG q90 should stay above 28 dB, got {min:.2}");

    let sessions = cloud.http_get("/sessions").unwrap();
    assert!(sessions.contains("\"frames_ok\":"), "{sessions}");
    let metrics = cloud.http_get("/metrics").unwrap();
    assert!(
        metrics.contains(&format!(
            "semlink_frames_total{{outcome=\"ok\"}} {}",
            source.len()
        )),
        "{metrics}"
    );
}

#[test]
fn fixture_dump_streams_end_to_end() {
    stream_and_verify(&common::fixture(), 5);
}

#[test]
fn tum_fr1_rpy_head_streams_end_to_end() {
    let Some(dir) = common::shared_data("tum_fr1_rpy_head") else {
        return;
    };
    stream_and_verify(&dir, 100);
}

/// `semlink-edge bench --json` on the fixture with `extra` flags: its one object.
fn bench_json(extra: &[&str]) -> serde_json::Value {
    let fixture = common::fixture();
    let mut args = vec!["bench", "--dump", fixture.to_str().unwrap(), "--json"];
    args.extend_from_slice(extra);
    let out = common::edge(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

#[test]
fn bench_json_has_the_documented_keys() {
    let v = bench_json(&[]);
    assert_eq!(v["frames"], 5);
    let color = v["color"].as_object().unwrap();
    assert!(color.contains_key("jpeg-q90"), "{v}");
    assert!(color.contains_key("h264-qp30-g30"), "{v}");
    for row in color.values() {
        for key in ["bytes_per_frame", "encode_ms", "psnr_db"] {
            assert!(row[key].as_f64().is_some(), "{key} in {row}");
        }
    }
    let depth = v["depth"].as_object().unwrap();
    for name in ["raw", "png", "rvl+zstd1", "palette-rc"] {
        let row = &depth[name];
        assert_eq!(row["lossless"], true, "{name}: {row}");
        for key in ["bytes_per_frame", "encode_ms", "ratio_vs_raw"] {
            assert!(row[key].as_f64().is_some(), "{key} in {row}");
        }
    }
    assert!(
        depth["palette-rc"]["bytes_per_frame"].as_f64() < depth["png"]["bytes_per_frame"].as_f64()
    );
}

#[test]
fn bench_times_a_learned_encoder_as_the_agent_runs_it() {
    let model = common::repo_root().join("models/codec/semvq-778b5102");
    let manifest = model.join("manifest.json");
    let v = bench_json(&["--frames", "2", "--model", manifest.to_str().unwrap()]);
    let row = &v["learned"]["semvq-778b5102"];
    let bytes = row["bytes_per_frame"].as_f64().expect("bytes");
    // The 16x model's 40x30 grid of 8-bit indices, entropy coded: well under raw.
    assert!(bytes > 0.0 && bytes < 1200.0, "{row}");
    let (median, p95) = (row["encode_ms"].as_f64(), row["encode_ms_p95"].as_f64());
    assert!(median.is_some_and(|m| m > 0.0) && p95 >= median, "{row}");

    // A manifest whose encoder file does not match is refused, naming both.
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::copy(&manifest, dir.path().join("manifest.json")).expect("copy");
    std::fs::write(dir.path().join("encoder.onnx"), b"not the model").expect("write");
    let out = common::edge(&[
        "bench",
        "--dump",
        common::fixture().to_str().unwrap(),
        "--model",
        dir.path().join("manifest.json").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("does not match"),
        "{err}"
    );
}

/// A cloud that cannot write (here: a plain file where the run's directory goes)
/// answers RETRY, not REJECTED: the edge keeps the frames, reconnects, and once the
/// disk is usable again every frame ends up in the cloud's dump.
#[test]
fn a_cloud_that_cannot_store_a_frame_gets_it_again_later() {
    retried_frames_all_arrive("jpeg", 7);
}

/// The same with H.264, whose frames decode only in order: the frame decoded,
/// then not stored, and sent again must not break the chain.
#[test]
fn h264_frames_sent_again_after_a_retry_all_arrive() {
    retried_frames_all_arrive("h264", 8);
}

fn retried_frames_all_arrive(codec: &str, run_id: u64) {
    let work = tempfile::tempdir().unwrap();
    let cloud = Cloud::start(work.path());
    let blocker = cloud.out.join(format!("robot/run-{run_id}"));
    std::fs::create_dir_all(blocker.parent().unwrap()).unwrap();
    std::fs::write(&blocker, "not a directory").unwrap();

    let token = token_file(work.path());
    let edge = std::process::Command::new(common::bin("semlink-edge"))
        .args(["stream", "--dump"])
        .arg(common::fixture())
        .args(["--cloud", &cloud.url(), "--token-file"])
        .arg(&token)
        .args(["--codec", codec, "--pace", "fast", "--run-id"])
        .arg(run_id.to_string())
        .arg("--json")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while !cloud
        .http_get("/metrics")
        .is_some_and(|m| m.contains("semlink_frames_total{outcome=\"retry\"}"))
    {
        assert!(std::time::Instant::now() < deadline, "no RETRY answered");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::fs::remove_file(&blocker).unwrap();

    let out = edge.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "edge failed: {stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    assert_eq!(summary["frames_acked"], 5, "{summary}");
    assert_eq!(summary["frames_rejected"], 0, "{summary}");
    assert!(
        summary["frames_retry_requested"].as_u64() >= Some(1),
        "{summary}"
    );
    assert!(stderr.contains("could not store frame"), "{stderr}");
    let received = TumDump::open(&blocker).expect("the run's dump after the retry");
    assert_eq!(
        received.len(),
        5,
        "every frame stored once the disk was back"
    );
}
