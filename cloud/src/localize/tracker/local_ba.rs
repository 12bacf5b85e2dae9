//! Local bundle adjustment, ORB-SLAM's local mapping role: after each new
//! keyframe, the newest keyframes and every map point they see are optimized
//! together (RGB-D reprojection as a rectified stereo measurement, Huber
//! kernel), with the other keyframes that see those points held fixed. It runs
//! on its own thread from a [`BaJob`] snapshot; the tracker takes the
//! [`BaResult`] at its next frame.

use std::collections::HashMap;

use apex_solver::core::loss_functions::HuberLoss;
use apex_solver::core::problem::Problem;
use apex_solver::factors::visual::stereo::{StereoCalibration, StereoFactor};
use apex_solver::manifold::ManifoldType;
use apex_solver::optimizer::levenberg_marquardt::{LevenbergMarquardt, LevenbergMarquardtConfig};
use apex_solver::JacobianMode;
use nalgebra::{DVector, Isometry3, Point3, Vector3};

use crate::localize::camera::Pinhole;
use crate::localize::graph;

/// Keyframes optimized per job (ORB-SLAM optimizes the covisible ones; the
/// newest are the ones a sequential camera shares points with).
pub const WINDOW_KEYFRAMES: usize = 6;
/// χ² at 95 % for 3 degrees of freedom: observations beyond it after the
/// solve are dropped from their points.
const CHI2_STEREO: f64 = 7.815;

/// One keypoint seeing one map point: undistorted `(u, v)` and the virtual
/// right coordinate from its depth.
#[derive(Debug, Clone, Copy)]
pub struct BaObservation {
    pub keyframe: usize,
    pub keypoint: usize,
    pub point: usize,
    pub measurement: Vector3<f64>,
    pub level: u8,
}

/// A snapshot of the window, as the tracker holds it when the keyframe is made.
#[derive(Debug, Clone)]
pub struct BaJob {
    pub camera: Pinhole,
    /// `(keyframe id, world from camera, fixed)`.
    pub keyframes: Vec<(usize, Isometry3<f64>, bool)>,
    /// `(point id, world position)`.
    pub points: Vec<(usize, Point3<f64>)>,
    pub observations: Vec<BaObservation>,
    /// The newest keyframe of the job: keyframes made after it move with it.
    pub newest: usize,
}

#[derive(Debug, Clone)]
pub struct BaResult {
    /// The optimized (not fixed) keyframes: `(id, world from camera)`.
    pub keyframes: Vec<(usize, Isometry3<f64>)>,
    pub points: Vec<(usize, Point3<f64>)>,
    /// `(keyframe, keypoint, point)` observations the solve found to be outliers.
    pub outliers: Vec<(usize, usize, usize)>,
    pub newest: usize,
}

/// apex-solver's SE3 parameters of a keyframe: camera from world (its
/// projection factors' convention).
fn pose_params(world_from_camera: &Isometry3<f64>) -> DVector<f64> {
    graph::params(&world_from_camera.inverse())
}

fn world_from_camera(s: &[f64]) -> Option<Isometry3<f64>> {
    graph::from_params(s).map(|camera_from_world| camera_from_world.inverse())
}

/// Solves the job; `None` when the solver fails (the tracker's poses then stay).
pub fn solve(job: &BaJob) -> Option<BaResult> {
    let cam = &job.camera;
    let calibration =
        StereoCalibration::new(cam.fx, cam.fy, cam.cx, cam.cy, cam.bf / cam.fx).ok()?;
    let mut problem = Problem::new(JacobianMode::Sparse);
    let mut pose_keys = HashMap::new();
    // A keyframe or point without observations would leave a zero block in
    // the normal equations (LM's damping scales the diagonal, so it stays zero).
    let observed_kf: std::collections::HashSet<usize> =
        job.observations.iter().map(|o| o.keyframe).collect();
    let observed_pt: std::collections::HashSet<usize> =
        job.observations.iter().map(|o| o.point).collect();
    for (id, pose, fixed) in job.keyframes.iter().filter(|k| observed_kf.contains(&k.0)) {
        let key = problem.add_variable(ManifoldType::SE3, pose_params(pose));
        if *fixed {
            for i in 0..6 {
                problem.try_fix_variable(key, i).ok()?;
            }
        }
        pose_keys.insert(*id, key);
    }
    let mut point_keys = HashMap::new();
    for (id, p) in job.points.iter().filter(|p| observed_pt.contains(&p.0)) {
        let key = problem.add_variable(ManifoldType::RN, DVector::from_vec(vec![p.x, p.y, p.z]));
        point_keys.insert(*id, key);
    }
    let mut used = Vec::new();
    for o in &job.observations {
        let (Some(&pk), Some(&lk)) = (pose_keys.get(&o.keyframe), point_keys.get(&o.point)) else {
            continue;
        };
        let sigma = 1.2f64.powi(i32::from(o.level.min(16)));
        // The factor's residual is (u_l, u_r, v).
        let m = Vector3::new(o.measurement.x, o.measurement.z, o.measurement.y);
        let factor = StereoFactor::new(m / sigma, scaled(&calibration, sigma));
        let loss = HuberLoss::new(CHI2_STEREO.sqrt()).ok()?;
        problem
            .try_add_residual_block(&[pk, lk], Box::new(factor), Some(Box::new(loss)))
            .ok()?;
        used.push(*o);
    }
    if used.is_empty() {
        return None;
    }
    let config = LevenbergMarquardtConfig::new().with_max_iterations(10);
    let result = LevenbergMarquardt::with_config(config)
        .optimize(&mut problem)
        .ok()?;
    let mut keyframes = Vec::new();
    let mut poses = HashMap::new();
    for (id, _, fixed) in job
        .keyframes
        .iter()
        .filter(|k| pose_keys.contains_key(&k.0))
    {
        let var = result.parameters.get(*pose_keys.get(id)?)?;
        let pose = world_from_camera(var.as_param_slice())?;
        poses.insert(*id, pose);
        if !fixed {
            keyframes.push((*id, pose));
        }
    }
    let mut points = Vec::new();
    let mut positions = HashMap::new();
    for (id, _) in job.points.iter().filter(|p| point_keys.contains_key(&p.0)) {
        let s = result
            .parameters
            .get(*point_keys.get(id)?)?
            .as_param_slice();
        let p = Point3::new(*s.first()?, *s.get(1)?, *s.get(2)?);
        if !p.coords.iter().all(|v| v.is_finite()) {
            return None;
        }
        positions.insert(*id, p);
        points.push((*id, p));
    }
    let outliers = used
        .iter()
        .filter(|o| {
            let (Some(pose), Some(p)) = (poses.get(&o.keyframe), positions.get(&o.point)) else {
                return true;
            };
            let q = pose.inverse() * p;
            if q.z <= 1e-3 {
                return true;
            }
            let u = cam.fx * q.x / q.z + cam.cx;
            let v = cam.fy * q.y / q.z + cam.cy;
            let ur = cam.right(u, q.z);
            let e = Vector3::new(u, v, ur) - o.measurement;
            e.norm_squared() / 1.2f64.powi(2 * i32::from(o.level.min(16))) > CHI2_STEREO
        })
        .map(|o| (o.keyframe, o.keypoint, o.point))
        .collect();
    Some(BaResult {
        keyframes,
        points,
        outliers,
        newest: job.newest,
    })
}

