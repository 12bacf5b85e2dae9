//! The mapping stage: labelled scans with their poses into the semantic octree, and the
//! map rebuilt when loop closure moves keyframes.
//!
//! Frames tracked against a keyframe are kept (downsampled, in the camera frame) with their
//! pose relative to that keyframe. An octree cannot take an observation back out (clamped
//! log-odds and a floored class posterior are not invertible), so when keyframes move the
//! tree is cleared and every kept frame re-inserted at its corrected pose, in order.

use nalgebra::Isometry3;

use super::scan::CameraScan;
use crate::localize::trajectory::StampedPose;
use crate::map::{InsertConfig, InsertStats, SemanticMapConfig, SemanticOctree};
use crate::CloudResult;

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
    /// Keep scans to rebuild after loop closure (memory: a few tens of kB per frame).
    pub keep_scans: bool,
}

struct KeptFrame {
    scan: CameraScan,
    pose: FramePose,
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
    frames_inserted: usize,
    rebuilds: usize,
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
            frames_inserted: 0,
            rebuilds: 0,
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

    pub fn kept_bytes(&self) -> usize {
        self.kept.iter().map(|k| k.scan.memory_bytes()).sum()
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
        let world = scan.to_world(&world_from_camera);
        let stats = self.tree.insert_scan(&world, &self.cfg.insert)?;
        self.frames_inserted += 1;
        let points = scan.len();
        if self.cfg.keep_scans && pose.anchor.is_some() {
            self.kept.push(KeptFrame { scan, pose });
        }
        Ok(MapUpdate {
            points,
            stats,
            rebuilt_frames: 0,
        })
    }

    /// Keyframe poses after a loop closure, in keyframe order; rebuilds the map when any
    /// kept frame moves by more than a tenth of a voxel.
    pub fn keyframes_moved(&mut self, poses: &[StampedPose]) -> CloudResult<MapUpdate> {
        let tol = self.tree.resolution_m() * 0.1;
        let mut moved = false;
        for (i, p) in poses.iter().enumerate() {
            if self.keyframes.len() <= i {
                self.keyframes.resize(i + 1, None);
            }
            if let Some(old) = self.keyframes[i] {
                let d = (old.inverse() * p.world_from_camera)
                    .translation
                    .vector
                    .norm();
                moved |= d > tol || (old.rotation.angle_to(&p.world_from_camera.rotation) > 1e-3);
            }
            self.keyframes[i] = Some(p.world_from_camera);
        }
        if !moved || self.kept.is_empty() {
            return Ok(MapUpdate::default());
        }
        self.tree.clear();
        for kept in &self.kept {
            let pose = match kept.pose.anchor {
                Some((k, rel)) => match self.keyframes.get(k).copied().flatten() {
                    Some(kf) => kf * rel,
                    None => kept.pose.world_from_camera,
                },
                None => kept.pose.world_from_camera,
            };
            self.tree
                .insert_scan(&kept.scan.to_world(&pose), &self.cfg.insert)?;
        }
        self.rebuilds += 1;
        tracing::info!(frames = self.kept.len(), "map rebuilt after loop closure");
        Ok(MapUpdate {
            rebuilt_frames: self.kept.len(),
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
        assert_eq!(m.frames_inserted(), 1);
    }
}
