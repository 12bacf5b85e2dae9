//! Camera trajectories as TUM files (`timestamp tx ty tz qx qy qz qw`,
//! camera-to-world), the format TUM's tools and `evo` read.

use std::io::Write;
use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use semlink_rgbd::stamp::format_seconds;
use semlink_rgbd::tum::{read_groundtruth, PoseStamped};

use crate::{CloudError, CloudResult};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedPose {
    pub stamp_ns: u64,
    pub world_from_camera: Isometry3<f64>,
}

impl From<&PoseStamped> for StampedPose {
    fn from(p: &PoseStamped) -> Self {
        let [qx, qy, qz, qw] = p.quaternion_xyzw;
        let [x, y, z] = p.translation;
        Self {
            stamp_ns: p.stamp_ns,
            world_from_camera: Isometry3::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz)),
            ),
        }
    }
}

pub fn read_tum(path: &Path) -> CloudResult<Vec<StampedPose>> {
    let poses = read_groundtruth(path).map_err(|e| CloudError::Internal(e.to_string()))?;
    Ok(poses.iter().map(StampedPose::from).collect())
}

pub fn format_line(p: &StampedPose) -> String {
    let t = p.world_from_camera.translation.vector;
    let q = p.world_from_camera.rotation.quaternion();
    format!(
        "{} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6}\n",
        format_seconds(p.stamp_ns),
        t.x,
        t.y,
        t.z,
        q.i,
        q.j,
        q.k,
        q.w
    )
}

pub fn write_tum(path: &Path, poses: &[StampedPose], comment: &str) -> CloudResult<()> {
    let io = |e: std::io::Error| CloudError::Internal(format!("{}: {e}", path.display()));
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    writeln!(f, "# {comment}").map_err(io)?;
    writeln!(f, "# timestamp tx ty tz qx qy qz qw (camera to world)").map_err(io)?;
    for p in poses {
        f.write_all(format_line(p).as_bytes()).map_err(io)?;
    }
    f.flush().map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_through_a_tum_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("traj.txt");
        let poses: Vec<StampedPose> = (0..5)
            .map(|i| StampedPose {
                stamp_ns: 1_305_031_102_175_304_000 + i * 33_333_000,
                world_from_camera: Isometry3::new(
                    nalgebra::Vector3::new(0.1 * i as f64, -0.2, 1.5),
                    nalgebra::Vector3::new(0.01 * i as f64, 0.3, -0.1),
                ),
            })
            .collect();
        write_tum(&path, &poses, "test").expect("write");
        let back = read_tum(&path).expect("read");
        assert_eq!(back.len(), 5);
        for (a, b) in poses.iter().zip(&back) {
            assert_eq!(a.stamp_ns, b.stamp_ns);
            assert!(
                (a.world_from_camera.translation.vector - b.world_from_camera.translation.vector)
                    .norm()
                    < 1e-6
            );
            assert!(
                a.world_from_camera
                    .rotation
                    .angle_to(&b.world_from_camera.rotation)
                    < 1e-5
            );
        }
    }
}
