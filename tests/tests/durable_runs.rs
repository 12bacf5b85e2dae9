//! Acknowledged means on disk: a run that ends (idle longer than `--run-idle-s`)
//! or a cloud killed with SIGKILL and restarted on the same `--out` resumes the run
//! from disk. The dump is appended to, never truncated; the last stored sequence
//! comes from disk, so the edge skips what is held; every acknowledged frame ends up
//! in the dump and in the trajectory.

#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::{acked, fixture, map_cloud_with, stream, token_file, Cloud, TOKEN};
use nalgebra::Isometry3;
use semlink_cloud::localize::read_tum;
use semlink_cloud::octree::{SemanticOctree, VoxelKey};
use semlink_rgbd::tum::TumDump;

/// The fixture's first `n` frames, as a dump of its own.
fn first_frames(dir: &Path, n: usize) -> std::path::PathBuf {
    let out = dir.join(format!("first-{n}"));
    let src = fixture();
    for sub in ["rgb", "depth"] {
        std::fs::create_dir_all(out.join(sub)).unwrap();
        for e in std::fs::read_dir(src.join(sub)).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), out.join(sub).join(e.file_name())).unwrap();
        }
    }
    for list in ["rgb.txt", "depth.txt"] {
        let text = std::fs::read_to_string(src.join(list)).unwrap();
        let (comments, entries): (Vec<&str>, Vec<&str>) =
            text.lines().partition(|l| l.starts_with('#'));
        let kept: Vec<&str> = comments
            .into_iter()
            .chain(entries.into_iter().take(n))
            .collect();
        std::fs::write(out.join(list), kept.join("\n") + "\n").unwrap();
    }
    for f in std::fs::read_dir(&src).unwrap() {
        let f = f.unwrap();
        let name = f.file_name();
        if f.path().is_file() && name != "rgb.txt" && name != "depth.txt" {
            std::fs::copy(f.path(), out.join(name)).unwrap();
        }
    }
    out
}

fn poses(run_dir: &Path) -> usize {
    std::fs::read_to_string(run_dir.join("trajectory.txt"))
        .unwrap_or_default()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .count()
}

