//! Local bundle adjustment, ORB-SLAM's local mapping role: after each new
//! keyframe, the newest keyframes and every map point they see are optimized
//! together (RGB-D reprojection as a rectified stereo measurement, Huber
//! kernel), with the other keyframes that see those points held fixed. It runs
//! on its own thread from a [`BaJob`] snapshot; the tracker takes the
//! [`BaResult`] at its next frame.

use std::collections::{HashMap, HashSet};

use apex_solver::core::loss_functions::HuberLoss;
use apex_solver::core::problem::Problem;
use apex_solver::factors::visual::stereo::{StereoCalibration, StereoFactor};
use apex_solver::manifold::ManifoldType;
use apex_solver::optimizer::levenberg_marquardt::{LevenbergMarquardt, LevenbergMarquardtConfig};
use apex_solver::JacobianMode;
use nalgebra::{DVector, Isometry3, Point3, Vector3};

use crate::localize::camera::Pinhole;
use crate::localize::features::level_sigma;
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
    /// Loop closures the tracker had taken when the job was made: a result
    /// computed before a correction would undo it.
    pub loops: usize,
}

#[derive(Debug, Clone)]
pub struct BaResult {
    /// The optimized (not fixed) keyframes: `(id, world from camera)`.
    pub keyframes: Vec<(usize, Isometry3<f64>)>,
    pub points: Vec<(usize, Point3<f64>)>,
    /// `(keyframe, keypoint, point)` observations the solve found to be outliers.
    pub outliers: Vec<(usize, usize, usize)>,
    pub newest: usize,
    pub loops: usize,
}

/// apex-solver's SE3 parameters of a keyframe: camera from world (its
/// projection factors' convention).
fn pose_params(world_from_camera: &Isometry3<f64>) -> DVector<f64> {
    graph::params(&world_from_camera.inverse())
}

fn world_from_camera(s: &[f64]) -> Option<Isometry3<f64>> {
    graph::from_params(s).map(|camera_from_world| camera_from_world.inverse())
}

/// A keyframe sharing fewer observations than this with the other keyframes
/// of the job has nothing to be adjusted against (its own points follow it
/// wherever it goes): it is held fixed.
const MIN_SHARED_OBSERVATIONS: usize = 30;
/// ORB-SLAM's schedule: a few iterations with the robust kernel, then the
/// outliers out and more iterations without them.
const ITERATIONS: [usize; 2] = [5, 10];

type Poses = HashMap<usize, Isometry3<f64>>;
type Points = HashMap<usize, Point3<f64>>;

/// Solves the job; `None` when the solver fails (the tracker's poses then stay).
pub fn solve(job: &BaJob) -> Option<BaResult> {
    let cam = &job.camera;
    let calibration =
        StereoCalibration::new(cam.fx, cam.fy, cam.cx, cam.cy, cam.bf / cam.fx).ok()?;
    let mut poses: Poses = job.keyframes.iter().map(|(id, p, _)| (*id, *p)).collect();
    let mut points: Points = job.points.iter().copied().collect();
    let observations: Vec<BaObservation> = job
        .observations
        .iter()
        .filter(|o| poses.contains_key(&o.keyframe) && points.contains_key(&o.point))
        .copied()
        .collect();
    let mut views: HashMap<usize, usize> = HashMap::new();
    for o in &observations {
        *views.entry(o.point).or_default() += 1;
    }
    let mut shared: HashMap<usize, usize> = HashMap::new();
    for o in observations.iter().filter(|o| views[&o.point] > 1) {
        *shared.entry(o.keyframe).or_default() += 1;
    }
    let fixed: HashSet<usize> = job
        .keyframes
        .iter()
        .filter(|(id, _, fixed)| {
            *fixed || shared.get(id).copied().unwrap_or(0) < MIN_SHARED_OBSERVATIONS
        })
        .map(|k| k.0)
        .collect();
    if job.keyframes.iter().all(|k| fixed.contains(&k.0)) {
        return None;
    }
    let mut active = observations.clone();
    for (round, iterations) in ITERATIONS.into_iter().enumerate() {
        optimize(
            &calibration,
            &mut poses,
            &mut points,
            &fixed,
            &active,
            iterations,
        )?;
        if round == 0 {
            active.retain(|o| !is_outlier(cam, &poses, &points, o));
        }
    }
    let keyframes = job
        .keyframes
        .iter()
        .filter(|k| !fixed.contains(&k.0))
        .filter_map(|k| Some((k.0, *poses.get(&k.0)?)))
        .collect();
    let outliers = observations
        .iter()
        .filter(|o| is_outlier(cam, &poses, &points, o))
        .map(|o| (o.keyframe, o.keypoint, o.point))
        .collect();
    Some(BaResult {
        keyframes,
        // The points the solve saw; the others stay where they are.
        points: job
            .points
            .iter()
            .filter(|(id, _)| views.contains_key(id))
            .filter_map(|(id, _)| Some((*id, *points.get(id)?)))
            .collect(),
        outliers,
        newest: job.newest,
        loops: job.loops,
    })
}

