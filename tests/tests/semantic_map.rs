//! `semlink-cloud map`: the localization, segmentation and mapping threads on recorded
//! dumps — a simulated sequence with ground-truth labels (segmentation and map accuracy),
//! the TUM fixture through the tracker, resuming a saved map, refusing a bad model.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{bin, fixture, repo_root, simulate};

fn seg_model() -> PathBuf {
    repo_root().join("models/seg")
}

fn run_map(dump: &Path, out: &Path, model: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(bin("semlink-cloud"))
        .args(["map", "--json", "--dump"])
        .arg(dump)
        .arg("--out")
        .arg(out)
        .arg("--seg-model")
        .arg(model)
        // Every frame, whatever the machine's speed (recorded pace may leave frames out).
        .args(["--pace", "fast"])
        .args(extra)
        .output()
        .expect("run semlink-cloud map")
}

fn map(dump: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let res = run_map(dump, out, &seg_model(), extra);
    assert!(
        res.status.success(),
        "map failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    serde_json::from_slice(&res.stdout).expect("map JSON")
}

fn assert_map_files(out: &Path) {
    for f in [
        "map.ot",
        "map.ply",
        "map.png",
        "map.semlink",
        "trajectory.txt",
        "report.json",
    ] {
        let p = out.join(f);
        assert!(
            p.is_file() && std::fs::metadata(&p).map_or(0, |m| m.len()) > 0,
            "{f}"
        );
    }
    let ply = std::fs::read(out.join("map.ply")).expect("ply");
    assert!(ply.starts_with(b"ply\n"), "PLY header");
    let ot = std::fs::read(out.join("map.ot")).expect("ot");
    assert!(ot.starts_with(b"# Octomap OcTree file"), "OctoMap header");
    assert!(image::open(out.join("map.png")).is_ok(), "map.png decodes");
}

/// liboctomap's own reader on the written `.ot` (tests/octomap/check_ot), when built.
fn octomap_reads(ot: &Path) -> Option<serde_json::Value> {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("target"));
    let check = target.join("octomap/check_ot");
    if !check.is_file() {
        assert!(
            std::env::var_os("SEMLINK_REQUIRE_OCTOMAP").is_none(),
            "{} missing (tests/octomap/build.sh)",
            check.display()
        );
        eprintln!("SKIPPED: liboctomap check (run tests/octomap/build.sh)");
        return None;
    }
    let res = Command::new(check).arg(ot).output().expect("run check_ot");
    assert!(
        res.status.success(),
        "check_ot: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    Some(serde_json::from_slice(&res.stdout).expect("check_ot JSON"))
}

#[test]
fn simulated_sequence_is_segmented_and_mapped_against_ground_truth() {
    let work = tempfile::tempdir().expect("tempdir");
    let sim = work.path().join("sim");
    // A held-out seed: training used 100.. and 900.. (see models/seg/manifest.json).
    simulate(&sim, 24, 4242);
    let out = work.path().join("map");
    let r = map(&sim, &out, &["--poses", "groundtruth", "--codec", "jpeg"]);
    assert_map_files(&out);
    assert_eq!(r["frames"], 24);
    assert_eq!(r["mapped_frames"], 24);
    assert!(r["update_ms_median"].as_f64().expect("median") > 0.0);
    assert!(
        r["update_ms_p95"].as_f64().expect("p95") >= r["update_ms_median"].as_f64().unwrap_or(0.0)
    );
    let labels = &r["labels"];
    let miou = labels["segmentation"]["miou"].as_f64().expect("miou");
    let acc = labels["map"]["voxel_class_accuracy"]
        .as_f64()
        .expect("map accuracy");
    let coverage = labels["map"]["coverage"].as_f64().expect("coverage");
    eprintln!(
        "sim seed 4242: mIoU {miou:.3}, voxel class accuracy {acc:.3}, coverage {coverage:.3}"
    );
    assert!(miou > 0.3, "segmentation mIoU {miou}");
    assert!(acc > 0.6, "voxel class accuracy {acc}");
    assert!(coverage > 0.5, "coverage {coverage}");
    if let Some(ot) = octomap_reads(&out.join("map.ot")) {
        assert_eq!(ot["tree_type"], "ColorOcTree");
        assert!((ot["resolution"].as_f64().unwrap_or(0.0) - 0.05).abs() < 1e-9);
        assert_eq!(
            ot["occupied_leaves"], r["occupied_leaves"],
            "occupied leaves as ours"
        );
    }
}

#[test]
fn fixture_is_mapped_from_tracked_poses_and_the_map_resumes() {
    let work = tempfile::tempdir().expect("tempdir");
    let out = work.path().join("map");
    let r = map(
        &fixture(),
        &out,
        &["--poses", "track", "--resolution-m", "0.1"],
    );
    assert_map_files(&out);
    assert_eq!(r["mapped_frames"], 5);
    let traj = std::fs::read_to_string(out.join("trajectory.txt")).expect("trajectory");
    assert_eq!(traj.lines().filter(|l| !l.starts_with('#')).count(), 5);
    assert!(r["trajectory_error"]["ate_rmse_m"].as_f64().expect("ATE") < 0.05);
    let leaves = r["occupied_leaves"].as_u64().expect("leaves");
    assert!(leaves > 100, "{leaves} occupied leaves");

    // The saved map continues: the same frames again only confirm what is there.
    let again = work.path().join("again");
    let saved = out.join("map.semlink");
    let saved = saved.to_str().expect("utf-8 path");
    let resumed = map(
        &fixture(),
        &again,
        &[
            "--poses",
            "track",
            "--resolution-m",
            "0.1",
            "--resume",
            saved,
        ],
    );
    let after = resumed["occupied_leaves"].as_u64().expect("leaves");
    assert!(
        after >= leaves * 9 / 10 && after <= leaves * 11 / 10,
        "{leaves} then {after}"
    );
}

#[test]
fn a_model_whose_weights_differ_from_its_manifest_is_refused() {
    let work = tempfile::tempdir().expect("tempdir");
    let model = work.path().join("model");
    std::fs::create_dir_all(&model).expect("dir");
    for entry in std::fs::read_dir(seg_model()).expect("models/seg") {
        let p = entry.expect("entry").path();
        std::fs::copy(&p, model.join(p.file_name().expect("name"))).expect("copy");
    }
    let weights = model.join("weights.safetensors");
    let mut bytes = std::fs::read(&weights).expect("weights");
    let last = bytes.len() - 1;
    bytes[last] ^= 0x55;
    std::fs::write(&weights, bytes).expect("write");
    let res = run_map(&fixture(), &work.path().join("out"), &model, &[]);
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("do not match the manifest"), "{err}");

    let res = run_map(
        &fixture(),
        &work.path().join("out"),
        &work.path().join("nowhere"),
        &[],
    );
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(
        err.contains("manifest.json") && err.contains("--seg-model"),
        "{err}"
    );
}
