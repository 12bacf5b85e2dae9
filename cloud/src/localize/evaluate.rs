//! Trajectory error as TUM's `evaluate_ate.py` / `evaluate_rpe.py` and `evo`
//! compute it: timestamps matched within a bound (each pose of the shorter
//! trajectory to the nearest of the longer, as `evo`), ATE after a rigid
//! Horn/Umeyama alignment (no scale), RPE between consecutive matched poses
//! (per frame) and between poses one second apart (per second).

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use super::trajectory::StampedPose;

/// TUM's `associate.py` / `evaluate_ate.py` default.
pub const DEFAULT_MAX_DIFF_NS: u64 = 20_000_000;

/// A ground-truth pose further than this (m) from the line between its two
/// neighbours, at its stamp, is a jump of the reference, not of the camera:
/// 7-Scenes redkitchen's KinectFusion poses put frame 224 3.1 cm off (its x
/// goes -1.6, +2.6, -3.7 cm in three steps), and a hand-held camera at 15 fps
/// would need 9 m/s² to leave its path by 2 cm (TUM's 100 Hz motion capture
/// leaves it by under 1 mm).
pub const GROUND_TRUTH_JUMP_M: f64 = 0.02;

#[derive(Debug, Clone, Serialize)]
pub struct TrajectoryError {
    /// Pose pairs matched by timestamp.
    pub matched: usize,
    pub ate_rmse_m: f64,
    pub ate_mean_m: f64,
    pub ate_median_m: f64,
    pub ate_max_m: f64,
    /// RMSE over consecutive matched poses.
    pub rpe_trans_m: f64,
    pub rpe_rot_deg: f64,
    /// The largest translation error between consecutive matched poses: a jump
    /// (a wrong relocalization or loop closure) shows here, not in the RMSE.
    pub rpe_trans_max_m: f64,
    /// Ground-truth poses that jump off their neighbours' path
    /// ([`GROUND_TRUTH_JUMP_M`]).
    pub ground_truth_jumps: usize,
    /// `rpe_trans_max_m` over the steps with no ground-truth jump between
    /// (or at) their two poses: the estimate's own largest jump.
    pub rpe_trans_max_off_jumps_m: f64,
    /// RMSE over pose pairs one second apart (TUM's `evaluate_rpe.py` default).
    pub rpe_trans_m_per_s: f64,
    pub rpe_rot_deg_per_s: f64,
}

/// Pairs `(gt index, est index)`.
pub fn associate(gt: &[StampedPose], est: &[StampedPose], max_diff_ns: u64) -> Vec<(usize, usize)> {
    let nearest = |stamps: &[StampedPose], t: u64| -> Option<(usize, u64)> {
        let i = stamps.partition_point(|p| p.stamp_ns < t);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter(|&j| j < stamps.len())
            .map(|j| (j, stamps[j].stamp_ns.abs_diff(t)))
            .min_by_key(|&(_, d)| d)
    };
    let (short, long, flip) = if est.len() <= gt.len() {
        (est, gt, true)
    } else {
        (gt, est, false)
    };
    short
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            let (j, d) = nearest(long, p.stamp_ns)?;
            (d <= max_diff_ns).then_some(if flip { (j, i) } else { (i, j) })
        })
        .collect()
}

/// Stamps of the ground-truth poses (in stamp order) that jump off the path
/// their neighbours agree on by more than [`GROUND_TRUTH_JUMP_M`].
pub fn ground_truth_jumps(gt: &[StampedPose]) -> Vec<u64> {
    gt.windows(3)
        .filter_map(|w| {
            let span = w[2].stamp_ns.checked_sub(w[0].stamp_ns)?;
            let since = w[1].stamp_ns.checked_sub(w[0].stamp_ns)?;
            if span == 0 || since > span {
                return None;
            }
            let f = since as f64 / span as f64;
            let [a, b, c] = [&w[0], &w[1], &w[2]].map(|p| p.world_from_camera.translation.vector);
            let off = (b - (a + (c - a) * f)).norm();
            (off > GROUND_TRUTH_JUMP_M).then_some(w[1].stamp_ns)
        })
        .collect()
}

