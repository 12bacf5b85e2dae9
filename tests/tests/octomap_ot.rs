//! Our `.ot` files through liboctomap: a semantic map written by
//! `SemanticOctree::write_color_ot` is read by `tests/octomap/check_ot`
//! (`AbstractOcTree::read`, which must give a `ColorOcTree`), and its
//! resolution, node / leaf / occupied-leaf counts and the colour and
//! occupancy at query points must be ours. `scripts/test` builds check_ot
//! with `tests/octomap/build.sh` and sets `SEMLINK_REQUIRE_OCTOMAP=1`, under
//! which a missing tool fails the test instead of skipping it.

use std::path::PathBuf;
use std::process::Command;

use nalgebra::Point3;
use semlink_cloud::octree::{InsertConfig, LabelledScan, SemanticMapConfig, SemanticOctree};

/// `tests/octomap/build.sh`'s output: `$SEMLINK_OCTOMAP_BIN`, else `octomap/`
/// in this test's cargo target dir (the script's default).
fn check_ot() -> Option<PathBuf> {
    let dir = std::env::var_os("SEMLINK_OCTOMAP_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            let exe = std::env::current_exe().expect("test exe path");
            // target/<profile>/deps/<test>
            let target = exe.ancestors().nth(3).expect("target dir");
            target.join("octomap")
        });
    let path = dir.join("check_ot");
    if path.is_file() {
        return Some(path);
    }
    assert!(
        std::env::var_os("SEMLINK_REQUIRE_OCTOMAP").is_none_or(|v| v != "1"),
        "SEMLINK_REQUIRE_OCTOMAP=1 but {} is missing: run tests/octomap/build.sh",
        path.display()
    );
    eprintln!(
        "SKIPPED: {} not built (needs liboctomap-dev and g++: run tests/octomap/build.sh)",
        path.display()
    );
    None
}

/// A wall of class 2 and a floor of class 5 under a confused segmenter.
fn scan(n_classes: usize, origin: Point3<f64>) -> LabelledScan {
    let mut s = LabelledScan {
        origin_in_world: origin,
        ..LabelledScan::default()
    };
    for i in 0..50 {
        for j in 0..40 {
            let (x, t) = (i as f32 * 0.04 - 1.0, j as f32 * 0.04);
            for (p, class) in [
                (Point3::new(x, t - 0.8, 2.5), 2),
                (Point3::new(x, 1.0, t + 0.5), 5),
            ] {
                s.points_in_world.push(p);
                let mut probs = vec![0.4 / (n_classes - 1) as f32; n_classes];
                probs[class] = 0.6;
                s.class_probs.extend(probs);
            }
        }
    }
    s
}

#[test]
fn liboctomap_reads_our_color_octree() {
    let Some(tool) = check_ot() else { return };
    let mut map = SemanticOctree::new(SemanticMapConfig::new(0.05, 8)).expect("map");
    for k in 0..3 {
        let origin = Point3::new(0.05 * f64::from(k), 0.0, 0.1 * f64::from(k));
        map.insert_scan(&scan(8, origin), &InsertConfig::default())
            .expect("insert");
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("map.ot");
    map.write_color_ot(&path).expect("write .ot");

    // Query a few labelled occupied cells, a free one and unknown space.
    let mut queries: Vec<Point3<f64>> = map
        .occupied_leaves()
        .filter(|v| v.class.is_some())
        .step_by(97)
        .take(6)
        .map(|v| v.center)
        .collect();
    assert!(queries.len() >= 4, "too few labelled cells");
    let free = map
        .leaves()
        .find(|v| !v.occupied)
        .expect("a free cell")
        .center;
    queries.push(free);
    queries.push(Point3::new(0.0, -5.0, -5.0));
    let mut cmd = Command::new(&tool);
    cmd.arg(&path);
    for q in &queries {
        cmd.args([q.x, q.y, q.z].map(|c| format!("{c:.6}")));
    }
    let out = cmd.output().expect("run check_ot");
    assert!(
        out.status.success(),
        "check_ot failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("check_ot JSON");
    assert_eq!(v["tree_type"], "ColorOcTree");
    assert!((v["resolution"].as_f64().expect("resolution") - 0.05).abs() < 1e-9);
    assert_eq!(v["nodes"].as_u64(), Some(map.tree().num_nodes() as u64));
    assert_eq!(v["leaves"].as_u64(), Some(map.tree().num_leaves() as u64));
    assert_eq!(
        v["occupied_leaves"].as_u64(),
        Some(map.occupied_leaves().count() as u64)
    );
    let results = v["queries"].as_array().expect("queries");
    assert_eq!(results.len(), queries.len());
    for (q, r) in queries.iter().zip(results) {
        match map.query(q) {
            None => assert_eq!(r["found"], false, "{q:?}: {r}"),
            Some(ours) => {
                assert_eq!(r["found"], true, "{q:?}: {r}");
                assert_eq!(r["occupied"].as_bool(), Some(ours.occupied), "{q:?}: {r}");
                let lo = r["log_odds"].as_f64().expect("log_odds");
                assert!((lo - f64::from(ours.log_odds)).abs() < 1e-6, "{q:?}: {r}");
                let color: Vec<u64> = r["color"]
                    .as_array()
                    .expect("color")
                    .iter()
                    .filter_map(serde_json::Value::as_u64)
                    .collect();
                let want = ours.color.unwrap_or([255, 255, 255]).map(u64::from);
                assert_eq!(color, want, "{q:?}: {r}");
            }
        }
    }
}
