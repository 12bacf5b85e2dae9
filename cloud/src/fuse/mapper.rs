//! The mapping stage: labelled scans with their poses into the semantic octree, and the
//! map corrected when loop closure moves keyframes.
//!
//! Frames tracked against a keyframe are kept (downsampled, in the camera frame) with their
//! pose relative to that keyframe. An octree cannot take an observation back out (clamped
//! log-odds and a floored class posterior are not invertible), so a correction goes back
//! to the last checkpoint before the first kept frame that moved and re-inserts the frames
//! from there, in order, at their corrected poses: the same map as rebuilding everything,
//! at the cost of the moved part. A pose graph leaves the keyframes before a loop's old
//! end where they were, so that part is usually all that is re-fused.

use nalgebra::Isometry3;

use super::scan::CameraScan;
use crate::localize::trajectory::StampedPose;
use crate::octree::{InsertConfig, InsertStats, MapCheckpoint, SemanticMapConfig, SemanticOctree};
use crate::CloudResult;

/// Kept frames between two map checkpoints, at first; the spacing doubles each time
/// [`MAX_MAP_CHECKPOINTS`] would be passed, so a long run holds a bounded number.
pub const CHECKPOINT_EVERY_FRAMES: usize = 16;
/// Checkpoints (each a copy of the map) held at most ...
pub const MAX_MAP_CHECKPOINTS: usize = 12;
/// ... and the memory they may take together: a large map keeps fewer, farther apart.
pub const MAX_CHECKPOINT_BYTES: usize = 256 << 20;

/// Where a frame is: its pose, and the keyframe it was tracked against (when the poses come
/// from the tracker; ground-truth poses never move).
#[derive(Debug, Clone, Copy)]
pub struct FramePose {
    pub world_from_camera: Isometry3<f64>,
    /// Keyframe index and `keyframe_from_camera`.
    pub anchor: Option<(usize, Isometry3<f64>)>,
}

#[derive(Debug, Clone)]
pub struct MapperConfig {
    pub map: SemanticMapConfig,
    pub insert: InsertConfig,
    /// Keep scans to correct the map after loop closure (memory: a few tens of kB per
    /// frame, plus the checkpoints).
    pub keep_scans: bool,
}

struct KeptFrame {
    scan: CameraScan,
    /// Keyframe index and `keyframe_from_camera`.
    anchor: (usize, Isometry3<f64>),
    /// Where its points are in the map now.
    inserted_at: Isometry3<f64>,
}

/// What one insertion did.
#[derive(Debug, Clone, Copy, Default)]
pub struct MapUpdate {
    pub points: usize,
    pub stats: InsertStats,
    /// Frames re-inserted because keyframes moved (0 normally).
    pub rebuilt_frames: usize,
}

pub struct Mapper {
    cfg: MapperConfig,
    tree: SemanticOctree,
    keyframes: Vec<Option<Isometry3<f64>>>,
    kept: Vec<KeptFrame>,
    /// `(k, map)`: the map as it was with the first `k` kept frames in it; ascending `k`.
    checkpoints: Vec<(usize, MapCheckpoint)>,
    checkpoint_every: usize,
    /// The map has changed since the newest checkpoint in a way no kept frame can
    /// replay (a saved map loaded, an unkept frame): checkpoint before the next kept one.
    needs_checkpoint: bool,
    frames_inserted: usize,
    rebuilds: usize,
    reinserted_frames: usize,
    /// What full rebuilds would have re-inserted: the kept frames at each correction.
    full_rebuild_frames: usize,
    correction_s: f64,
}

impl Mapper {
    pub fn new(cfg: MapperConfig) -> CloudResult<Self> {
        let tree = SemanticOctree::new(cfg.map.clone())?;
        Ok(Self::with_tree(cfg, tree))
    }

    /// Continues a saved map.
    pub fn with_tree(cfg: MapperConfig, tree: SemanticOctree) -> Self {
        Self {
            cfg,
            tree,
            keyframes: Vec::new(),
            kept: Vec::new(),
            checkpoints: Vec::new(),
            checkpoint_every: CHECKPOINT_EVERY_FRAMES,
            needs_checkpoint: true,
            frames_inserted: 0,
            rebuilds: 0,
            reinserted_frames: 0,
            full_rebuild_frames: 0,
            correction_s: 0.0,
        }
    }