/// The rigid transform that best maps `from` onto `to` (Umeyama 1991, no scale).
pub fn align_rigid(from: &[Point3<f64>], to: &[Point3<f64>]) -> Isometry3<f64> {
    let n = from.len().max(1) as f64;
    let mu_f = from.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mu_t = to.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    for (f, t) in from.iter().zip(to) {
        cov += (t.coords - mu_t) * (f.coords - mu_f).transpose();
    }
    cov /= n;
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Isometry3::identity();
    };
    let mut s = Matrix3::identity();
    if (u.determinant() * v_t.determinant()) < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let r = u * s * v_t;
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = mu_t - rot * mu_f;
    Isometry3::from_parts(Translation3::from(t), rot)
}

fn rmse(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// `(translation m, rotation deg)` error of each pose pair's relative motion.
fn relative_errors(
    gt: &[Isometry3<f64>],
    est: &[Isometry3<f64>],
    pairs: &[(usize, usize)],
) -> (Vec<f64>, Vec<f64>) {
    pairs
        .iter()
        .map(|&(i, j)| {
            let dg = gt[i].inverse() * gt[j];
            let de = est[i].inverse() * est[j];
            let e = dg.inverse() * de;
            (e.translation.vector.norm(), e.rotation.angle().to_degrees())
        })
        .unzip()
}

/// Ground truth and estimate matched by timestamp, the estimate aligned.
struct Matched {
    stamps: Vec<u64>,
    gt: Vec<Isometry3<f64>>,
    est: Vec<Isometry3<f64>>,
    /// Per matched pose: the aligned position's distance to ground truth.
    ate: Vec<f64>,
}

fn matched(gt: &[StampedPose], est: &[StampedPose], max_diff_ns: u64) -> Matched {
    let pairs = associate(gt, est, max_diff_ns);
    let g: Vec<Isometry3<f64>> = pairs
        .iter()
        .map(|&(i, _)| gt[i].world_from_camera)
        .collect();
    let e: Vec<Isometry3<f64>> = pairs
        .iter()
        .map(|&(_, j)| est[j].world_from_camera)
        .collect();
    let stamps: Vec<u64> = pairs.iter().map(|&(i, _)| gt[i].stamp_ns).collect();
    let position = |p: &Isometry3<f64>| Point3::from(p.translation.vector);
    let pg: Vec<Point3<f64>> = g.iter().map(position).collect();
    let pe: Vec<Point3<f64>> = e.iter().map(position).collect();
    let align = align_rigid(&pe, &pg);
    let ate = pe
        .iter()
        .zip(&pg)
        .map(|(p, q)| (align * p - q).norm())
        .collect();
    Matched {
        stamps,
        gt: g,
        est: e,
        ate,
    }
}

/// One matched pose's error, for plotting error against time.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FrameError {
    pub stamp_ns: u64,
    /// Aligned position error (the ATE of this pose).
    pub ate_m: f64,
    /// Translation error of the motion from the previous matched pose (0 for the first).
    pub step_m: f64,
}

pub fn per_frame_errors(
    gt: &[StampedPose],
    est: &[StampedPose],
    max_diff_ns: u64,
) -> Vec<FrameError> {
    let m = matched(gt, est, max_diff_ns);
    let consecutive: Vec<(usize, usize)> = (1..m.gt.len()).map(|k| (k - 1, k)).collect();
    let (steps, _) = relative_errors(&m.gt, &m.est, &consecutive);
    m.stamps
        .iter()
        .zip(&m.ate)
        .enumerate()
        .map(|(k, (&stamp_ns, &ate_m))| FrameError {
            stamp_ns,
            ate_m,
            step_m: if k == 0 { 0.0 } else { steps[k - 1] },
        })
        .collect()
}

