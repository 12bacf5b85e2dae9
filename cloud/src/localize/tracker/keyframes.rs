//! Keyframes and their map points: inserting one (its matches join their
//! points, its other keypoints with depth make new ones), the local BA window
//! it starts, and taking the results of local BA and loop closing back.

use std::sync::Arc;

use nalgebra::{Isometry3, Point3, Vector3};

use super::local_ba::{BaJob, BaObservation, BaResult, WINDOW_KEYFRAMES};
use super::map_points::MapPoint;
use super::{FrameData, Keyframe, LoopInput, LoopJob, LoopResult, Tracker};
use crate::localize::camera::Pinhole;
use crate::localize::graph::Edge;

/// The most local BA may move a keyframe.
const MAX_BA_MOVE_M: f64 = 0.10;
const MAX_BA_MOVE_DEG: f64 = 5.0;

impl Tracker {
    /// A new keyframe at the frame, with its odometry edge; it becomes the reference.
    pub(super) fn insert_keyframe(
        &mut self,
        stamp: u64,
        reference: usize,
        relative: Isometry3<f64>,
        data: FrameData,
        matches: &[(usize, usize)],
    ) -> usize {
        let pose = self.keyframes[reference].pose * relative;
        let odometry = Edge {
            from: reference,
            to: self.keyframes.len(),
            relative,
            is_loop: false,
        };
        let id = self.add_keyframe(stamp, pose, data, matches, Some(odometry));
        self.reference = id;
        self.last_relative = Isometry3::identity();
        self.ba_wanted = self.cfg.local_ba;
        id
    }

    pub(super) fn add_keyframe(
        &mut self,
        stamp_ns: u64,
        pose: Isometry3<f64>,
        data: FrameData,
        matches: &[(usize, usize)],
        odometry: Option<Edge>,
    ) -> usize {
        let id = self.keyframes.len();
        let mut point_ids = vec![None; data.features.len()];
        for &(point, k) in matches {
            if let (Some(slot), Some(p)) = (point_ids.get_mut(k), self.map.points.get_mut(point)) {
                *slot = Some(point);
                p.observe(id, k, data.features.bits[k]);
            }
        }
        for (k, slot) in point_ids.iter_mut().enumerate() {
            if let (None, Some(p)) = (*slot, data.points[k]) {
                *slot = Some(self.map.add(MapPoint {
                    position: pose * p,
                    descriptors: vec![data.features.bits[k]],
                    level: data.features.levels[k],
                    anchor: id,
                    observations: vec![(id, k)],
                }));
            }
        }
        if self.cfg.loop_closure {
            if let Some((camera, _)) = &self.camera {
                let covisibility =
                    self.covisibility_edges(id, &pose, &point_ids, odometry.as_ref());
                self.loop_jobs.push(LoopInput::Keyframe(Box::new(LoopJob {
                    id,
                    camera: camera.clone(),
                    features: data.features.clone(),
                    points: data.points.clone(),
                    surface: Arc::clone(&data.surface),
                    thumbnail: data.thumbnail.get().to_vec(),
                    odometry,
                    covisibility,
                    pose,
                })));
            }
        }
        self.keyframes.push(Keyframe {
            stamp_ns,
            pose,
            features: data.features,
            undistorted: data.undistorted,
            points: data.points,
            point_ids,
            surface: data.surface,
            thumbnail: data.thumbnail.into_vec(),
            reference_inliers: 0,
        });
        id
    }

    /// Edges to the older keyframes seeing at least
    /// `covisibility_edge_min_shared` of keyframe `id`'s points, other than the
    /// one its odometry edge comes from: their relative poses as tracked now.
    fn covisibility_edges(
        &self,
        id: usize,
        pose: &Isometry3<f64>,
        point_ids: &[Option<usize>],
        odometry: Option<&Edge>,
    ) -> Vec<Edge> {
        let min_shared = self.cfg.covisibility_edge_min_shared;
        if min_shared == 0 {
            return Vec::new();
        }
        self.map
            .covisible(point_ids, id)
            .into_iter()
            .filter(|&(kf, n)| n >= min_shared && odometry.is_none_or(|e| e.from != kf))
            .filter_map(|(kf, _)| {
                Some(Edge {
                    from: kf,
                    to: id,
                    relative: self.keyframes.get(kf)?.pose.inverse() * pose,
                    is_loop: false,
                })
            })
            .collect()
    }