    pub fn tree(&self) -> &SemanticOctree {
        &self.tree
    }

    pub fn frames_inserted(&self) -> usize {
        self.frames_inserted
    }

    pub fn rebuilds(&self) -> usize {
        self.rebuilds
    }

    /// Frames re-inserted by all corrections together.
    pub fn reinserted_frames(&self) -> usize {
        self.reinserted_frames
    }

    /// Frames a rebuild of the whole map at each correction would have re-inserted.
    pub fn full_rebuild_frames(&self) -> usize {
        self.full_rebuild_frames
    }

    /// Seconds spent correcting the map, all corrections together.
    pub fn correction_seconds(&self) -> f64 {
        self.correction_s
    }

    /// Kept scans and checkpoints.
    pub fn kept_bytes(&self) -> usize {
        let scans: usize = self.kept.iter().map(|k| k.scan.memory_bytes()).sum();
        let checkpoints: usize = self.checkpoints.iter().map(|(_, c)| c.memory_bytes()).sum();
        scans + checkpoints
    }

    pub fn checkpoints(&self) -> usize {
        self.checkpoints.len()
    }

    pub fn insert(&mut self, scan: CameraScan, pose: FramePose) -> CloudResult<MapUpdate> {
        let mut world_from_camera = pose.world_from_camera;
        if let Some((k, keyframe_from_camera)) = pose.anchor {
            if self.keyframes.len() <= k {
                self.keyframes.resize(k + 1, None);
            }
            match self.keyframes[k] {
                // A keyframe already seen: place the frame through its current pose, which
                // the tracker also does.
                Some(kf) => world_from_camera = kf * keyframe_from_camera,
                None => {
                    self.keyframes[k] =
                        Some(pose.world_from_camera * keyframe_from_camera.inverse())
                }
            }
        }
        let kept = pose.anchor.filter(|_| self.cfg.keep_scans);
        if kept.is_some() && self.needs_checkpoint {
            self.checkpoints
                .push((self.kept.len(), self.tree.checkpoint()));
            self.needs_checkpoint = false;
        }
        let world = scan.to_world(&world_from_camera);
        let stats = self.tree.insert_scan(&world, &self.cfg.insert)?;
        self.frames_inserted += 1;
        let points = scan.len();
        match kept {
            Some(anchor) => {
                self.kept.push(KeptFrame {
                    scan,
                    anchor,
                    inserted_at: world_from_camera,
                });
                self.schedule_checkpoint(self.kept.len());
            }
            // A frame that is not kept cannot be re-inserted: no correction may go back
            // past it.
            None if self.cfg.keep_scans => {
                self.checkpoints.clear();
                self.needs_checkpoint = true;
            }
            None => {}
        }
        Ok(MapUpdate {
            points,
            stats,
            rebuilt_frames: 0,
        })
    }

    /// With the first `k` kept frames in the map: a checkpoint after every
    /// `checkpoint_every`-th; past [`MAX_MAP_CHECKPOINTS`] or [`MAX_CHECKPOINT_BYTES`],
    /// every other one goes (the first stays) and the spacing doubles.
    fn schedule_checkpoint(&mut self, k: usize) {
        if !k.is_multiple_of(self.checkpoint_every)
            || self.checkpoints.last().is_some_and(|(at, _)| *at >= k)
        {
            return;
        }
        let held: usize = self.checkpoints.iter().map(|(_, c)| c.memory_bytes()).sum();
        let full = self.checkpoints.len() >= MAX_MAP_CHECKPOINTS
            || held + self.tree.memory_bytes() > MAX_CHECKPOINT_BYTES;
        if full && self.checkpoints.len() > 1 {
            let every = self.checkpoint_every * 2;
            let first = self.checkpoints.first().map(|(at, _)| *at);
            self.checkpoints
                .retain(|(at, _)| Some(*at) == first || at.is_multiple_of(every));
            self.checkpoint_every = every;
            if !k.is_multiple_of(every) {
                return;
            }
        }
        self.checkpoints.push((k, self.tree.checkpoint()));
    }

