//! Loop closing, ORB-SLAM's `LoopClosing` role, as a stage of its own so that
//! it runs beside tracking instead of inside a frame: keyframes come in as
//! [`LoopJob`]s, loop candidates are ranked by the thumbnail descriptor (at
//! least `loop_min_gap` keyframes old), verified by PnP and refined by
//! motion-only BA as tracking refines a pose ([`LoopMeasure`]),
//! then every keyframe pose is optimized in its own copy of the pose graph
//! and sent back as a [`LoopResult`]. A keyframe the tracker hung from an old
//! keyframe (after a revisit) is linked to the one before it as measured from
//! their two views ([`keyframe_link`]), not as tracked.

use std::sync::Arc;

use nalgebra::{Isometry3, Point3};

use super::keyframe_link::{self, View};
use super::relocalize::similarity;
use super::{LoopMeasure, TrackerConfig};
use crate::localize::camera::Camera;
use crate::localize::features::Features;
use crate::localize::graph::{self, Edge};
use crate::localize::icp::{self, Surface};

/// A new keyframe, as the tracker made it.
pub struct LoopJob {
    pub(super) id: usize,
    pub(super) camera: Camera,
    pub(super) features: Features,
    pub(super) points: Vec<Option<Point3<f64>>>,
    pub(super) surface: Arc<Surface>,
    pub(super) thumbnail: Vec<f32>,
    /// From the keyframe it was tracked against (none for the first).
    pub(super) odometry: Option<Edge>,
    /// From older keyframes that see many of its points (`TrackerConfig::
    /// covisibility_edge_min_shared`), their relative poses as tracked.
    pub(super) covisibility: Vec<Edge>,
    /// Where the tracker placed it: the first keyframe's pose starts the chain
    /// (not the identity when the tracker was seeded, see `Tracker::seed`).
    pub(super) pose: Isometry3<f64>,
}

impl LoopJob {
    fn view(&self) -> View<'_> {
        View {
            features: &self.features,
            points: &self.points,
            surface: &self.surface,
        }
    }
}

/// What the tracker sends: a new keyframe, or keyframe poses local BA refined.
pub enum LoopInput {
    Keyframe(Box<LoopJob>),
    /// With the loops the tracker had taken when local BA's window was made.
    Refined {
        poses: Vec<(usize, Isometry3<f64>)>,
        loops: usize,
    },
}

/// Optimized poses of keyframes `0..corrected.len()` after a loop `from → to`.
pub struct LoopResult {
    pub(super) corrected: Vec<Isometry3<f64>>,
    pub from: usize,
    pub to: usize,
}

pub struct LoopCloser {
    cfg: TrackerConfig,
    keyframes: Vec<LoopJob>,
    /// This stage's own keyframe poses: chained from odometry, then optimized.
    poses: Vec<Isometry3<f64>>,
    /// Odometry and loop edges: the path a loop's correction is measured on.
    edges: Vec<Edge>,
    /// Covisibility edges: they stiffen the graph where keyframes share points.
    covisibility: Vec<Edge>,
    /// A verified loop waiting for a next keyframe to confirm it:
    /// `(keyframe, old keyframe, relative)`.
    pending: Option<(usize, usize, Isometry3<f64>)>,
    /// Loops closed (results sent).
    closed: usize,
}

/// A confirming loop is from one of the next keyframes, to an old keyframe
/// this close to the first one's.
const CONFIRM_WITHIN_KEYFRAMES: usize = 2;
const CONFIRM_NEAR_KEYFRAMES: usize = 3;
/// Each point-to-plane pairing of a loop's measurement
/// ([`LoopMeasure::FeaturesAndDepth`]) weighs as a feature's one-pixel
/// residual does at this distance along its normal.
const LOOP_DEPTH_SIGMA_M: f64 = 0.01;
/// Candidates verified per keyframe, the most similar thumbnails first (each
/// a PnP RANSAC, on loop closing's thread).
const CANDIDATES_VERIFIED: usize = 3;

impl LoopCloser {
    pub fn new(cfg: TrackerConfig) -> Self {
        Self {
            cfg,
            keyframes: Vec::new(),
            poses: Vec::new(),
            edges: Vec::new(),
            covisibility: Vec::new(),
            pending: None,
            closed: 0,
        }
    }

