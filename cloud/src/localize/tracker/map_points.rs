//! Map points: keyframe keypoints with depth, in world coordinates, shared by
//! every keyframe that sees them (ORB-SLAM's `MapPoint`), and the local map a
//! frame is tracked against: the points seen by the reference keyframe and the
//! keyframes that share the most points with it (its covisibility neighbours),
//! plus the newest keyframes.

use std::collections::HashMap;

use nalgebra::Point3;

use crate::localize::descriptor_match::{hamming, Descriptor};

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

    // Inlined into the matching loops, which are compiled with popcnt
    // (`descriptor_match::with_popcnt`).
    #[inline(always)]
    pub fn distance(&self, d: &Descriptor) -> u32 {
        self.descriptors
            .iter()
            .map(|x| hamming(x, d))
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

    /// The local keyframes of `reference`, given every keyframe's point ids and
    /// the loops closed (`(old, new)` keyframe pairs): a keyframe a loop joined to
    /// one of them brings itself and its covisible keyframes in. A loop closure
    /// corrects poses but shares no points between the two ends (ORB-SLAM fuses
    /// them); without this the frames after a revisit kept tracking against the
    /// newest keyframes' own points and made a new keyframe for every old one
    /// (7-Scenes played 3 times over, JPEG: 72 keyframes every pass).
    pub fn local_keyframes(
        &self,
        point_ids: &[&[Option<usize>]],
        reference: usize,
        loops: &[(usize, usize)],
    ) -> Vec<usize> {
        let covisible = |kf: usize| {
            point_ids.get(kf).map_or_else(Vec::new, |ids| {
                self.covisible(ids, kf)
                    .into_iter()
                    .take(COVISIBLE_KEYFRAMES)
                    .map(|(k, _)| k)
                    .collect()
            })
        };
        let mut out = vec![reference];
        out.extend(covisible(reference));
        let n = point_ids.len();
        out.extend(n.saturating_sub(NEWEST_KEYFRAMES)..n);
        let mut joined = Vec::new();
        for &(old, new) in loops {
            for (a, b) in [(old, new), (new, old)] {
                if out.contains(&a) && !out.contains(&b) && !joined.contains(&b) && b < n {
                    joined.push(b);
                }
            }
        }
        for kf in joined {
            out.push(kf);
            out.extend(covisible(kf));
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` keyframes along a path, each sharing 10 points with the next: keyframe
    /// `k` sees points `10k..10k+20`.
    fn path(n: usize) -> (MapPoints, Vec<Vec<Option<usize>>>) {
        let mut map = MapPoints::default();
        for _ in 0..10 * (n + 1) {
            map.add(MapPoint {
                position: Point3::origin(),
                descriptors: Vec::new(),
                level: 0,
                anchor: 0,
                observations: Vec::new(),
            });
        }
        let mut ids = Vec::new();
        for kf in 0..n {
            let seen: Vec<Option<usize>> = (10 * kf..10 * kf + 20).map(Some).collect();
            for (k, id) in seen.iter().enumerate() {
                map.points[id.expect("id")].observations.push((kf, k));
            }
            ids.push(seen);
        }
        (map, ids)
    }

    #[test]
    fn a_closed_loop_brings_the_old_keyframes_into_the_local_map() {
        let (map, ids) = path(20);
        let refs: Vec<&[Option<usize>]> = ids.iter().map(Vec::as_slice).collect();
        // Without a loop: the reference, its covisible neighbours, the 3 newest.
        assert_eq!(map.local_keyframes(&refs, 19, &[]), vec![17, 18, 19]);
        // Keyframe 19 closed a loop with keyframe 2: 2 and its neighbours join,
        // so the next frames match the old points instead of making new ones.
        assert_eq!(
            map.local_keyframes(&refs, 19, &[(2, 19)]),
            vec![1, 2, 3, 17, 18, 19]
        );
        // Seen from the old end too.
        assert_eq!(
            map.local_keyframes(&refs, 2, &[(2, 12)]),
            vec![1, 2, 3, 11, 12, 13, 17, 18, 19]
        );
        // A loop between two keyframes that are not local adds nothing.
        assert_eq!(map.local_keyframes(&refs, 19, &[(0, 9)]), vec![17, 18, 19]);
    }
}
