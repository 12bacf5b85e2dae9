//! Map points: keyframe keypoints with depth, in world coordinates, shared by
//! every keyframe that sees them (ORB-SLAM's `MapPoint`), and the local map a
//! frame is tracked against: the points seen by the reference keyframe and the
//! keyframes that share the most points with it (its covisibility neighbours),
//! plus the newest keyframes.

use std::collections::HashMap;

use nalgebra::Point3;

use crate::localize::features::Descriptor;

pub struct MapPoint {
    pub position: Point3<f64>,
    /// The descriptors of its newest observations: a point seen from another
    /// side, scale or roll than the keyframe that made it matches the
    /// nearest of them (ORB-SLAM keeps one representative; several are
    /// cheap at this map's size).
    pub descriptors: Vec<Descriptor>,
    pub level: u8,
    /// The keyframe that made it: the point moves with that keyframe when a
    /// loop closure corrects it.
    pub anchor: usize,
    /// `(keyframe, keypoint)` pairs that see it.
    pub observations: Vec<(usize, usize)>,
}

/// Descriptors kept per point.
pub const DESCRIPTORS_PER_POINT: usize = 4;

impl MapPoint {
    /// Adds an observation and its descriptor (the oldest beyond the limit goes).
    pub fn observe(&mut self, keyframe: usize, keypoint: usize, descriptor: Descriptor) {
        self.observations.push((keyframe, keypoint));
        if self.descriptors.len() >= DESCRIPTORS_PER_POINT {
            self.descriptors.remove(0);
        }
        self.descriptors.push(descriptor);
    }

    pub fn distance(&self, d: &Descriptor) -> u32 {
        self.descriptors
            .iter()
            .map(|x| crate::localize::features::hamming(x, d))
            .min()
            .unwrap_or(u32::MAX)
    }
}

#[derive(Default)]
pub struct MapPoints {
    pub points: Vec<MapPoint>,
}

/// How many covisible keyframes, and how many of the newest, make the local map.
const COVISIBLE_KEYFRAMES: usize = 8;
const NEWEST_KEYFRAMES: usize = 3;

impl MapPoints {
    pub fn add(&mut self, point: MapPoint) -> usize {
        self.points.push(point);
        self.points.len() - 1
    }

    /// Keyframes sharing points with `keyframe`, most shared first.
    pub fn covisible(
        &self,
        keyframe_points: &[Option<usize>],
        keyframe: usize,
    ) -> Vec<(usize, usize)> {
        let mut shared: HashMap<usize, usize> = HashMap::new();
        for &id in keyframe_points.iter().flatten() {
            if let Some(p) = self.points.get(id) {
                for &(kf, _) in &p.observations {
                    if kf != keyframe {
                        *shared.entry(kf).or_default() += 1;
                    }
                }
            }
        }
        let mut v: Vec<(usize, usize)> = shared.into_iter().collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        v
    }

    /// The local keyframes of `reference`, given every keyframe's point ids.
    pub fn local_keyframes(&self, point_ids: &[&[Option<usize>]], reference: usize) -> Vec<usize> {
        let mut out = vec![reference];
        if let Some(ids) = point_ids.get(reference) {
            out.extend(
                self.covisible(ids, reference)
                    .into_iter()
                    .take(COVISIBLE_KEYFRAMES)
                    .map(|(kf, _)| kf),
            );
        }
        let n = point_ids.len();
        out.extend(n.saturating_sub(NEWEST_KEYFRAMES)..n);
        out.sort_unstable();
        out.dedup();
        out
    }

    /// Ids of the points the keyframes see, each once.
    pub fn seen_by(&self, point_ids: &[&[Option<usize>]], keyframes: &[usize]) -> Vec<usize> {
        let mut seen = vec![false; self.points.len()];
        let mut out = Vec::new();
        for &kf in keyframes {
            for &id in point_ids
                .get(kf)
                .copied()
                .unwrap_or_default()
                .iter()
                .flatten()
            {
                if id < seen.len() && !seen[id] {
                    seen[id] = true;
                    out.push(id);
                }
            }
        }
        out
    }
}
