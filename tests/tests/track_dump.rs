//! `semlink-cloud track`: the localization thread on recorded dumps, through a
//! colour codec; bad frames (no depth, no texture, a corrupt file) are
//! reported and survived; on the real TUM excerpt the trajectory is checked
//! against ground truth by `eval-trajectory`.

mod common;

use std::path::Path;
use std::process::Command;

use common::{bin, fixture, shared_data};
use semlink_rgbd::tum::{TumDump, TumDumpWriter};

fn track(dump: &Path, codec: &str, out: &Path) -> serde_json::Value {
    let res = Command::new(bin("semlink-cloud"))
        .args(["track", "--json", "--codec", codec, "--dump"])
        .arg(dump)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run semlink-cloud track");
    assert!(
        res.status.success(),
        "track failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    serde_json::from_slice(&res.stdout).expect("track JSON")
}

#[test]
fn bad_frames_are_reported_and_tracking_goes_on() {
    let src = TumDump::open(fixture()).expect("fixture");
    let work = tempfile::tempdir().expect("tempdir");
    let dir = work.path().join("bad");
    let mut w =
        TumDumpWriter::create(&dir, src.intrinsics(), "fixture with bad frames").expect("writer");
    // The 5 good frames, one with no depth, one with a flat grey image (no
    // features: depth alone must carry it), the good frames backwards; stamps
    // keep a 30 Hz rhythm.
    let mut k = 0u64;
    let mut put = |f: &mut semlink_rgbd::RgbdFrame, w: &mut TumDumpWriter| {
        let t = 1_305_031_102_000_000_000 + k * 33_333_333;
        f.rgb_stamp_ns = t;
        f.depth_stamp_ns = t;
        k += 1;
        w.write(f).expect("write");
    };
    for i in 0..src.len() {
        put(&mut src.load(i).expect("frame"), &mut w);
    }
    let mut no_depth = src.load(4).expect("frame");
    no_depth.depth.pixels_mut().for_each(|p| p.0[0] = 0);
    put(&mut no_depth, &mut w);
    let mut flat = src.load(4).expect("frame");
    flat.rgb.pixels_mut().for_each(|p| p.0 = [128, 128, 128]);
    put(&mut flat, &mut w);
    for i in (0..src.len()).rev() {
        put(&mut src.load(i).expect("frame"), &mut w);
    }
    drop(w);
    // And one colour file that is not a PNG at all.
    let dump = TumDump::open(&dir).expect("dump");
    let victim = dir.join(&dump.rgb_entries()[2].file);
    std::fs::write(&victim, b"definitely not a png").expect("corrupt");

    let traj = work.path().join("traj.txt");
    let report = track(&dir, "jpeg", &traj);
    for key in [
        "lost_frames",
        "track_ms_median",
        "track_ms_p95",
        "keyframes",
        "loops_closed",
    ] {
        assert!(report.get(key).is_some(), "missing {key}: {report}");
    }
    assert_eq!(report["frames"], 12);
    assert_eq!(report["lost_frames"], 2, "{report}");
    let reasons: Vec<String> = report["lost"]
        .as_array()
        .expect("lost list")
        .iter()
        .map(|l| l["why"].as_str().unwrap_or_default().to_string())
        .collect();
    assert_eq!(
        reasons.iter().filter(|r| r.contains("no depth")).count(),
        1,
        "{reasons:?}"
    );
    assert!(
        reasons.iter().any(|r| r.contains("unreadable")),
        "{reasons:?}"
    );
    // Every other frame has a pose in the trajectory file.
    let poses = std::fs::read_to_string(&traj).expect("trajectory");
    let lines = poses.lines().filter(|l| !l.starts_with('#')).count();
    assert_eq!(lines, 10, "{poses}");
    assert_eq!(report["tracked"], 10);
    assert!(report["depth_only"].as_u64() >= Some(1), "{report}");
}

#[test]
fn tum_excerpt_tracks_within_a_few_centimetres() {
    let Some(dir) = shared_data("tum_fr1_rpy_head") else {
        return;
    };
    let work = tempfile::tempdir().expect("tempdir");
    let traj = work.path().join("traj.txt");
    let report = track(&dir, "raw", &traj);
    assert_eq!(report["lost_frames"], 0, "{report}");
    let ate = report["error"]["ate_rmse_m"].as_f64().expect("ATE");
    eprintln!("tum_fr1_rpy_head raw: ATE {ate:.4} m, report {report}");
    // Measured 2.3 cm; a regression past 5 cm fails.
    assert!(ate < 0.05, "ATE {ate}");
    // The rpy excerpt turns back over its start: the loop-closing thread finds it.
    assert!(report["loops_closed"].as_u64() >= Some(1), "{report}");
    // The file it wrote evaluates to the same numbers.
    let res = Command::new(bin("semlink-cloud"))
        .args(["eval-trajectory", "--json", "--gt"])
        .arg(dir.join("groundtruth.txt"))
        .arg("--est")
        .arg(&traj)
        .output()
        .expect("eval-trajectory");
    assert!(res.status.success());
    let e: serde_json::Value = serde_json::from_slice(&res.stdout).expect("JSON");
    assert!((e["ate_rmse_m"].as_f64().expect("ATE") - ate).abs() < 1e-5);
    assert_eq!(e["matched"], 100);
}

#[test]
fn a_live_run_is_tracked_and_its_trajectory_written() {
    let work = tempfile::tempdir().expect("tempdir");
    let cloud = common::Cloud::start_with(work.path(), &["--localize", "--run-idle-s", "1"]);
    let token = common::token_file(work.path());
    let out = common::stream(&cloud, &fixture(), &token, 77);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let traj = cloud.out.join("robot/run-77/trajectory.txt");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    let poses = loop {
        let n = std::fs::read_to_string(&traj)
            .map(|t| t.lines().filter(|l| !l.starts_with('#')).count())
            .unwrap_or(0);
        if n == 5 || std::time::Instant::now() > deadline {
            break n;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert_eq!(poses, 5, "poses in {}", traj.display());
    // The live file reads as a TUM trajectory with the dump's stamps.
    let written = semlink_cloud_stamps(&traj);
    let sent: Vec<u64> = TumDump::open(fixture())
        .expect("fixture")
        .associated_stamps()
        .into_iter()
        .map(|(rgb, _)| rgb)
        .collect();
    assert_eq!(written, sent);
    // Once the run has been idle, its worker ends and the localization
    // thread rewrites the file with the optimized trajectory.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    let rewritten = loop {
        let head = std::fs::read_to_string(&traj).unwrap_or_default();
        if head.starts_with("# semlink-cloud trajectory after loop closure") {
            break true;
        }
        if std::time::Instant::now() > deadline {
            break false;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert!(
        rewritten,
        "{} not rewritten after the run ended",
        traj.display()
    );
    assert_eq!(semlink_cloud_stamps(&traj), sent);
}

fn semlink_cloud_stamps(path: &Path) -> Vec<u64> {
    semlink_rgbd::tum::read_groundtruth(path)
        .expect("TUM trajectory")
        .iter()
        .map(|p| p.stamp_ns)
        .collect()
}
