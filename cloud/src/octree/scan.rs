//! What a scan insertion takes and reports.

use nalgebra::Point3;
use serde::Serialize;

use super::update::UpdateConfig;

/// One labelled depth frame in the world frame: the camera centre, the
/// back-projected points and, per point, `n_classes` class probabilities
/// (row-major: point `i`'s are `class_probs[i * n .. (i + 1) * n]`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LabelledScan {
    pub origin_in_world: Point3<f64>,
    pub points_in_world: Vec<Point3<f32>>,
    pub class_probs: Vec<f32>,
}

/// How a scan is inserted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InsertConfig {
    /// Cast rays to clear free space (OctoMap's behaviour; most of the cost).
    pub free_space: bool,
    /// End points farther than this only clear free space up to it; `None`: no limit.
    pub max_range_m: Option<f64>,
    /// Threads for ray casting (rayon's pool); 1 = the calling thread only,
    /// 0 = all of the pool's. The tree itself is updated on the calling thread.
    pub threads: usize,
}

impl Default for InsertConfig {
    fn default() -> Self {
        Self {
            free_space: true,
            max_range_m: Some(5.0),
            threads: 1,
        }
    }
}

impl InsertConfig {
    pub(crate) fn update_config(&self) -> UpdateConfig {
        UpdateConfig {
            free_space: self.free_space,
            max_range_m: self.max_range_m,
            threads: self.threads,
        }
    }
}

/// What an insertion did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct InsertStats {
    pub points: usize,
    /// End points beyond the maximum range (free space only).
    pub out_of_range: usize,
    /// End points outside the tree's extent (dropped).
    pub out_of_tree: usize,
    pub occupied_cells: usize,
    pub free_cells: usize,
    /// Phase one: collecting the cells (ray casting).
    pub keys_s: f64,
    /// Phase two: updating the tree.
    pub update_s: f64,
}

impl InsertStats {
    pub fn total_s(&self) -> f64 {
        self.keys_s + self.update_s
    }

    pub fn add(&mut self, o: &Self) {
        self.points += o.points;
        self.out_of_range += o.out_of_range;
        self.out_of_tree += o.out_of_tree;
        self.occupied_cells += o.occupied_cells;
        self.free_cells += o.free_cells;
        self.keys_s += o.keys_s;
        self.update_s += o.update_s;
    }
}