pub fn evaluate(gt: &[StampedPose], est: &[StampedPose], max_diff_ns: u64) -> TrajectoryError {
    let Matched {
        stamps,
        gt: g,
        est: e,
        mut ate,
    } = matched(gt, est, max_diff_ns);
    let ate_rmse = rmse(&ate);
    let ate_mean = if ate.is_empty() {
        f64::NAN
    } else {
        ate.iter().sum::<f64>() / ate.len() as f64
    };
    ate.sort_by(f64::total_cmp);
    let ate_median = ate.get(ate.len() / 2).copied().unwrap_or(f64::NAN);
    let ate_max = ate.last().copied().unwrap_or(f64::NAN);
    let per_frame: Vec<(usize, usize)> = (1..g.len()).map(|k| (k - 1, k)).collect();
    let (steps_t, steps_r) = relative_errors(&g, &e, &per_frame);
    let rpe_trans_max = steps_t.iter().copied().fold(f64::NAN, f64::max);
    let jumps = ground_truth_jumps(gt);
    let off_jumps = steps_t
        .iter()
        .zip(stamps.windows(2))
        .filter(|(_, w)| {
            let first = jumps.partition_point(|&j| j < w[0]);
            jumps.get(first).is_none_or(|&j| j > w[1])
        })
        .map(|(e, _)| *e)
        .fold(f64::NAN, f64::max);
    // Each pose with the first one at least a second later, as evaluate_rpe.py.
    let per_second: Vec<(usize, usize)> = (0..stamps.len())
        .filter_map(|i| {
            let j = stamps.partition_point(|&t| t < stamps[i] + 1_000_000_000);
            (j < stamps.len()).then_some((i, j))
        })
        .collect();
    let (second_t, second_r) = relative_errors(&g, &e, &per_second);
    TrajectoryError {
        matched: stamps.len(),
        ate_rmse_m: ate_rmse,
        ate_mean_m: ate_mean,
        ate_median_m: ate_median,
        ate_max_m: ate_max,
        rpe_trans_m: rmse(&steps_t),
        rpe_rot_deg: rmse(&steps_r),
        rpe_trans_max_m: rpe_trans_max,
        ground_truth_jumps: jumps.len(),
        rpe_trans_max_off_jumps_m: off_jumps,
        rpe_trans_m_per_s: rmse(&second_t),
        rpe_rot_deg_per_s: rmse(&second_r),
    }
}

