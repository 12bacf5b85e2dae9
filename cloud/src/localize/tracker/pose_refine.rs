//! Motion-only bundle adjustment (ORB-SLAM's `PoseOptimization`): the frame's
//! pose refined against the map points it matched, each match a stereo
//! measurement `(u, v, u_r)` where the frame's keypoint has depth (so depth
//! constrains the pose too, as in ICP) and `(u, v)` where it has none, weighted
//! by the keypoint's pyramid level, with a Huber kernel and rounds of outlier
//! rejection. It starts from the motion model's prediction, or from PnP
//! RANSAC's pose where too few matches agree with that (RANSAC's own
//! refinement uses only the 2D reprojection of its inliers, unweighted).
//!
//! Written by hand: a 6x6 Gauss-Newton per frame; a factor-graph solver's set-up
//! (one variable per fixed map point) costs more than this solve.

use nalgebra::{
    Isometry3, Matrix3x6, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6,
};

use super::depth_term::DepthTerm;
use crate::localize::camera::Pinhole;
use crate::localize::features::level_sigma;

/// χ² at 95 % for 3 (stereo) and 2 (mono) degrees of freedom, ORB-SLAM's thresholds.
const CHI2_STEREO: f64 = 7.815;
const CHI2_MONO: f64 = 5.991;
/// ORB-SLAM's rounds: the outliers of one round sit out the next.
const ROUNDS: usize = 4;
const ITERATIONS: usize = 10;

/// One match: the map point in world coordinates and what the frame measured.
#[derive(Debug, Clone, Copy)]
pub struct PoseObservation {
    pub point: Point3<f64>,
    /// Undistorted pixel.
    pub u: f64,
    pub v: f64,
    /// The virtual right coordinate from the frame's depth, where it has one.
    pub right: Option<f64>,
    pub level: u8,
}

/// The refined camera-from-world pose and which observations are inliers
/// (every observation starts as one; each round re-classifies them all);
/// `None` when too few inliers remain or the solve breaks down.
pub fn refine_pose(
    cam: &Pinhole,
    camera_from_world: Isometry3<f64>,
    observations: &[PoseObservation],
    min_inliers: usize,
) -> Option<(Isometry3<f64>, Vec<bool>)> {
    refine_pose_with_depth(cam, camera_from_world, observations, min_inliers, None)
}

/// [`refine_pose`] with `depth`'s point-to-plane terms in the same solve.
pub fn refine_pose_with_depth(
    cam: &Pinhole,
    camera_from_world: Isometry3<f64>,
    observations: &[PoseObservation],
    min_inliers: usize,
    depth: Option<&DepthTerm>,
) -> Option<(Isometry3<f64>, Vec<bool>)> {
    let mut pose = camera_from_world;
    let mut inlier = vec![true; observations.len()];
    let mut solves = 0;
    for round in 0..ROUNDS {
        // The last round without the kernel, on inliers only (as ORB-SLAM).
        let robust = round + 1 < ROUNDS;
        for _ in 0..ITERATIONS {
            let (mut h, mut g) = match depth {
                Some(d) => d.normal_equations(&pose, solves),
                None => (Matrix6::<f64>::zeros(), Vector6::<f64>::zeros()),
            };
            solves += 1;
            let mut used = 0usize;
            for (o, _) in observations.iter().zip(&inlier).filter(|(_, &i)| i) {
                let Some((r, j)) = residual(cam, &pose, o) else {
                    continue;
                };
                let info = level_sigma(o.level).powi(-2);
                let chi2 = r.norm_squared() * info;
                let w = if robust {
                    huber_weight(chi2, threshold(o))
                } else {
                    1.0
                } * info;
                h += j.transpose() * j * w;
                g += j.transpose() * r * w;
                used += 1;
            }
            if used < min_inliers {
                return None;
            }
            let step = h.cholesky()?.solve(&(-g));
            if !step.iter().all(|v| v.is_finite()) {
                return None;
            }
            pose = exp(&step) * pose;
            if step.norm() < 1e-8 {
                break;
            }
        }
        for (o, slot) in observations.iter().zip(inlier.iter_mut()) {
            *slot = residual(cam, &pose, o).is_some_and(|(r, _)| {
                r.norm_squared() / level_sigma(o.level).powi(2) <= threshold(o)
            });
        }
    }
    (inlier_count(&inlier) >= min_inliers).then_some((pose, inlier))
}

fn inlier_count(inlier: &[bool]) -> usize {
    inlier.iter().filter(|&&i| i).count()
}