fn wait(what: &str, done: impl Fn() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while !done() {
        assert!(Instant::now() < deadline, "waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn finished(cloud: &Cloud) -> bool {
    finished_run(cloud, 1)
}

fn finished_run(cloud: &Cloud, run: u64) -> bool {
    cloud
        .http_get(&format!("/runs/robot/{run}?token={TOKEN}"))
        .is_some_and(|s| s.contains("\"state\":\"finished\""))
}

#[test]
fn a_run_resumed_after_its_idle_end_keeps_every_frame() {
    let work = tempfile::tempdir().unwrap();
    let token = token_file(work.path());
    let cloud = Cloud::start_with(work.path(), &["--localize", "--run-idle-s", "1"]);
    let run_dir = cloud.out.join("robot/run-1");
    assert_eq!(
        acked(&stream(&cloud, &first_frames(work.path(), 3), &token, 1)),
        3
    );
    wait("the run to end", || finished(&cloud));
    wait("its trajectory", || poses(&run_dir) == 3);

    // The outage is over: the edge streams the whole dump again, same run.
    let out = stream(&cloud, &fixture(), &token, 1);
    assert_eq!(acked(&out), 5, "{}", String::from_utf8_lossy(&out.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // The three held frames are not sent again (the edge counts them as duplicates).
    assert_eq!(summary["frames_sent"], 2, "{summary}");
    assert_eq!(summary["frames_duplicate"], 3, "{summary}");
    assert_eq!(
        TumDump::open(&run_dir).unwrap().len(),
        5,
        "appended, not truncated"
    );
    wait("the resumed run to end and its trajectory", || {
        poses(&run_dir) == 5
    });
}

#[test]
fn a_cloud_killed_mid_run_resumes_the_run_from_disk() {
    let work = tempfile::tempdir().unwrap();
    let token = token_file(work.path());
    let mut cloud = Cloud::start_with(work.path(), &["--localize"]);
    let run_dir = cloud.out.join("robot/run-1");
    assert_eq!(
        acked(&stream(&cloud, &first_frames(work.path(), 3), &token, 1)),
        3
    );
    cloud.kill();
    let cloud = Cloud::start_with(work.path(), &["--localize", "--run-idle-s", "1"]);
    let out = stream(&cloud, &fixture(), &token, 1);
    assert_eq!(acked(&out), 5, "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(
        TumDump::open(&run_dir).unwrap().len(),
        5,
        "appended, not truncated"
    );
    let sequences = std::fs::read_to_string(run_dir.join("sequences.txt")).unwrap();
    assert_eq!(
        sequences.lines().collect::<Vec<_>>(),
        ["1", "2", "3", "4", "5"]
    );
    wait("every stored frame in the trajectory", || {
        finished(&cloud) && poses(&run_dir) == 5
    });
}

/// The map's occupied leaves.
fn occupied(path: &Path) -> std::collections::HashSet<(VoxelKey, u8)> {
    SemanticOctree::load(path)
        .unwrap()
        .occupied_leaves()
        .map(|v| (v.key, v.depth))
        .collect()
}

fn trajectory(run_dir: &Path) -> Vec<(u64, Isometry3<f64>)> {
    read_tum(&run_dir.join("trajectory.txt"))
        .unwrap()
        .into_iter()
        .map(|p| (p.stamp_ns, p.world_from_camera))
        .collect()
}

#[test]
fn a_cloud_killed_mid_run_continues_the_runs_world_frame_and_map() {
    let work = tempfile::tempdir().unwrap();
    let token = token_file(work.path());
    // Killed while the run is live (its worker would stay for the default idle).
    let mut cloud = map_cloud_with(work.path(), &[]);
    let run_dir = cloud.out.join("robot/run-1");
    let snapshot = run_dir.join("map.semlink");
    assert_eq!(
        acked(&stream(&cloud, &first_frames(work.path(), 3), &token, 1)),
        3
    );
    let fused = |cloud: &Cloud, run: u64| {
        cloud
            .http_get(&format!("/runs/robot/{run}?token={TOKEN}"))
            .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
            .and_then(|s| s["frames_fused"].as_u64())
            .unwrap_or(0)
    };
    wait("the three frames in the map", || fused(&cloud, 1) == 3);
    // A snapshot written after the third frame was fused holds all three.
    let all_fused = std::time::SystemTime::now();
    wait("a snapshot of the three frames", || {
        std::fs::metadata(&snapshot)
            .and_then(|m| m.modified())
            .is_ok_and(|t| t > all_fused)
    });
    let before_kill = occupied(&snapshot);
    assert!(!before_kill.is_empty());
    cloud.kill();

    let cloud = map_cloud_with(work.path(), &["--run-idle-s", "1"]);
    assert_eq!(acked(&stream(&cloud, &fixture(), &token, 1)), 5);
    // The same frames as one uninterrupted run: what the resumed run should match.
    assert_eq!(acked(&stream(&cloud, &fixture(), &token, 2)), 5);
    let reference_dir = cloud.out.join("robot/run-2");
    wait("both runs finished, their maps written", || {
        finished_run(&cloud, 1)
            && finished_run(&cloud, 2)
            && run_dir.join("map.ply").is_file()
            && reference_dir.join("map.ply").is_file()
    });

    // The frames after the restart are placed in the run's world frame (frame 1's),
    // not in one starting at the first of them (frame 4 is 8 degrees from frame 1).
    let (resumed, reference) = (trajectory(&run_dir), trajectory(&reference_dir));
    assert_eq!(resumed.len(), 5, "{resumed:?}");
    assert_eq!(reference.len(), 5, "{reference:?}");
    let truth = read_tum(&fixture().join("groundtruth.txt")).unwrap();
    let truth_at = |stamp: u64| {
        truth
            .iter()
            .min_by_key(|p| p.stamp_ns.abs_diff(stamp))
            .map(|p| p.world_from_camera)
            .unwrap()
    };
    // The trajectory's world is its first camera's frame.
    let first = truth_at(resumed[0].0);
    for (stamp, pose) in resumed.iter().skip(3) {
        let d = pose.inverse() * (first.inverse() * truth_at(*stamp));
        let (deg, cm) = (
            d.rotation.angle().to_degrees(),
            d.translation.vector.norm() * 100.0,
        );
        assert!(
            deg < 2.0 && cm < 3.0,
            "frame {stamp}: {deg:.2} deg, {cm:.2} cm from the ground truth"
        );
    }
    // The map continues its snapshot, and ends up as the uninterrupted run's.
    // The frames after it free some of its voxels, as they do in the
    // uninterrupted run (said beside, for a failure's reader).
    let after = occupied(&run_dir.join("map.semlink"));
    let uninterrupted = occupied(&reference_dir.join("map.semlink"));
    let kept_of = |map: &std::collections::HashSet<(VoxelKey, u8)>| {
        before_kill.intersection(map).count() as f64 / before_kill.len() as f64
    };
    let kept = kept_of(&after);
    assert!(
        kept > 0.9,
        "{kept:.3} of the snapshot's voxels kept ({:.3} in the uninterrupted run)",
        kept_of(&uninterrupted)
    );
    let common = after.intersection(&uninterrupted).count() as f64;
    let jaccard = common / after.union(&uninterrupted).count() as f64;
    assert!(
        jaccard > 0.8,
        "resumed vs uninterrupted map: Jaccard {jaccard:.3}"
    );
}
