//! The keyframe pose graph: odometry edges between consecutive keyframes and
//! loop edges, optimized with apex-solver (Levenberg–Marquardt on SE(3)).

use std::collections::HashMap;

use apex_solver::core::loss_functions::HuberLoss;
use apex_solver::core::problem::Problem;
use apex_solver::manifold::se3::SE3;
use apex_solver::manifold::ManifoldType;
use apex_solver::optimizer::levenberg_marquardt::{LevenbergMarquardt, LevenbergMarquardtConfig};
use apex_solver::BetweenFactor;
use apex_solver::JacobianMode;
use nalgebra::{DVector, Isometry3, Quaternion, Translation3, UnitQuaternion};

#[derive(Debug, Clone, Copy)]
pub struct Edge {
    pub from: usize,
    pub to: usize,
    /// The pose of `to` in `from`'s frame.
    pub relative: Isometry3<f64>,
    pub is_loop: bool,
}

/// apex-solver's SE3 parameters: translation, then the quaternion (w, x, y, z).
pub(crate) fn params(p: &Isometry3<f64>) -> DVector<f64> {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    DVector::from_vec(vec![t.x, t.y, t.z, q.w, q.i, q.j, q.k])
}

pub(crate) fn from_params(s: &[f64]) -> Option<Isometry3<f64>> {
    if s.len() != 7 || !s.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(s[0], s[1], s[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(s[3], s[4], s[5], s[6])),
    ))
}

/// Huber scale of loop edges (the SE(3) log residual: metres and radians).
const LOOP_HUBER: f64 = 0.05;

/// Optimizes `poses` (keyframe id → camera-to-world) given the edges, the
/// first keyframe held fixed. Returns the new poses, or `None` if the solver
/// fails (the old poses then stay).
pub fn optimize(poses: &[Isometry3<f64>], edges: &[Edge]) -> Option<Vec<Isometry3<f64>>> {
    if poses.len() < 2 {
        return None;
    }
    let mut problem = Problem::new(JacobianMode::Sparse);
    let keys: Vec<_> = poses
        .iter()
        .map(|p| problem.add_variable(ManifoldType::SE3, params(p)))
        .collect();
    // The non-panicking forms: a bad graph is a failed optimization, not a crash.
    for i in 0..6 {
        problem.try_fix_variable(keys[0], i).ok()?;
    }
    for e in edges {
        let (Some(&a), Some(&b)) = (keys.get(e.from), keys.get(e.to)) else {
            continue;
        };
        let t = e.relative.translation.vector;
        let q = *e.relative.rotation.quaternion();
        let measurement = SE3::from_translation_quaternion(t, q);
        // A robust kernel on loop edges: one wrong loop bends the graph by a
        // bounded amount instead of quadratically.
        let loss: Option<Box<dyn apex_solver::core::loss_functions::LossFunction + Send + Sync>> =
            if e.is_loop {
                Some(Box::new(HuberLoss::new(LOOP_HUBER).ok()?))
            } else {
                None
            };
        problem
            .try_add_residual_block(&[a, b], Box::new(BetweenFactor::new(measurement)), loss)
            .ok()?;
    }
    let config = LevenbergMarquardtConfig::new().with_max_iterations(50);
    let mut solver = LevenbergMarquardt::with_config(config);
    let result = solver.optimize(&mut problem).ok()?;
    let index: HashMap<_, _> = keys.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    let mut out = poses.to_vec();
    for (key, var) in result.parameters.iter() {
        let i = *index.get(&key)?;
        out[i] = from_params(var.as_param_slice())?;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn a_loop_edge_pulls_drifted_poses_back() {
        // A square of 4 keyframes, 1 m sides, turning 90° each time; odometry
        // drifts, the loop edge (3 → 0) is exact.
        let step = Isometry3::new(
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        let truth: Vec<Isometry3<f64>> =
            std::iter::successors(Some(Isometry3::identity()), |p| Some(p * step))
                .take(4)
                .collect();
        let drift = Isometry3::new(Vector3::new(0.05, 0.02, 0.0), Vector3::new(0.0, 0.0, 0.03));
        let mut edges = Vec::new();
        let mut poses = vec![Isometry3::identity()];
        for i in 1..4 {
            let rel = truth[i - 1].inverse() * truth[i];
            let noisy = rel * drift;
            poses.push(poses[i - 1] * noisy);
            edges.push(Edge {
                from: i - 1,
                to: i,
                relative: noisy,
                is_loop: false,
            });
        }
        edges.push(Edge {
            from: 3,
            to: 0,
            relative: truth[3].inverse() * truth[0],
            is_loop: true,
        });
        let err = |ps: &[Isometry3<f64>]| -> f64 {
            ps.iter()
                .zip(&truth)
                .map(|(a, b)| (a.translation.vector - b.translation.vector).norm())
                .sum()
        };
        // How far the graph's 3 → 0 motion is from the loop measurement.
        let loop_gap = |ps: &[Isometry3<f64>]| -> f64 {
            let rel = ps[3].inverse() * ps[0];
            (rel.inverse() * (truth[3].inverse() * truth[0]))
                .translation
                .vector
                .norm()
        };
        let before = err(&poses);
        let after = optimize(&poses, &edges).expect("solves");
        assert!(
            err(&after) < before * 0.7,
            "before {before}, after {}",
            err(&after)
        );
        assert!(
            loop_gap(&after) < loop_gap(&poses) * 0.5,
            "loop gap {} -> {}",
            loop_gap(&poses),
            loop_gap(&after)
        );
        assert!(
            (after[0].translation.vector).norm() < 1e-9,
            "first pose fixed"
        );
    }

    #[test]
    fn covisibility_edges_keep_a_loops_correction_off_the_keyframes_sharing_points() {
        // Six keyframes 5 cm apart on a line as tracked; the loop (0 → 5) says
        // the last is 20 cm from the first, not 25.
        let step = Isometry3::translation(0.05, 0.0, 0.0);
        let poses: Vec<Isometry3<f64>> = (0..6)
            .map(|i| Isometry3::translation(0.05 * f64::from(i), 0.0, 0.0))
            .collect();
        let edge = |from: usize, to: usize, relative, is_loop| Edge {
            from,
            to,
            relative,
            is_loop,
        };
        let mut edges: Vec<Edge> = (1..6).map(|i| edge(i - 1, i, step, false)).collect();
        edges.push(edge(0, 5, Isometry3::translation(0.20, 0.0, 0.0), true));
        let span =
            |ps: &[Isometry3<f64>]| (ps[3].translation.vector - ps[0].translation.vector).norm();
        // Odometry alone: the 5 cm spread over every step, keyframes 0–3 too.
        let chain = optimize(&poses, &edges).expect("solves");
        assert!(
            span(&chain) < 0.135,
            "0 → 3 without covisibility: {}",
            span(&chain)
        );
        // Keyframes 0–3 see the same points: their edges hold them as tracked,
        // and the correction goes to the steps after them.
        for (a, b) in [(0, 2), (0, 3), (1, 3)] {
            edges.push(edge(a, b, poses[a].inverse() * poses[b], false));
        }
        let essential = optimize(&poses, &edges).expect("solves");
        assert!(
            (span(&essential) - 0.15).abs() < 0.01,
            "0 → 3: {}",
            span(&essential)
        );
        let last = essential[5].translation.vector.x;
        assert!(
            last < 0.23,
            "the loop still pulls the last keyframe: {last}"
        );
    }
}