    pub fn process(&mut self, input: LoopInput) -> Option<LoopResult> {
        match input {
            LoopInput::Keyframe(job) => self.keyframe(*job),
            // A loop this stage closed after local BA's window was taken
            // (the tracker may not have taken it yet) moved those keyframes.
            LoopInput::Refined { poses, loops } => {
                if loops == self.closed {
                    self.refine(&poses);
                }
                None
            }
        }
    }

    /// Local BA moved these keyframes: their poses, and the odometry edges
    /// between two of them, follow.
    fn refine(&mut self, poses: &[(usize, Isometry3<f64>)]) {
        let mut moved = vec![false; self.poses.len()];
        for &(id, p) in poses {
            if let Some(slot) = self.poses.get_mut(id) {
                *slot = p;
                moved[id] = true;
            }
        }
        let odometry = self.edges.iter_mut().filter(|e| !e.is_loop);
        for e in odometry.chain(self.covisibility.iter_mut()) {
            if moved.get(e.from) == Some(&true) && moved.get(e.to) == Some(&true) {
                e.relative = self.poses[e.from].inverse() * self.poses[e.to];
            }
        }
    }

    fn keyframe(&mut self, mut job: LoopJob) -> Option<LoopResult> {
        if job.id != self.keyframes.len() {
            tracing::warn!(
                got = job.id,
                expected = self.keyframes.len(),
                "keyframe out of order; loop closing skips it"
            );
            return None;
        }
        let pose = match &job.odometry {
            Some(e) => self
                .poses
                .get(e.from)
                .map_or(Isometry3::identity(), |p| p * e.relative),
            None => job.pose,
        };
        if let Some(e) = job.odometry {
            self.edges.push(e);
        }
        let hung_from_another = job.odometry.is_some_and(|e| e.from + 1 != job.id);
        self.covisibility.append(&mut job.covisibility);
        self.poses.push(pose);
        self.keyframes.push(job);
        let id = self.keyframes.len() - 1;
        if hung_from_another {
            self.link_to_previous(id);
        }
        let (from, relative, confident) = self.detect(id)?;
        if !self.plausible(from, id, &relative) {
            return None;
        }
        if self.cfg.loop_consistency && !confident {
            let confirmed = self.pending.filter(|&(kf, old, _)| {
                id - kf <= CONFIRM_WITHIN_KEYFRAMES && old.abs_diff(from) <= CONFIRM_NEAR_KEYFRAMES
            });
            let Some((kf, old, first)) = confirmed else {
                self.pending = Some((id, from, relative));
                return None;
            };
            self.pending = None;
            self.edges.push(Edge {
                from: old,
                to: kf,
                relative: first,
                is_loop: true,
            });
        }
        self.edges.push(Edge {
            from,
            to: id,
            relative,
            is_loop: true,
        });
        let graph: Vec<Edge> = self
            .edges
            .iter()
            .chain(&self.covisibility)
            .copied()
            .collect();
        if let Some(optimized) = graph::optimize(&self.poses, &graph) {
            self.poses = optimized;
        }
        self.closed += 1;
        Some(LoopResult {
            corrected: self.poses.clone(),
            from,
            to: id,
        })
    }

    /// Keyframe `id`, tracked against an older keyframe than the one before it,
    /// gets an edge from the one before it measured from the two views
    /// ([`keyframe_link`]), in place of the covisibility edge as tracked
    /// between them where it had one. Measured on 7-Scenes at stride 1, four runs each by
    /// turns: the edge as tracked was up to 7.7 cm off the measured one at the
    /// keyframes that jumped onto a revisit's old points, and the largest step
    /// off the ground truth's jumps went 4.35-5.32 → 3.34 cm raw, 3.54-6.31 →
    /// 3.54-4.78 JPEG.
    fn link_to_previous(&mut self, id: usize) {
        let Some(previous) = id.checked_sub(1) else {
            return;
        };
        let (old, new) = (&self.keyframes[previous], &self.keyframes[id]);
        let Some(relative) = keyframe_link::measured_relative(
            &new.camera,
            &old.view(),
            &new.view(),
            self.cfg.loop_min_inliers,
            None,
        )
        .map(|m| m.newer_in_older) else {
            return;
        };
        // A measurement far from how the tracker saw the step is a wrong
        // RANSAC model, not the tracker's jump: the bounds of a loop's correction.
        let tracked = self.poses[previous].inverse() * self.poses[id];
        let off = tracked.inverse() * relative;
        if off.translation.vector.norm() > self.cfg.loop_max_correction_m
            || off.rotation.angle().to_degrees() > self.cfg.loop_max_correction_deg
        {
            return;
        }
        tracing::debug!(
            keyframe = id,
            off_cm = off.translation.vector.norm() * 100.0,
            "edge from the previous keyframe measured"
        );
        self.covisibility
            .retain(|e| !(e.from == previous && e.to == id));
        self.covisibility.push(Edge {
            from: previous,
            to: id,
            relative,
            is_loop: false,
        });
    }