    /// Where a kept frame belongs now.
    fn corrected(&self, kept: &KeptFrame) -> Isometry3<f64> {
        let (k, rel) = kept.anchor;
        match self.keyframes.get(k).copied().flatten() {
            Some(kf) => kf * rel,
            None => kept.inserted_at,
        }
    }

    /// Keyframe poses after a loop closure, in keyframe order; corrects the map from the
    /// first kept frame that moves by more than a tenth of a voxel.
    pub fn keyframes_moved(&mut self, poses: &[StampedPose]) -> CloudResult<MapUpdate> {
        for (i, p) in poses.iter().enumerate() {
            if self.keyframes.len() <= i {
                self.keyframes.resize(i + 1, None);
            }
            self.keyframes[i] = Some(p.world_from_camera);
        }
        let tol = self.tree.resolution_m() * 0.1;
        let first_moved = self.kept.iter().position(|kept| {
            let now = self.corrected(kept);
            let d = (kept.inserted_at.inverse() * now).translation.vector.norm();
            d > tol || kept.inserted_at.rotation.angle_to(&now.rotation) > 1e-3
        });
        let Some(first_moved) = first_moved else {
            return Ok(MapUpdate::default());
        };
        let started = std::time::Instant::now();
        let from = match self
            .checkpoints
            .iter()
            .rposition(|(at, _)| *at <= first_moved)
        {
            Some(c) => {
                self.checkpoints.truncate(c + 1);
                let (at, checkpoint) = &self.checkpoints[c];
                self.tree.restore(checkpoint);
                *at
            }
            // An unkept frame came after the moved one: the map cannot go back past it.
            None => {
                tracing::warn!(
                    "loop closure moved frames from before an unkept one: map not corrected"
                );
                return Ok(MapUpdate::default());
            }
        };
        for i in from..self.kept.len() {
            let pose = self.corrected(&self.kept[i]);
            let world = self.kept[i].scan.to_world(&pose);
            self.tree.insert_scan(&world, &self.cfg.insert)?;
            self.kept[i].inserted_at = pose;
            self.schedule_checkpoint(i + 1);
        }
        let rebuilt = self.kept.len() - from;
        self.rebuilds += 1;
        self.reinserted_frames += rebuilt;
        self.full_rebuild_frames += self.kept.len();
        self.correction_s += started.elapsed().as_secs_f64();
        tracing::info!(
            frames = rebuilt,
            kept = self.kept.len(),
            "map corrected after loop closure"
        );
        Ok(MapUpdate {
            rebuilt_frames: rebuilt,
            ..MapUpdate::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3, UnitQuaternion};

    fn wall_scan(stamp_ns: u64) -> CameraScan {
        // A 1 m x 1 m patch 2 m in front of the camera, all class 1.
        let mut points_in_camera = Vec::new();
        let mut probs = Vec::new();
        for i in 0..10 {
            for j in 0..10 {
                points_in_camera.push([-0.5 + i as f32 * 0.1, -0.5 + j as f32 * 0.1, 2.0]);
                probs.extend([10u8, 245]);
            }
        }
        CameraScan {
            stamp_ns,
            classes: 2,
            points_in_camera,
            probs,
        }
    }

    fn mapper() -> Mapper {
        let cfg = MapperConfig {
            map: SemanticMapConfig::new(0.1, 2),
            insert: InsertConfig::default(),
            keep_scans: true,
        };
        Mapper::new(cfg).expect("mapper")
    }

    fn occupied_class(m: &Mapper, p: Point3<f64>) -> Option<u16> {
        let v = m.tree().query(&p)?;
        v.occupied.then_some(v.class.map(|c| c.0)).flatten()
    }

    #[test]
    fn a_moved_keyframe_moves_its_frames_in_the_map() {
        let mut m = mapper();
        let identity = Isometry3::identity();
        m.insert(
            wall_scan(1),
            FramePose {
                world_from_camera: identity,
                anchor: Some((0, identity)),
            },
        )
        .expect("insert");
        assert_eq!(occupied_class(&m, Point3::new(0.0, 0.0, 2.0)), Some(1));
        assert_eq!(occupied_class(&m, Point3::new(1.0, 0.0, 2.0)), None);
        // Loop closure: keyframe 0 is really 1 m to the right.
        let moved =
            Isometry3::from_parts(Translation3::new(1.0, 0.0, 0.0), UnitQuaternion::identity());
        let u = m
            .keyframes_moved(&[StampedPose {
                stamp_ns: 1,
                world_from_camera: moved,
            }])
            .expect("rebuild");
        assert_eq!(u.rebuilt_frames, 1);
        assert_eq!(m.rebuilds(), 1);
        assert_eq!(occupied_class(&m, Point3::new(1.0, 0.0, 2.0)), Some(1));
        assert_eq!(occupied_class(&m, Point3::new(-0.45, 0.0, 2.0)), None);
        // The same poses again change nothing.
        let again = m
            .keyframes_moved(&[StampedPose {
                stamp_ns: 1,
                world_from_camera: moved,
            }])
            .expect("no-op");
        assert_eq!(again.rebuilt_frames, 0);
    }

    fn shifted(x: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(x, 0.0, 0.0), UnitQuaternion::identity())
    }

    /// 40 frames, 8 per keyframe, each 2 cm to the right of the one before.
    fn frames() -> Vec<(CameraScan, FramePose)> {
        (0..40)
            .map(|i| {
                let k = i / 8;
                let keyframe = shifted(k as f64 * 0.16);
                let rel = shifted((i % 8) as f64 * 0.02);
                let pose = FramePose {
                    world_from_camera: keyframe * rel,
                    anchor: Some((k, rel)),
                };
                (wall_scan(i as u64 + 1), pose)
            })
            .collect()
    }

    #[test]
    fn a_correction_fuses_again_only_from_the_checkpoint_before_the_first_moved_frame() {
        let mut m = mapper();
        for (scan, pose) in frames() {
            m.insert(scan, pose).expect("insert");
        }
        assert_eq!(m.checkpoints(), 3, "at 0, 16 and 32 kept frames");
        // Keyframes 3 and 4 (frames 24..40) move 30 cm up.
        let mut keyframes: Vec<StampedPose> = (0..5)
            .map(|k| StampedPose {
                stamp_ns: k as u64 * 8 + 1,
                world_from_camera: shifted(k as f64 * 0.16),
            })
            .collect();
        for kf in &mut keyframes[3..] {
            kf.world_from_camera.translation.vector.y += 0.3;
        }
        let u = m.keyframes_moved(&keyframes).expect("correct");
        assert_eq!(
            u.rebuilt_frames, 24,
            "from the checkpoint at 16, not all 40"
        );
        // The same map as inserting every frame at its corrected pose.
        let mut fresh = mapper();
        for (scan, mut pose) in frames() {
            let (k, rel) = pose.anchor.expect("anchored");
            pose.world_from_camera = keyframes[k].world_from_camera * rel;
            fresh.insert(scan, pose).expect("insert");
        }
        assert!(
            *m.tree() == *fresh.tree(),
            "corrected map differs from a rebuild"
        );
        // A second correction moving only keyframe 4 starts from the checkpoint at 32.
        keyframes[4].world_from_camera.translation.vector.z += 0.2;
        let u = m.keyframes_moved(&keyframes).expect("correct");
        assert_eq!(u.rebuilt_frames, 8);
        assert_eq!(m.reinserted_frames(), 32);
    }

    #[test]
    fn checkpoints_stay_bounded_on_a_long_run() {
        let mut m = mapper();
        let identity = Isometry3::identity();
        for i in 0..2000u64 {
            let pose = FramePose {
                world_from_camera: identity,
                anchor: Some(((i / 10) as usize, identity)),
            };
            m.insert(wall_scan(i + 1), pose).expect("insert");
            assert!(m.checkpoints() <= MAX_MAP_CHECKPOINTS);
        }
        assert!(m.checkpoints() >= MAX_MAP_CHECKPOINTS / 2);
    }

    #[test]
    fn ground_truth_poses_are_never_kept_for_rebuilds() {
        let mut m = mapper();
        m.insert(
            wall_scan(1),
            FramePose {
                world_from_camera: Isometry3::identity(),
                anchor: None,
            },
        )
        .expect("insert");
        assert_eq!(m.kept_bytes(), 0);
        assert_eq!(m.checkpoints(), 0, "nothing to go back to");
        assert_eq!(m.frames_inserted(), 1);
    }
}