/// Motion-only BA from the motion model's prediction (ORB-SLAM's
/// TrackWithMotionModel), the matches having been found around it. Where that
/// leaves no majority of the matches as inliers, another consensus could be
/// larger: BA also from `fallback`'s pose (PnP RANSAC on the same matches),
/// and the larger consensus of the two wins. RANSAC is the costly part (10–13
/// of a frame's ~23 ms, 200 rounds at the ~50 % inlier share of a 2 px
/// test); measured on TUM strides 1–3, 7-Scenes and the shaken sim sequence,
/// wherever a majority agreed with the prediction's pose, RANSAC's start
/// converged to the same pose (median difference 0.000 cm).
pub fn refine_from_prediction(
    cam: &Pinhole,
    predicted_camera_from_world: Isometry3<f64>,
    observations: &[PoseObservation],
    min_inliers: usize,
    fallback: impl FnOnce() -> Option<Isometry3<f64>>,
) -> Option<(Isometry3<f64>, Vec<bool>)> {
    let from_prediction = refine_pose(cam, predicted_camera_from_world, observations, min_inliers);
    if let Some(r) = &from_prediction {
        if 2 * inlier_count(&r.1) > observations.len() {
            return from_prediction;
        }
    }
    let from_fallback =
        fallback().and_then(|start| refine_pose(cam, start, observations, min_inliers));
    tracing::trace!(
        matches = observations.len(),
        from_prediction = from_prediction.as_ref().map_or(0, |r| inlier_count(&r.1)),
        from_ransac = from_fallback.as_ref().map_or(0, |r| inlier_count(&r.1)),
        apart_m = from_prediction
            .as_ref()
            .zip(from_fallback.as_ref())
            .map(|(a, b)| (a.0.inverse() * b.0).translation.vector.norm()),
        "no majority at the prediction: the larger consensus wins"
    );
    [from_prediction, from_fallback]
        .into_iter()
        .flatten()
        .max_by_key(|(_, inlier)| inlier_count(inlier))
}

fn threshold(o: &PoseObservation) -> f64 {
    if o.right.is_some() {
        CHI2_STEREO
    } else {
        CHI2_MONO
    }
}

/// Huber's weight for a squared, whitened residual: 1 inside, `δ/|r|` beyond.
fn huber_weight(chi2: f64, delta2: f64) -> f64 {
    if chi2 <= delta2 {
        1.0
    } else {
        (delta2 / chi2).sqrt()
    }
}

/// The residual (prediction − measurement) and its Jacobian with respect to a
/// left perturbation `(ω, ν)` of camera-from-world; the mono rows pad with a
/// zero third row. `None` behind the camera.
fn residual(
    cam: &Pinhole,
    camera_from_world: &Isometry3<f64>,
    o: &PoseObservation,
) -> Option<(Vector3<f64>, Matrix3x6<f64>)> {
    let q = camera_from_world * o.point;
    if q.z <= 1e-3 {
        return None;
    }
    let (x, y, z) = (q.x, q.y, q.z);
    let iz = 1.0 / z;
    let u = cam.fx * x * iz + cam.cx;
    let v = cam.fy * y * iz + cam.cy;
    let mut d = nalgebra::Matrix3::new(
        cam.fx * iz,
        0.0,
        -cam.fx * x * iz * iz,
        0.0,
        cam.fy * iz,
        -cam.fy * y * iz * iz,
        cam.fx * iz,
        0.0,
        -cam.fx * x * iz * iz + cam.bf * iz * iz,
    );
    let r = match o.right {
        Some(ur) => Vector3::new(u - o.u, v - o.v, u - cam.bf * iz - ur),
        None => {
            d.row_mut(2).fill(0.0);
            Vector3::new(u - o.u, v - o.v, 0.0)
        }
    };
    // d q / d(ω, ν) = [ -[q]x | I ].
    let mut dq = Matrix3x6::<f64>::zeros();
    dq.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(-q.coords.cross_matrix()));
    dq.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&nalgebra::Matrix3::identity());
    Some((r, d * dq))
}

