//! Loop closing, ORB-SLAM's `LoopClosing` role, as a stage of its own so that
//! it runs beside tracking instead of inside a frame: keyframes come in as
//! [`LoopJob`]s, loop candidates are ranked by the thumbnail descriptor (at
//! least `loop_min_gap` keyframes old), verified by PnP and refined by ICP,
//! then every keyframe pose is optimized in its own copy of the pose graph
//! and sent back as a [`LoopResult`].

use nalgebra::{Isometry3, Point3};

use super::relocalize::similarity;
use super::{pnp_verify, TrackerConfig};
use crate::localize::camera::Camera;
use crate::localize::features::{CvResult, Features, Matcher};
use crate::localize::graph::{self, Edge};
use crate::localize::icp::{self, Surface};

/// A new keyframe, as the tracker made it.
pub struct LoopJob {
    pub(super) id: usize,
    pub(super) camera: Camera,
    pub(super) features: Features,
    pub(super) points: Vec<Option<Point3<f64>>>,
    pub(super) surface: Surface,
    pub(super) thumbnail: Vec<f32>,
    /// From the keyframe it was tracked against (none for the first).
    pub(super) odometry: Option<Edge>,
}

/// Optimized poses of keyframes `0..corrected.len()` after a loop `from → to`.
pub struct LoopResult {
    pub(super) corrected: Vec<Isometry3<f64>>,
    pub from: usize,
    pub to: usize,
}

pub struct LoopCloser {
    cfg: TrackerConfig,
    matcher: Matcher,
    keyframes: Vec<LoopJob>,
    /// This stage's own keyframe poses: chained from odometry, then optimized.
    poses: Vec<Isometry3<f64>>,
    edges: Vec<Edge>,
}

impl LoopCloser {
    pub fn new(cfg: TrackerConfig) -> CvResult<Self> {
        Ok(Self {
            cfg,
            matcher: Matcher::new()?,
            keyframes: Vec::new(),
            poses: Vec::new(),
            edges: Vec::new(),
        })
    }

    pub fn process(&mut self, job: LoopJob) -> Option<LoopResult> {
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
            None => Isometry3::identity(),
        };
        if let Some(e) = job.odometry {
            self.edges.push(e);
        }
        self.poses.push(pose);
        self.keyframes.push(job);
        let id = self.keyframes.len() - 1;
        let (from, relative) = self.detect(id)?;
        self.edges.push(Edge {
            from,
            to: id,
            relative,
            is_loop: true,
        });
        if let Some(optimized) = graph::optimize(&self.poses, &self.edges) {
            self.poses = optimized;
        }
        Some(LoopResult {
            corrected: self.poses.clone(),
            from,
            to: id,
        })
    }

    /// A verified older keyframe seeing the same place as `id`, with the pose
    /// of `id` in its frame.
    fn detect(&self, id: usize) -> Option<(usize, Isometry3<f64>)> {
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
        for (cand, sim) in candidates.into_iter().take(3) {
            if sim < self.cfg.loop_min_similarity {
                break;
            }
            let old = &self.keyframes[cand];
            let Some((cur_from_ref, inliers)) = pnp_verify(
                &self.matcher,
                &new.camera,
                &old.features,
                &old.points,
                &new.features,
            ) else {
                continue;
            };
            tracing::debug!(
                keyframe = id,
                candidate = cand,
                similarity = sim,
                inliers,
                "loop candidate"
            );
            if inliers < self.cfg.loop_min_inliers {
                continue;
            }
            let initial = cur_from_ref.inverse();
            let relative = icp::align(&new.camera, &old.surface, &new.surface, initial, 10)
                .filter(|r| r.rmse_m < 0.02)
                .map_or(initial, |r| r.pose);
            tracing::info!(
                keyframe = id,
                with = cand,
                inliers,
                similarity = sim,
                "loop found"
            );
            return Some((cand, relative));
        }
        None
    }
}
