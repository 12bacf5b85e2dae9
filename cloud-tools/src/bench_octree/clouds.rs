//! The benchmark's input: depth frames of a TUM-layout dump back-projected
//! with the dump's intrinsics ([`Camera::backproject`]) and put in the world
//! by the ground-truth pose nearest in time (within 20 ms, as trajectory
//! evaluation pairs them), plus the file the C++ side reads them from.

use std::io::Write;
use std::path::{Path, PathBuf};

use nalgebra::Point3;
use rayon::prelude::*;

use semlink_rgbd::tum::{load_depth, TumDump};

use semlink_cloud::localize::camera::Camera;
use semlink_cloud::localize::evaluate::{associate, DEFAULT_MAX_DIFF_NS};
use semlink_cloud::localize::trajectory::StampedPose;
use semlink_cloud::{CloudError, CloudResult};

/// One depth frame in the world frame.
#[derive(Debug, Clone)]
pub struct Scan {
    pub origin: Point3<f32>,
    pub points: Vec<Point3<f32>>,
}

/// The dump to read: the one given, else `tum_fr1_rpy_head` from the shared
/// data (`$SEMLINK_DATA` or `../shared/data`), else the committed 5-frame fixture.
pub fn resolve_dump(given: Option<&Path>) -> CloudResult<PathBuf> {
    if let Some(d) = given {
        return Ok(d.to_path_buf());
    }
    let data = std::env::var_os("SEMLINK_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("../shared/data"));
    let shared = data.join("tum_fr1_rpy_head");
    if shared.is_dir() {
        return Ok(shared);
    }
    let candidates = [
        PathBuf::from("tests/fixtures/tum_fr1_rpy_5"),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/tum_fr1_rpy_5"),
    ];
    let fixture = candidates.into_iter().find(|p| p.is_dir()).ok_or_else(|| {
        CloudError::Unsupported(format!(
            "{} not found and no tests/fixtures/tum_fr1_rpy_5 here: pass --dump DIR",
            shared.display()
        ))
    })?;
    tracing::warn!(
        "{} not found: benchmarking the 5-frame fixture {} instead",
        shared.display(),
        fixture.display()
    );
    Ok(fixture)
}

/// Up to `frames` scans, every `stride`-th pixel in each direction.
pub fn scans_from_dump(dir: &Path, frames: usize, stride: usize) -> CloudResult<Vec<Scan>> {
    let err = |e: semlink_rgbd::RgbdError| CloudError::Internal(e.to_string());
    let dump = TumDump::open(dir).map_err(err)?;
    let intrinsics = dump.intrinsics().cloned().ok_or_else(|| {
        CloudError::Unsupported(format!(
            "{}: no camera.txt / known intrinsics",
            dir.display()
        ))
    })?;
    let gt: Vec<StampedPose> = dump
        .groundtruth()
        .ok_or_else(|| {
            CloudError::Unsupported(format!(
                "{}: no groundtruth.txt for the poses",
                dir.display()
            ))
        })?
        .iter()
        .map(StampedPose::from)
        .collect();
    let depth_entries = dump.depth_entries();
    let frames_at: Vec<StampedPose> = dump
        .associations()
        .iter()
        .map(|a| StampedPose {
            stamp_ns: depth_entries[a.depth].stamp_ns,
            world_from_camera: nalgebra::Isometry3::identity(),
        })
        .collect();
    // (frame index, ground-truth index) pairs, in frame order.
    let mut pairs = associate(&gt, &frames_at, DEFAULT_MAX_DIFF_NS);
    pairs.sort_by_key(|&(_, f)| f);
    if pairs.len() < frames_at.len() {
        tracing::warn!(
            "{} of {} frames have no ground-truth pose within 20 ms: skipped",
            frames_at.len() - pairs.len(),
            frames_at.len()
        );
    }
    pairs.truncate(frames);
    let stride = stride.max(1);
    pairs
        .par_iter()
        .map(|&(g, f)| {
            let entry = &depth_entries[dump.associations()[f].depth];
            let depth = load_depth(&dir.join(&entry.file)).map_err(err)?;
            let cam = Camera::new(&intrinsics, depth.width(), depth.height());
            let world_from_camera = gt[g].world_from_camera;
            let mut points = Vec::new();
            for v in (0..depth.height()).step_by(stride) {
                for u in (0..depth.width()).step_by(stride) {
                    let raw = depth.get_pixel(u, v)[0];
                    if let Some(p) = cam.backproject(f64::from(u), f64::from(v), raw) {
                        points.push((world_from_camera * p).cast::<f32>());
                    }
                }
            }
            Ok(Scan {
                origin: Point3::from(world_from_camera.translation.vector).cast::<f32>(),
                points,
            })
        })
        .collect()
}

/// The scans for `tests/octomap/bench_insert`: magic `SLCLOUD1`, `u32` scan
/// count, per scan `f32` origin, `u32` point count, `f32` x y z per point.
pub fn write_cloud_file(path: &Path, scans: &[Scan]) -> CloudResult<()> {
    let io = |e: std::io::Error| CloudError::Internal(format!("{}: {e}", path.display()));
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    let mut b = Vec::new();
    b.extend_from_slice(b"SLCLOUD1");
    b.extend_from_slice(&(scans.len() as u32).to_le_bytes());
    for s in scans {
        for c in [s.origin.x, s.origin.y, s.origin.z] {
            b.extend_from_slice(&c.to_le_bytes());
        }
        b.extend_from_slice(&(s.points.len() as u32).to_le_bytes());
        for p in &s.points {
            for c in [p.x, p.y, p.z] {
                b.extend_from_slice(&c.to_le_bytes());
            }
        }
        w.write_all(&b).map_err(io)?;
        b.clear();
    }
    w.flush().map_err(io)
}