/// The calibration whose pixels are `sigma` times larger: whitening a
/// measurement of level sigma without a per-factor noise model.
fn scaled(c: &StereoCalibration, sigma: f64) -> StereoCalibration {
    StereoCalibration {
        fx: c.fx / sigma,
        fy: c.fy / sigma,
        cx: c.cx / sigma,
        cy: c.cy / sigma,
        baseline: c.baseline,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::localize::camera::VIRTUAL_BASELINE_M;

    fn camera() -> Pinhole {
        Pinhole {
            fx: 520.0,
            fy: 520.0,
            cx: 320.0,
            cy: 240.0,
            bf: 520.0 * VIRTUAL_BASELINE_M,
        }
    }

    fn measure(
        cam: &Pinhole,
        world_from_camera: &Isometry3<f64>,
        p: &Point3<f64>,
    ) -> Option<Vector3<f64>> {
        let q = world_from_camera.inverse() * p;
        let px = cam.project(&q)?;
        (px.x >= 0.0 && px.x < 640.0 && px.y >= 0.0 && px.y < 480.0)
            .then(|| Vector3::new(px.x, px.y, cam.right(px.x, q.z)))
    }

    #[test]
    fn recovers_perturbed_keyframes_and_points() {
        let cam = camera();
        // Four keyframes turning and moving along a wall of points 2-3 m away.
        let truth: Vec<Isometry3<f64>> = (0..4)
            .map(|i| {
                let f = i as f64;
                Isometry3::new(
                    Vector3::new(0.08 * f, 0.01 * f, 0.0),
                    Vector3::new(0.0, 0.05 * f, 0.02 * f),
                )
            })
            .collect();
        let points: Vec<Point3<f64>> = (0..300)
            .map(|i| {
                let f = i as f64;
                Point3::new(
                    (f * 0.37).sin() * 1.2,
                    (f * 0.71).cos() * 0.9,
                    2.0 + (f * 0.13).sin().abs(),
                )
            })
            .collect();
        let mut observations = Vec::new();
        for (kf, pose) in truth.iter().enumerate() {
            for (id, p) in points.iter().enumerate() {
                if let Some(m) = measure(&cam, pose, p) {
                    observations.push(BaObservation {
                        keyframe: kf,
                        keypoint: id,
                        point: id,
                        measurement: m,
                        level: (id % 3) as u8,
                    });
                }
            }
        }
        let nudge = |i: usize| {
            Isometry3::new(
                Vector3::new(0.02, -0.015, 0.01) * (i as f64),
                Vector3::new(0.01, -0.008, 0.005) * (i as f64),
            )
        };
        let job = BaJob {
            camera: cam,
            // Keyframe 0 fixed, the others perturbed by up to 6 cm and 1 degree.
            keyframes: truth
                .iter()
                .enumerate()
                .map(|(i, p)| (i, if i == 0 { *p } else { nudge(i) * p }, i == 0))
                .collect(),
            points: points
                .iter()
                .enumerate()
                .map(|(id, p)| {
                    (
                        id,
                        p + Vector3::new(0.01, -0.01, 0.02) * ((id % 5) as f64 - 2.0),
                    )
                })
                .collect(),
            observations,
            newest: 3,
        };
        let before: f64 = job.keyframes[1..]
            .iter()
            .map(|(i, p, _)| (p.inverse() * truth[*i]).translation.vector.norm())
            .sum();
        let result = solve(&job).expect("solves");
        assert_eq!(
            result.keyframes.len(),
            3,
            "the fixed keyframe is not returned"
        );
        for (i, pose) in &result.keyframes {
            let err = pose.inverse() * truth[*i];
            assert!(
                err.translation.vector.norm() < 1e-3,
                "keyframe {i}: {err:?} (sum before {before})"
            );
            assert!(err.rotation.angle().to_degrees() < 0.05);
        }
        for (id, p) in &result.points {
            assert!((p - points[*id]).norm() < 2e-3, "point {id}");
        }
        assert!(result.outliers.is_empty());
    }
}