/// SE(3) exponential of `(ω, ν)` (rotation first), applied on the left.
fn exp(step: &Vector6<f64>) -> Isometry3<f64> {
    let omega = Vector3::new(step[0], step[1], step[2]);
    let nu = Vector3::new(step[3], step[4], step[5]);
    // A step is small: the first-order translation is exact enough for the
    // next iteration to correct.
    Isometry3::from_parts(
        Translation3::from(nu),
        UnitQuaternion::from_scaled_axis(omega),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn observations(cam: &Pinhole, truth: &Isometry3<f64>) -> Vec<PoseObservation> {
        (0..200)
            .filter_map(|i| {
                let f = f64::from(i);
                let p = Point3::new(
                    (f * 0.37).sin() * 1.5,
                    (f * 0.71).cos() * 1.0,
                    1.5 + (f * 0.13).sin().abs() * 2.0,
                );
                let q = truth * p;
                let px = cam.project(&q)?;
                Some(PoseObservation {
                    point: p,
                    u: px.x,
                    v: px.y,
                    // Every third keypoint without depth.
                    right: (i % 3 != 0).then(|| cam.right(px.x, q.z)),
                    level: (i % 4) as u8,
                })
            })
            .collect()
    }

    #[test]
    fn recovers_a_perturbed_pose_and_rejects_wrong_matches() {
        let cam = Pinhole::test_vga();
        let truth = Isometry3::new(
            Vector3::new(0.1, -0.05, 0.2),
            Vector3::new(0.05, 0.3, -0.02),
        );
        let mut obs = observations(&cam, &truth);
        // A fifth of the matches wrong by 20-60 px.
        for (i, o) in obs.iter_mut().enumerate().filter(|(i, _)| i % 5 == 0) {
            o.u += 20.0 + (i % 40) as f64;
            o.v -= 15.0;
        }
        let start = Isometry3::new(
            Vector3::new(0.03, 0.02, -0.04),
            Vector3::new(0.02, -0.03, 0.01),
        ) * truth;
        let (pose, inlier) = refine_pose(&cam, start, &obs, 25).expect("refines");
        let err = pose * truth.inverse();
        assert!(err.translation.vector.norm() < 1e-6, "{err:?}");
        assert!(err.rotation.angle() < 1e-6);
        for (i, ok) in inlier.iter().enumerate() {
            assert_eq!(*ok, i % 5 != 0, "observation {i}");
        }
    }

    #[test]
    fn a_majority_at_the_prediction_needs_no_fallback() {
        let cam = Pinhole::test_vga();
        let truth = Isometry3::new(
            Vector3::new(0.1, -0.05, 0.2),
            Vector3::new(0.05, 0.3, -0.02),
        );
        let obs = observations(&cam, &truth);
        let predicted = Isometry3::new(
            Vector3::new(0.02, -0.01, 0.02),
            Vector3::new(0.01, 0.015, 0.0),
        ) * truth;
        let (pose, inlier) = refine_from_prediction(&cam, predicted, &obs, 25, || {
            panic!("RANSAC must not run when the prediction's pose holds a majority")
        })
        .expect("refines");
        assert!((pose * truth.inverse()).translation.vector.norm() < 1e-6);
        assert!(inlier.iter().all(|&i| i));
    }

    #[test]
    fn the_larger_consensus_wins_over_the_predictions_basin() {
        let cam = Pinhole::test_vga();
        let truth = Isometry3::new(Vector3::new(0.1, 0.0, 0.1), Vector3::new(0.0, 0.2, 0.0));
        // 45 % of the matches agree with a pose 15 cm and 4° off (a repeated
        // texture the prediction fell next to), 55 % with the truth.
        let wrong =
            Isometry3::new(Vector3::new(0.15, 0.0, 0.0), Vector3::new(0.0, 0.07, 0.0)) * truth;
        let obs: Vec<PoseObservation> = observations(&cam, &truth)
            .into_iter()
            .zip(observations(&cam, &wrong))
            .enumerate()
            .map(|(i, (t, w))| if i % 20 < 9 { w } else { t })
            .collect();
        let near_wrong = Isometry3::new(Vector3::new(0.005, 0.0, 0.0), Vector3::zeros()) * wrong;
        let near_truth = Isometry3::new(Vector3::new(0.0, 0.01, 0.0), Vector3::zeros()) * truth;
        let mut ransac_ran = false;
        let (pose, inlier) = refine_from_prediction(&cam, near_wrong, &obs, 25, || {
            ransac_ran = true;
            Some(near_truth)
        })
        .expect("refines");
        assert!(ransac_ran);
        let err = pose * truth.inverse();
        assert!(err.translation.vector.norm() < 1e-6, "{err:?}");
        for (i, ok) in inlier.iter().enumerate() {
            assert_eq!(*ok, i % 20 >= 9, "observation {i}");
        }
    }

    #[test]
    fn too_few_inliers_is_no_pose() {
        let cam = Pinhole::test_vga();
        let truth = Isometry3::identity();
        let obs: Vec<PoseObservation> = observations(&cam, &truth).into_iter().take(10).collect();
        assert!(refine_pose(&cam, truth, &obs, 25).is_none());
    }
}