impl TrajectoryError {
    pub fn table(&self) -> String {
        format!(
            "matched poses      {}\n\
             ATE RMSE           {:.4} m  (mean {:.4}, median {:.4}, max {:.4})\n\
             RPE per frame      {:.4} m  {:.3} deg  (RMSE; largest step error {:.4} m)\n\
             ground-truth jumps {}  (largest step error off them {:.4} m)\n\
             RPE per second     {:.4} m  {:.3} deg  (RMSE)\n",
            self.matched,
            self.ate_rmse_m,
            self.ate_mean_m,
            self.ate_median_m,
            self.ate_max_m,
            self.rpe_trans_m,
            self.rpe_rot_deg,
            self.rpe_trans_max_m,
            self.ground_truth_jumps,
            self.rpe_trans_max_off_jumps_m,
            self.rpe_trans_m_per_s,
            self.rpe_rot_deg_per_s
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn traj(
        n: usize,
        dt_ns: u64,
        offset_ns: u64,
        f: impl Fn(f64) -> Isometry3<f64>,
    ) -> Vec<StampedPose> {
        (0..n)
            .map(|i| StampedPose {
                stamp_ns: 1_000_000_000_000 + offset_ns + i as u64 * dt_ns,
                world_from_camera: f(i as f64 * dt_ns as f64 * 1e-9),
            })
            .collect()
    }

    fn path(t: f64) -> Isometry3<f64> {
        Isometry3::new(
            Vector3::new(t.sin(), 0.5 * t, (2.0 * t).cos()),
            Vector3::new(0.2 * t, 0.1 * t.cos(), -0.3 * t),
        )
    }

    #[test]
    fn a_rigidly_moved_copy_has_zero_error() {
        let gt = traj(300, 10_000_000, 0, path);
        let world = Isometry3::new(Vector3::new(3.0, -1.0, 2.0), Vector3::new(0.3, -1.1, 0.4));
        let est: Vec<StampedPose> = traj(90, 33_333_333, 4_000_000, path)
            .into_iter()
            .map(|p| StampedPose {
                world_from_camera: world * p.world_from_camera,
                ..p
            })
            .collect();
        let e = evaluate(&gt, &est, DEFAULT_MAX_DIFF_NS);
        assert_eq!(e.matched, 90);
        // The stamps differ by up to 5 ms on a moving path: small, not zero.
        assert!(e.ate_rmse_m < 0.01, "{e:?}");
        let exact = evaluate(&gt, &gt, DEFAULT_MAX_DIFF_NS);
        assert!(exact.ate_rmse_m < 1e-9 && exact.rpe_trans_m < 1e-9 && exact.rpe_rot_deg < 1e-6);
    }

    #[test]
    fn known_offsets_give_known_errors() {
        let gt = traj(100, 33_333_333, 0, path);
        // A constant 1 cm offset along the camera's x: ATE ≈ 1 cm after
        // alignment cannot remove a body-frame offset on a rotating path.
        let est: Vec<StampedPose> = gt
            .iter()
            .enumerate()
            .map(|(i, p)| StampedPose {
                world_from_camera: p.world_from_camera
                    * Translation3::new(if i % 2 == 0 { 0.01 } else { -0.01 }, 0.0, 0.0),
                ..*p
            })
            .collect();
        let e = evaluate(&gt, &est, DEFAULT_MAX_DIFF_NS);
        // Alternating ±1 cm: consecutive relative error is about 2 cm every
        // frame (not exactly: the body frame turns between frames).
        assert!((e.rpe_trans_m - 0.02).abs() < 1e-4, "{e:?}");
        assert!(e.ate_rmse_m > 0.008 && e.ate_rmse_m < 0.0101, "{e:?}");
        assert!(e.rpe_rot_deg < 1e-6);
    }

    /// A reference pose that leaves the path and comes back is the
    /// reference's jump: counted, and the steps at it left out of the
    /// estimate's own largest jump; a real jump of the estimate is not.
    #[test]
    fn a_ground_truth_jump_is_told_from_the_estimates() {
        let est = traj(100, 66_666_667, 0, path);
        let mut gt = est.clone();
        gt[40].world_from_camera.translation.vector.x += 0.03;
        assert_eq!(ground_truth_jumps(&gt), vec![gt[40].stamp_ns]);
        assert!(ground_truth_jumps(&est).is_empty());
        let e = evaluate(&gt, &est, DEFAULT_MAX_DIFF_NS);
        assert_eq!(e.ground_truth_jumps, 1);
        assert!((e.rpe_trans_max_m - 0.03).abs() < 1e-3, "{e:?}");
        assert!(e.rpe_trans_max_off_jumps_m < 1e-9, "{e:?}");
        // The estimate jumps at 70 (and comes back): that shows off the jumps.
        let mut jumpy = est.clone();
        jumpy[70].world_from_camera.translation.vector.y += 0.05;
        let e = evaluate(&gt, &jumpy, DEFAULT_MAX_DIFF_NS);
        assert!((e.rpe_trans_max_off_jumps_m - 0.05).abs() < 1e-3, "{e:?}");
    }

    #[test]
    fn far_apart_stamps_do_not_match() {
        let gt = traj(10, 100_000_000, 0, path);
        let est = traj(10, 100_000_000, 50_000_000, path);
        assert_eq!(associate(&gt, &est, DEFAULT_MAX_DIFF_NS).len(), 0);
    }
}
