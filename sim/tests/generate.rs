//! End-to-end: generated sequences open with `semlink_rgbd::tum::TumDump`, carry
//! labels and classes, agree with their own ground truth, and are deterministic.

// Helpers outside `#[test]` functions unwrap too: a failure is the test's failure.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use semlink_rgbd::tum::{PoseStamped, TumDump};
use semlink_sim::labels::ClassCounts;
use semlink_sim::prelude::*;

fn tiny(seed: u64, w: u32, h: u32, frames: u64) -> SequenceConfig {
    SequenceConfig {
        shake_mrad_s: 0,
        width: w,
        height: h,
        frames,
        seed,
    }
}

fn generate(dir: &Path, cfg: &SequenceConfig) -> SequenceSummary {
    generate_sequence(dir, cfg, false, |_| {}).unwrap()
}

#[test]
fn tiny_sequence_opens_as_a_tum_dump_with_labels() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("seq");
    let summary = generate(&dir, &tiny(11, 160, 120, 8));
    assert_eq!(summary.frames, 8);
    let share: f64 = summary.class_pixel_share.values().sum();
    assert!((share - 1.0).abs() < 1e-9, "{share}");

    let dump = TumDump::open(&dir).unwrap();
    assert_eq!(dump.len(), 8);
    let stamps: Vec<u64> = (0..8).map(stamp_ns).collect();
    let pairs = dump.associated_stamps();
    assert_eq!(pairs, stamps.iter().map(|&s| (s, s)).collect::<Vec<_>>());
    assert_eq!(stamps[1] - stamps[0], 33_333_000);
    assert_eq!(stamps[3] - stamps[0], 100_000_000);
    let k = dump.intrinsics().unwrap();
    assert_eq!(
        (k.fx, k.fy, k.cx, k.cy, k.depth_scale),
        (131.25, 131.25, 79.5, 59.5, 5000.0)
    );
    let gt = dump.groundtruth().unwrap();
    assert_eq!(gt.iter().map(|p| p.stamp_ns).collect::<Vec<_>>(), stamps);

    let classes = read_classes(&dir.join("classes.txt")).unwrap();
    let names: Vec<&str> = classes.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        ["floor", "wall", "chair", "table", "monitor", "person", "clutter"]
    );
    let labels = read_label_index(&dir).unwrap();
    assert_eq!(
        labels.iter().map(|e| e.stamp_ns).collect::<Vec<_>>(),
        stamps
    );
    let mut counts = ClassCounts::default();
    for (i, entry) in labels.iter().enumerate() {
        let img = read_label_png(&dir.join(&entry.file)).unwrap();
        assert_eq!(img.dimensions(), (160, 120));
        assert!(img
            .pixels()
            .all(|p| usize::from(p.0[0]) < classes.len() || p.0[0] == UNLABELLED));
        counts.add(&ClassCounts::of(img.as_raw()));
        let frame = dump.load(i).unwrap();
        let valid = frame.depth.pixels().filter(|p| p.0[0] > 0).count();
        assert!(
            valid > 160 * 120 / 2,
            "frame {i}: only {valid} depth readings"
        );
    }
    assert_eq!(counts, summary.counts);
}

#[test]
fn a_lap_of_the_showcase_scene_sees_every_class() {
    let sim = Simulator::new(160, 120, 7).unwrap();
    let lap = sim.scene.path.lap_seconds();
    let mut counts = ClassCounts::default();
    for k in 0..16 {
        let (frame, _) = sim.frame_at(stamp_ns(k), lap * k as f64 / 16.0);
        counts.add(&ClassCounts::of(frame.labels.as_raw()));
    }
    for (class, n) in SimClass::ALL.iter().zip(counts.per_class) {
        assert!(n > 0, "no {} pixel in a lap: {counts:?}", class.name());
    }
}

fn isometry(p: &PoseStamped) -> Isometry3<f64> {
    let [x, y, z, w] = p.quaternion_xyzw;
    Isometry3::from_parts(
        Translation3::from(Vector3::from(p.translation)),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    )
}

