//! Map accuracy against ground truth: the simulator's per-pixel labels, back-projected with
//! the ground-truth poses into voxels of the map's resolution (majority label per voxel),
//! compared with the map's most likely class in the same voxel.

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3};
use serde::Serialize;

use crate::localize::camera::Camera;
use crate::localize::camera::{UndistortGrid, STEP};
use crate::octree::{KeyCoder, VoxelKey};

/// Class votes per voxel from labelled ground truth.
pub struct GroundTruthVoxels {
    coder: KeyCoder,
    classes: usize,
    votes: HashMap<VoxelKey, Vec<u32>>,
}

impl GroundTruthVoxels {
    pub fn new(resolution_m: f64, classes: usize) -> Self {
        Self {
            coder: KeyCoder::new(resolution_m),
            classes,
            votes: HashMap::new(),
        }
    }

    /// One frame: ground-truth labels (full resolution, 255 = none), its depth, and the pose
    /// in the map's world frame.
    pub fn add_frame(
        &mut self,
        cam: &Camera,
        grid: &UndistortGrid,
        depth: &semlink_rgbd::DepthImage,
        labels: &image::GrayImage,
        map_from_camera: &Isometry3<f64>,
        max_depth_m: f64,
    ) {
        let (cols, rows) = grid.size();
        for r in 0..rows.min(depth.height() / STEP) {
            for c in 0..cols.min(depth.width() / STEP) {
                let (u, v) = (c * STEP, r * STEP);
                let raw = depth.get_pixel(u, v).0[0];
                let label = labels.get_pixel(u, v).0[0] as usize;
                let z = f64::from(raw) / cam.depth_scale;
                if raw == 0 || z > max_depth_m || label >= self.classes {
                    continue;
                }
                let (x, y) = grid.ray(c, r);
                let p = map_from_camera * Point3::new(x * z, y * z, z);
                if let Some(key) = self.coder.key_from_point(&p) {
                    let n = self.classes;
                    self.votes.entry(key).or_insert_with(|| vec![0; n])[label] += 1;
                }
            }
        }
    }

    /// Compares with the map: `class_at(key)` is the map's most likely class of an occupied
    /// voxel, `None` where the map has no occupied voxel.
    pub fn compare(&self, class_at: impl Fn(VoxelKey) -> Option<usize>) -> MapAccuracy {
        let mut compared = 0usize;
        let mut correct = 0usize;
        let mut per_class = vec![(0usize, 0usize); self.classes];
        for (key, votes) in &self.votes {
            let Some(pred) = class_at(*key) else { continue };
            let truth = votes
                .iter()
                .enumerate()
                .max_by_key(|(_, v)| **v)
                .map_or(0, |(i, _)| i);
            compared += 1;
            per_class[truth].0 += 1;
            if pred == truth {
                correct += 1;
                per_class[truth].1 += 1;
            }
        }
        MapAccuracy {
            ground_truth_voxels: self.votes.len(),
            compared_voxels: compared,
            voxel_class_accuracy: ratio(correct, compared),
            coverage: ratio(compared, self.votes.len()),
            accuracy_per_class: per_class
                .iter()
                .map(|&(n, ok)| (n > 0).then(|| ratio(ok, n)))
                .collect(),
        }
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct MapAccuracy {
    pub ground_truth_voxels: usize,
    /// Ground-truth voxels the map also holds as occupied.
    pub compared_voxels: usize,
    /// Share of compared voxels whose most likely class is the ground truth's.
    pub voxel_class_accuracy: f64,
    pub coverage: f64,
    /// Per ground-truth class, in class order (`null` where absent).
    pub accuracy_per_class: Vec<Option<f64>>,
}