/// Whether the observation's whitened error is beyond the stereo χ² bound.
fn is_outlier(cam: &Pinhole, poses: &Poses, points: &Points, o: &BaObservation) -> bool {
    let (Some(pose), Some(p)) = (poses.get(&o.keyframe), points.get(&o.point)) else {
        return true;
    };
    let q = pose.inverse() * p;
    if q.z <= 1e-3 {
        return true;
    }
    let u = cam.fx * q.x / q.z + cam.cx;
    let v = cam.fy * q.y / q.z + cam.cy;
    let e = Vector3::new(u, v, cam.right(u, q.z)) - o.measurement;
    e.norm_squared() / level_sigma(o.level).powi(2) > CHI2_STEREO
}

/// One Levenberg-Marquardt solve over the observations, the `fixed`
/// keyframes held; the poses and points it moved are written back.
fn optimize(
    calibration: &StereoCalibration,
    poses: &mut Poses,
    points: &mut Points,
    fixed: &HashSet<usize>,
    observations: &[BaObservation],
    iterations: usize,
) -> Option<()> {
    let mut problem = Problem::new(JacobianMode::Sparse);
    // Only what the observations touch: a variable without them would leave
    // a zero block in the normal equations (LM's damping scales the
    // diagonal, so it stays zero).
    let mut pose_keys = HashMap::new();
    let mut point_keys = HashMap::new();
    for o in observations {
        if let std::collections::hash_map::Entry::Vacant(slot) = pose_keys.entry(o.keyframe) {
            let key = problem.add_variable(ManifoldType::SE3, pose_params(poses.get(&o.keyframe)?));
            if fixed.contains(&o.keyframe) {
                for i in 0..6 {
                    problem.try_fix_variable(key, i).ok()?;
                }
            }
            slot.insert(key);
        }
        if let std::collections::hash_map::Entry::Vacant(slot) = point_keys.entry(o.point) {
            let p = points.get(&o.point)?;
            slot.insert(
                problem.add_variable(ManifoldType::RN, DVector::from_vec(vec![p.x, p.y, p.z])),
            );
        }
        let sigma = level_sigma(o.level);
        // The factor's residual is (u_l, u_r, v).
        let m = Vector3::new(o.measurement.x, o.measurement.z, o.measurement.y);
        let factor = StereoFactor::new(m / sigma, scaled(calibration, sigma));
        let loss = HuberLoss::new(CHI2_STEREO.sqrt()).ok()?;
        problem
            .try_add_residual_block(
                &[pose_keys[&o.keyframe], point_keys[&o.point]],
                Box::new(factor),
                Some(Box::new(loss)),
            )
            .ok()?;
    }
    if observations.is_empty() {
        return Some(());
    }
    let config = LevenbergMarquardtConfig::new().with_max_iterations(iterations);
    let result = LevenbergMarquardt::with_config(config)
        .optimize(&mut problem)
        .ok()?;
    for (id, key) in &pose_keys {
        if !fixed.contains(id) {
            let var = result.parameters.get(*key)?;
            poses.insert(*id, world_from_camera(var.as_param_slice())?);
        }
    }
    for (id, key) in &point_keys {
        let s = result.parameters.get(*key)?.as_param_slice();
        let p = Point3::new(*s.first()?, *s.get(1)?, *s.get(2)?);
        if !p.coords.iter().all(|v| v.is_finite()) {
            return None;
        }
        points.insert(*id, p);
    }
    Some(())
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
        let cam = Pinhole::test_vga();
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
            loops: 0,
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