    /// A loop's correction must be one the path between its keyframes could
    /// have drifted: a large one is a wrong match that PnP happened to support.
    fn plausible(&self, from: usize, to: usize, relative: &Isometry3<f64>) -> bool {
        let path: f64 = self
            .edges
            .iter()
            .filter(|e| !e.is_loop && e.from >= from && e.to <= to)
            .map(|e| e.relative.translation.vector.norm())
            .sum();
        let current = self.poses[from].inverse() * self.poses[to];
        let correction = relative.inverse() * current;
        let metres = correction.translation.vector.norm();
        let degrees = correction.rotation.angle().to_degrees();
        let ok = metres
            <= self.cfg.loop_max_correction_m + self.cfg.loop_max_correction_ratio * path
            && degrees <= self.cfg.loop_max_correction_deg;
        if !ok {
            tracing::info!(
                keyframe = to,
                with = from,
                metres,
                degrees,
                path,
                "loop refused: implausible correction"
            );
        }
        ok
    }

    /// A verified older keyframe seeing the same place as `id`, with the pose
    /// of `id` in its frame.
    fn detect(&self, id: usize) -> Option<(usize, Isometry3<f64>, bool)> {
        if id < self.cfg.loop_min_gap {
            return None;
        }
        let new = &self.keyframes[id];
        let mut candidates: Vec<(usize, f32)> = self.keyframes[..=id - self.cfg.loop_min_gap]
            .iter()
            .enumerate()
            .map(|(i, k)| (i, similarity(&new.thumbnail, &k.thumbnail)))
            .collect();
        candidates.sort_by(|a, b| b.1.total_cmp(&a.1));
        for (cand, sim) in candidates.into_iter().take(CANDIDATES_VERIFIED) {
            if sim < self.cfg.loop_min_similarity {
                break;
            }
            let old = &self.keyframes[cand];
            let depth_sigma_m = (self.cfg.loop_measure == LoopMeasure::FeaturesAndDepth)
                .then_some(LOOP_DEPTH_SIGMA_M);
            let Some(measured) = keyframe_link::measured_relative(
                &new.camera,
                &old.view(),
                &new.view(),
                self.cfg.loop_min_inliers,
                depth_sigma_m,
            ) else {
                continue;
            };
            let inliers = measured.inliers;
            tracing::debug!(
                keyframe = id,
                candidate = cand,
                similarity = sim,
                inliers,
                "loop candidate"
            );
            if (inliers as f64) < self.cfg.loop_min_inlier_ratio * measured.matched as f64 {
                continue;
            }
            let relative = if self.cfg.loop_measure == LoopMeasure::PnpThenIcp {
                let initial = measured.pnp_newer_in_older;
                icp::align(&new.camera, &old.surface, &new.surface, initial, 10)
                    .filter(|r| r.rmse_m < 0.02)
                    .map_or(initial, |r| r.pose)
            } else {
                measured.newer_in_older
            };
            tracing::info!(
                keyframe = id,
                with = cand,
                inliers,
                similarity = sim,
                "loop found"
            );
            let confident = inliers >= self.cfg.loop_confident_inliers;
            return Some((cand, relative, confident));
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// A closer holding a straight 6-keyframe path, 5 cm per keyframe.
    fn closer_on_a_line() -> LoopCloser {
        let mut c = LoopCloser::new(TrackerConfig::default());
        let step = Isometry3::translation(0.05, 0.0, 0.0);
        for i in 0..6 {
            c.poses
                .push(Isometry3::translation(0.05 * i as f64, 0.0, 0.0));
            if i > 0 {
                c.edges.push(Edge {
                    from: i - 1,
                    to: i,
                    relative: step,
                    is_loop: false,
                });
            }
        }
        c
    }

    #[test]
    fn a_keyframe_hung_from_an_older_one_is_linked_to_the_one_before_as_measured() {
        use super::keyframe_link::tests::{two_views, TwoViews};
        let TwoViews {
            camera,
            features: [f0, f1],
            points: [p0, p1],
            newer_in_older: truth,
        } = two_views(150, true);
        let job =
            |id, features: &Features, points: &[Option<Point3<f64>>], odometry, covisibility| {
                LoopJob {
                    id,
                    camera: camera.clone(),
                    features: features.clone(),
                    points: points.to_vec(),
                    surface: Arc::new(Surface {
                        cols: 0,
                        rows: 0,
                        points: Vec::new(),
                        normals: Vec::new(),
                    }),
                    thumbnail: Vec::new(),
                    odometry,
                    covisibility,
                    pose: Isometry3::identity(),
                }
            };
        let edge = |from, to, relative| Edge {
            from,
            to,
            relative,
            is_loop: false,
        };
        // Keyframe 2 is the second view, tracked against keyframe 0's points
        // (a revisit's), which put it 4 cm off where keyframe 1 saw it.
        let jumped = truth * Isometry3::translation(0.04, 0.0, 0.0);
        let mut c = LoopCloser::new(TrackerConfig::default());
        c.process(LoopInput::Keyframe(Box::new(job(
            0,
            &f0,
            &p0,
            None,
            Vec::new(),
        ))));
        let still = edge(0, 1, Isometry3::identity());
        c.process(LoopInput::Keyframe(Box::new(job(
            1,
            &f0,
            &p0,
            Some(still),
            Vec::new(),
        ))));
        let (odometry, covisible) = (edge(0, 2, jumped), edge(1, 2, jumped));
        let newer = job(2, &f1, &p1, Some(odometry), vec![covisible]);
        c.process(LoopInput::Keyframe(Box::new(newer)));
        let links: Vec<&Edge> = c
            .covisibility
            .iter()
            .filter(|e| e.from == 1 && e.to == 2)
            .collect();
        assert_eq!(links.len(), 1, "the edge as tracked is replaced");
        let d = truth.inverse() * links[0].relative;
        assert!(d.translation.vector.norm() < 1e-3, "{d}");
        // The odometry edge stays as tracked: the graph weighs the two.
        assert!(c.edges.iter().any(|e| e.from == 0 && e.to == 2));
    }

    #[test]
    fn a_loop_whose_correction_the_path_cannot_explain_is_refused() {
        let c = closer_on_a_line();
        let current = c.poses[0].inverse() * c.poses[5];
        // 1 cm and 1 degree of drift over 25 cm of path: a real loop.
        let small =
            current * Isometry3::new(Vector3::new(0.01, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.017));
        assert!(c.plausible(0, 5, &small));
        // A match with a view 60 cm away (a repeated texture): refused.
        let far = current * Isometry3::translation(0.6, 0.0, 0.0);
        assert!(!c.plausible(0, 5, &far));
        // Or turned by 40 degrees.
        let turned = current * Isometry3::new(Vector3::zeros(), Vector3::new(0.0, 0.7, 0.0));
        assert!(!c.plausible(0, 5, &turned));
    }

    #[test]
    fn refined_poses_from_before_a_loop_closure_are_dropped() {
        let mut c = closer_on_a_line();
        c.closed = 1;
        let before = c.poses[1];
        let stale = LoopInput::Refined {
            poses: vec![(1, Isometry3::translation(0.3, 0.0, 0.0))],
            loops: 0,
        };
        assert!(c.process(stale).is_none());
        assert_eq!(
            c.poses[1], before,
            "a window taken before the loop would undo it"
        );
        let current = LoopInput::Refined {
            poses: vec![(1, Isometry3::translation(0.06, 0.0, 0.0))],
            loops: 1,
        };
        c.process(current);
        assert_eq!(c.poses[1], Isometry3::translation(0.06, 0.0, 0.0));
    }

    #[test]
    fn refined_poses_rewrite_the_odometry_between_them() {
        let mut c = closer_on_a_line();
        let moved = Isometry3::translation(0.06, 0.01, 0.0);
        c.refine(&[(1, moved), (2, Isometry3::translation(0.11, 0.01, 0.0))]);
        assert_eq!(c.poses[1], moved);
        let e = c
            .edges
            .iter()
            .find(|e| e.from == 1 && e.to == 2)
            .expect("edge");
        assert!((e.relative.translation.vector - Vector3::new(0.05, 0.0, 0.0)).norm() < 1e-12);
        // The edge into the first refined keyframe keeps its measurement.
        let e = c
            .edges
            .iter()
            .find(|e| e.from == 0 && e.to == 1)
            .expect("edge");
        assert!((e.relative.translation.vector.x - 0.05).abs() < 1e-12);
    }
}
