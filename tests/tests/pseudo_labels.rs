//! `semlink-cloud pseudo-label` on a simulated sequence, whose true labels say how often
//! the geometric floor / wall / table labels are right, and its refusals.

mod common;

use std::path::Path;
use std::process::Command;

use common::{bin, simulate};

fn pseudo_label(dump: &Path, out: &Path) -> std::process::Output {
    Command::new(bin("semlink-cloud"))
        .args(["pseudo-label", "--json", "--registered", "--dump"])
        .arg(dump)
        .arg("--out")
        .arg(out)
        .output()
        .expect("run semlink-cloud pseudo-label")
}

#[test]
fn pseudo_labels_agree_with_the_simulator() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (dump, out) = (tmp.path().join("sim"), tmp.path().join("pseudo"));
    simulate(&dump, 40, 2003);
    let res = pseudo_label(&dump, &out);
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&res.stdout).expect("JSON");
    assert_eq!(report["frames"], 40);
    let up = report["scene"]["up"].as_array().expect("up");
    assert!(
        up[2].as_f64().unwrap_or(0.0) > 0.99,
        "sim world is z up: {up:?}"
    );
    let floor = report["scene"]["floor_height"]
        .as_f64()
        .expect("floor found");
    assert!(floor.abs() < 0.03, "floor at {floor}");
    for a in report["agreement"].as_array().expect("agreement") {
        let (class, precision) = (&a["class"], a["precision"].as_f64().unwrap_or(0.0));
        let coverage = a["coverage"].as_f64().unwrap_or(0.0);
        // A class the fit did not find labels nothing (precision 0 of 0 pixels).
        if coverage > 0.0 {
            assert!(precision > 0.9, "{class}: precision {precision}");
        }
        if class == "floor" {
            assert!(coverage > 0.1, "floor coverage {coverage}");
        }
    }
    // A labelled dump that train-seg reads: labels, classes, depth, poses.
    for f in [
        "label.txt",
        "classes.txt",
        "rgb.txt",
        "depth.txt",
        "groundtruth.txt",
        "preview.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    // The output is not overwritten without --force.
    let again = pseudo_label(&dump, &out);
    assert!(!again.status.success());
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("not empty"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
}

#[test]
fn a_dump_without_poses_is_refused_by_name() {
    let tmp = tempfile::tempdir().expect("tmp");
    let dump = tmp.path().join("sim");
    simulate(&dump, 2, 5);
    std::fs::remove_file(dump.join("groundtruth.txt")).expect("rm");
    let res = pseudo_label(&dump, &tmp.path().join("out"));
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("groundtruth.txt"), "{err}");
}
