//! `serve --map`: the cloud builds each run's semantic map while the edge streams,
//! serves it over HTTP (status, map files, trajectory, live feed) and in the viewer;
//! the live map agrees with the offline `map` command on the same frames, and the
//! viewer draws it in a real browser (headless Chromium).

#![allow(clippy::unwrap_used)]

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::{bin, fixture, map_cloud_with, repo_root, stream, token_file, Cloud, TOKEN};

fn map_cloud(work: &Path, idle_s: &str) -> Cloud {
    map_cloud_with(work, &["--run-idle-s", idle_s])
}

fn status(cloud: &Cloud) -> serde_json::Value {
    let body = cloud
        .http_get(&format!("/runs/robot/1?token={TOKEN}"))
        .expect("run status");
    serde_json::from_str(&body).unwrap()
}

/// Polls the run's status until `done` holds (at most `secs`).
fn wait_for(cloud: &Cloud, secs: u64, what: &str, done: impl Fn(&serde_json::Value) -> bool) {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        let s = status(cloud);
        if done(&s) {
            return;
        }
        assert!(Instant::now() < deadline, "waiting for {what}: {s}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Occupied voxels of a semlink PLY (x, y, z float; r, g, b uchar; label int;
/// confidence float): centre in mm → class.
fn ply_voxels(bytes: &[u8]) -> HashMap<[i32; 3], i32> {
    let end = b"end_header\n";
    let at = bytes
        .windows(end.len())
        .position(|w| w == end)
        .expect("PLY header");
    let header = std::str::from_utf8(&bytes[..at]).unwrap();
    let n: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .expect("vertex count")
        .parse()
        .unwrap();
    let body = &bytes[at + end.len()..];
    assert_eq!(body.len(), n * 23, "PLY body size");
    let f = |b: &[u8]| f32::from_le_bytes(b.try_into().unwrap());
    body.chunks_exact(23)
        .map(|r| {
            let mm = |v: f32| (f64::from(v) * 1000.0).round() as i32;
            let key = [mm(f(&r[0..4])), mm(f(&r[4..8])), mm(f(&r[8..12]))];
            (key, i32::from_le_bytes(r[15..19].try_into().unwrap()))
        })
        .collect()
}

#[test]
fn serve_map_builds_the_map_live_and_agrees_with_offline_map() {
    let work = tempfile::tempdir().unwrap();
    let cloud = map_cloud(work.path(), "5");
    let out = stream(&cloud, &fixture(), &token_file(work.path()), 1);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["frames_acked"], 5, "{summary}");

    // While the run is live: the API lists it, and its map and trajectory can be fetched.
    let runs = cloud.http_get(&format!("/runs?token={TOKEN}")).unwrap();
    assert!(runs.contains("\"robot_id\":\"robot\""), "{runs}");
    assert!(
        cloud.http_get("/runs").is_none(),
        "the runs API needs the token"
    );
    wait_for(&cloud, 60, "every frame fused", |s| s["frames_fused"] == 5);
    let s = status(&cloud);
    println!("{s}");
    assert_eq!(s["state"], "live");
    assert_eq!(s["frames_tracked"], 5);
    assert_eq!(s["skipped"]["segmentation"], 0);
    assert!(s["mapping_lag_ms_p95"].as_f64().unwrap() > 0.0);
    let classes = s["map"]["classes"].as_array().unwrap();
    assert!(classes.iter().any(|c| c["name"] == "floor"), "{s}");
    let live_ply = cloud
        .http_get_bytes(&format!("/runs/robot/1/map.ply?token={TOKEN}"))
        .unwrap();
    assert!(!ply_voxels(&live_ply).is_empty());
    let png = cloud
        .http_get_bytes(&format!("/runs/robot/1/map.png?token={TOKEN}"))
        .unwrap();
    assert!(png.starts_with(b"\x89PNG"));
    let ot = cloud
        .http_get_bytes(&format!("/runs/robot/1/map.ot?token={TOKEN}"))
        .unwrap();
    assert!(ot.starts_with(b"# Octomap OcTree file"), "map.ot");
    let traj = cloud
        .http_get(&format!("/runs/robot/1/trajectory.txt?token={TOKEN}"))
        .unwrap();
    assert_eq!(traj.lines().filter(|l| !l.starts_with('#')).count(), 5);

    // Still live, the map is saved beside the dump every second (--map-snapshot-s 1),
    // whole: it loads.
    let run_dir = cloud.out.join("robot/run-1");
    let snapshot = run_dir.join("map.semlink");
    let deadline = Instant::now() + Duration::from_secs(3);
    while !snapshot.exists() {
        assert!(Instant::now() < deadline, "no map snapshot while live");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(
        status(&cloud)["state"],
        "live",
        "snapshot taken before the run ended"
    );
    let saved = semlink_cloud::octree::SemanticOctree::load(&snapshot).expect("snapshot loads");
    assert!(saved.occupied_leaves().count() > 0);

    // The run ends (idle): its map is written beside its dump.
    wait_for(&cloud, 60, "the run to finish", |s| {
        s["state"] == "finished"
    });
    let deadline = Instant::now() + Duration::from_secs(30);
    while !run_dir.join("map.ply").exists() {
        assert!(Instant::now() < deadline, "map files not written");
        std::thread::sleep(Duration::from_millis(100));
    }
    let live = ply_voxels(&std::fs::read(run_dir.join("map.ply")).unwrap());

    // The offline command on the frames the cloud stored builds the same map.
    let offline_dir = work.path().join("offline");
    let res = Command::new(bin("semlink-cloud"))
        .args([
            "map", "--codec", "raw", "--pace", "fast", "--json", "--dump",
        ])
        .arg(&run_dir)
        .arg("--out")
        .arg(&offline_dir)
        .arg("--seg-model")
        .arg(repo_root().join("models/seg"))
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let offline = ply_voxels(&std::fs::read(offline_dir.join("map.ply")).unwrap());
    let same = offline
        .iter()
        .filter(|(k, c)| live.get(*k) == Some(*c))
        .count();
    let agree = same as f64 / offline.len() as f64;
    println!(
        "live map {} voxels, offline {} voxels, {:.2} % of offline voxels with the same class live",
        live.len(),
        offline.len(),
        agree * 100.0
    );
    assert!(agree >= 0.99, "agreement {agree}");
    assert!(live.len().abs_diff(offline.len()) <= offline.len() / 100);
}

/// Where `scripts/setup` puts playwright-core; `None` (skip) outside CI when absent.
fn browser_modules() -> Option<PathBuf> {
    let modules = std::env::var_os("SEMLINK_BROWSER_MODULES")
        .map(PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME")
                .map(|h| PathBuf::from(h).join(".cache/semlink/browser/node_modules"))
        })?;
    let chromium = std::env::var_os("SEMLINK_CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    if modules.join("playwright-core").is_dir() && chromium.is_file() {
        return Some(modules);
    }
    let why = format!(
        "headless Chromium ({}) or playwright-core ({}) not installed: run scripts/setup",
        chromium.display(),
        modules.display()
    );
    assert!(std::env::var_os("CI").is_none(), "{why}");
    eprintln!("SKIPPED: {why}");
    None
}

#[test]
fn the_viewer_draws_the_live_map_in_headless_chromium() {
    let Some(modules) = browser_modules() else {
        return;
    };
    let work = tempfile::tempdir().unwrap();
    let cloud = map_cloud(work.path(), "600");
    let out = stream(&cloud, &fixture(), &token_file(work.path()), 1);
    assert!(out.status.success());
    wait_for(&cloud, 60, "every frame fused", |s| s["frames_fused"] == 5);
    let shot = work.path().join("viewer.png");
    let res = Command::new("node")
        .arg(repo_root().join("tests/browser/viewer.cjs"))
        .arg(format!("{}/?token={TOKEN}", cloud.url()))
        .arg(&shot)
        .env("NODE_PATH", &modules)
        .output()
        .expect("run node");
    assert!(
        res.status.success(),
        "viewer.cjs: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    println!("{report}");
    assert_eq!(report["errors"], serde_json::json!([]), "page errors");
    assert!(report["voxels"].as_u64().unwrap() > 100, "{report}");
    let legend = report["legend"].as_array().unwrap();
    let names: Vec<&str> = legend.iter().filter_map(|l| l["name"].as_str()).collect();
    for class in ["floor", "wall", "chair", "table"] {
        assert!(names.contains(&class), "legend {names:?}");
    }
    assert!(legend.iter().any(|l| l["voxels"].as_u64() > Some(0)));

    // Voxels were drawn: the map area (right of the 250 px side bar) is not all background.
    let image = image::open(&shot).unwrap().to_rgb8();
    let background = [27i32, 30, 36];
    let (mut drawn, mut total) = (0usize, 0usize);
    for (x, _, p) in image.enumerate_pixels() {
        if x < 260 {
            continue;
        }
        total += 1;
        let d: i32 = (0..3)
            .map(|k| (i32::from(p[k]) - background[k]).abs())
            .sum();
        drawn += usize::from(d > 40);
    }
    let share = drawn as f64 / total as f64;
    println!("{:.1} % of the map area drawn", share * 100.0);
    assert!(
        share > 0.01,
        "only {share} of the map area differs from the background"
    );
}