    /// The newest keyframes and every point they see, the other keyframes
    /// seeing those points fixed.
    pub(super) fn ba_window(&self) -> Option<BaJob> {
        let (camera, _) = self.camera.as_ref()?;
        let cam = Pinhole::of(camera);
        let n = self.keyframes.len();
        if n < 3 {
            return None;
        }
        let window: Vec<usize> = (n.saturating_sub(WINDOW_KEYFRAMES)..n).collect();
        let refs: Vec<&[Option<usize>]> = self
            .keyframes
            .iter()
            .map(|k| k.point_ids.as_slice())
            .collect();
        let ids = self.map.seen_by(&refs, &window);
        let mut in_job = vec![false; n];
        for &kf in &window {
            in_job[kf] = true;
        }
        let mut keyframes: Vec<(usize, Isometry3<f64>, bool)> = window
            .iter()
            // The oldest of the window anchors the gauge when no other keyframe does.
            .map(|&kf| (kf, self.keyframes[kf].pose, kf == 0))
            .collect();
        let mut observations = Vec::new();
        for &id in &ids {
            for &(kf, k) in &self.map.points[id].observations {
                let key = &self.keyframes[kf];
                let (Some(p), Some(px)) =
                    (key.points.get(k).copied().flatten(), key.undistorted.get(k))
                else {
                    continue;
                };
                if !in_job[kf] {
                    in_job[kf] = true;
                    keyframes.push((kf, key.pose, true));
                }
                observations.push(BaObservation {
                    keyframe: kf,
                    keypoint: k,
                    point: id,
                    measurement: Vector3::new(px.x, px.y, cam.right(px.x, p.z)),
                    level: key.features.levels[k],
                });
            }
        }
        if !keyframes.iter().any(|k| k.2) {
            keyframes[0].2 = true;
        }
        Some(BaJob {
            camera: cam,
            keyframes,
            points: ids
                .iter()
                .map(|&id| (id, self.map.points[id].position))
                .collect(),
            observations,
            newest: n - 1,
            loops: self.loops_closed(),
        })
    }

    /// Takes local BA's keyframes and points; keyframes (and their points)
    /// made since the job move with its newest keyframe. The refined poses go
    /// on to loop closing, whose pose graph would otherwise undo them.
    pub fn apply_ba(&mut self, result: BaResult) {
        let Some(old_newest) = self.keyframes.get(result.newest).map(|k| k.pose) else {
            return;
        };
        if result.loops != self.loops_closed() {
            tracing::debug!(
                newest = result.newest,
                "local BA result dropped: a loop closed since its window was taken"
            );
            return;
        }
        // A window BA refines; one that moves a keyframe far has diverged.
        let diverged = result.keyframes.iter().any(|(kf, pose)| {
            self.keyframes.get(*kf).is_none_or(|k| {
                let d = k.pose.inverse() * pose;
                !d.translation.vector.norm().is_finite()
                    || d.translation.vector.norm() > MAX_BA_MOVE_M
                    || d.rotation.angle().to_degrees() > MAX_BA_MOVE_DEG
            })
        });
        if diverged {
            tracing::warn!(
                newest = result.newest,
                "local BA result refused: a keyframe moved too far"
            );
            return;
        }
        for &(kf, pose) in &result.keyframes {
            if let Some(k) = self.keyframes.get_mut(kf) {
                k.pose = pose;
            }
        }
        let shift = self.keyframes[result.newest].pose * old_newest.inverse();
        for k in &mut self.keyframes[result.newest + 1..] {
            k.pose = shift * k.pose;
        }
        for &(id, p) in &result.points {
            if let Some(point) = self.map.points.get_mut(id) {
                point.position = p;
            }
        }
        for point in &mut self.map.points {
            if point.anchor > result.newest {
                point.position = shift * point.position;
            }
        }
        for &(kf, k, id) in &result.outliers {
            if let Some(point) = self.map.points.get_mut(id) {
                point.observations.retain(|&o| o != (kf, k));
            }
            if let Some(slot) = self
                .keyframes
                .get_mut(kf)
                .and_then(|key| key.point_ids.get_mut(k))
            {
                *slot = None;
            }
        }
        if self.cfg.loop_closure {
            self.loop_jobs.push(LoopInput::Refined {
                poses: result.keyframes,
                loops: result.loops,
            });
        }
    }

    /// Takes the loop closer's optimized keyframe poses; keyframes made since
    /// it started move with the last one it optimized, and every map point
    /// with the keyframe that made it.
    pub fn apply_loop(&mut self, result: LoopResult) {
        let n = result.corrected.len().min(self.keyframes.len());
        if n == 0 {
            return;
        }
        let before: Vec<Isometry3<f64>> = self.keyframes.iter().map(|k| k.pose).collect();
        for (k, p) in self.keyframes.iter_mut().zip(&result.corrected) {
            k.pose = *p;
        }
        let shift = self.keyframes[n - 1].pose * before[n - 1].inverse();
        for k in &mut self.keyframes[n..] {
            k.pose = shift * k.pose;
        }
        for point in &mut self.map.points {
            if let (Some(old), Some(new)) =
                (before.get(point.anchor), self.keyframes.get(point.anchor))
            {
                let moved: Point3<f64> = new.pose * (old.inverse() * point.position);
                point.position = moved;
            }
        }
        self.loop_links.push((result.from, result.to));
        tracing::info!(
            keyframe = result.to,
            with = result.from,
            "loop closed: keyframe poses updated"
        );
    }
}