/// Share of the valid depth pixels of frame `i` that, moved to world by the pose
/// of `i` and into frame `j` by the pose of `j`, land on a reading of `j` at the
/// same depth; and how many were compared.
fn reprojection_agreement(
    dump: &TumDump,
    i: usize,
    j: usize,
    world_from: &[Isometry3<f64>],
) -> (f64, usize) {
    let k = dump.intrinsics().unwrap();
    let (a, b) = (dump.load(i).unwrap(), dump.load(j).unwrap());
    let j_from_i = world_from[j].inverse() * world_from[i];
    let (mut agree, mut compared) = (0usize, 0usize);
    for (u, v, d) in a.depth.enumerate_pixels() {
        if d.0[0] == 0 || u % 2 == 1 || v % 2 == 1 {
            continue;
        }
        let z = f64::from(d.0[0]) / k.depth_scale;
        let p_i = nalgebra::Point3::new(
            (f64::from(u) - k.cx) * z / k.fx,
            (f64::from(v) - k.cy) * z / k.fy,
            z,
        );
        let p_j = j_from_i * p_i;
        if p_j.z < 0.5 {
            continue;
        }
        let (uj, vj) = (k.fx * p_j.x / p_j.z + k.cx, k.fy * p_j.y / p_j.z + k.cy);
        let (uj, vj) = (uj.round(), vj.round());
        if uj < 0.0 || vj < 0.0 || uj >= f64::from(b.width()) || vj >= f64::from(b.height()) {
            continue;
        }
        let dj = b.depth.get_pixel(uj as u32, vj as u32).0[0];
        if dj == 0 {
            continue;
        }
        compared += 1;
        let zj = f64::from(dj) / k.depth_scale;
        // Noise and quantisation of both readings, plus a pixel's worth of slope.
        let tol = 0.02 + 8e-3 * p_j.z * p_j.z;
        if (zj - p_j.z).abs() < tol {
            agree += 1;
        }
    }
    (agree as f64 / compared.max(1) as f64, compared)
}

#[test]
fn ground_truth_poses_intrinsics_and_depth_agree() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("seq");
    generate(&dir, &tiny(3, 96, 72, 40));
    let dump = TumDump::open(&dir).unwrap();
    let poses: Vec<Isometry3<f64>> = dump.groundtruth().unwrap().iter().map(isometry).collect();
    let moved = (poses[39].translation.vector - poses[0].translation.vector).norm();
    let turned = poses[39].rotation.angle_to(&poses[0].rotation).to_degrees();
    assert!(
        moved > 0.2 || turned > 10.0,
        "camera hardly moved: {moved} m, {turned}°"
    );
    for (i, j) in [(0, 39), (39, 0), (10, 25)] {
        let (share, n) = reprojection_agreement(&dump, i, j, &poses);
        assert!(n > 300, "{i}->{j}: only {n} pixels compared");
        assert!(share > 0.9, "{i}->{j}: {share} of {n} agree");
    }
    // The same check with camera-from-world read as camera-to-world fails.
    let wrong: Vec<Isometry3<f64>> = poses.iter().map(|p| p.inverse()).collect();
    let (share, _) = reprojection_agreement(&dump, 0, 39, &wrong);
    assert!(share < 0.7, "inverted poses agree too: {share}");
}

fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn same_seed_same_bytes_other_seed_other_room() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        tmp.path().join("a"),
        tmp.path().join("b"),
        tmp.path().join("c"),
    );
    generate(&a, &tiny(5, 64, 48, 4));
    generate(&b, &tiny(5, 64, 48, 4));
    generate(&c, &tiny(6, 64, 48, 4));
    let (fa, fb, fc) = (files(&a), files(&b), files(&c));
    assert_eq!(fa.len(), 7 + 4 * 3, "{:?}", fa.keys().collect::<Vec<_>>());
    assert!(fa == fb, "same seed wrote different bytes");
    assert_ne!(
        fa[Path::new("groundtruth.txt")],
        fc[Path::new("groundtruth.txt")]
    );
}

#[test]
fn non_empty_output_is_refused_unless_forced() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("keep.txt"), "x").unwrap();
    let cfg = tiny(1, 32, 24, 1);
    let err = generate_sequence(tmp.path(), &cfg, false, |_| {}).unwrap_err();
    assert!(matches!(err, SimError::NotEmpty { .. }));
    assert!(
        err.to_string().contains(&tmp.path().display().to_string()),
        "{err}"
    );
    generate_sequence(tmp.path(), &cfg, true, |_| {}).unwrap();
    assert_eq!(TumDump::open(tmp.path()).unwrap().len(), 1);
}

#[test]
fn a_set_has_one_room_per_sequence() {
    let tmp = tempfile::tempdir().unwrap();
    let mut done = 0;
    let set = generate_set(tmp.path(), 2, &tiny(9, 32, 24, 2), false, |n| done = n).unwrap();
    assert_eq!((set.frames, done, set.sequences.len()), (4, 4, 2));
    let objects =
        |k: &str| std::fs::read_to_string(tmp.path().join(k).join("objects.txt")).unwrap();
    assert_ne!(objects("seq-000"), objects("seq-001"));
    assert_eq!(TumDump::open(tmp.path().join("seq-001")).unwrap().len(), 2);
}
