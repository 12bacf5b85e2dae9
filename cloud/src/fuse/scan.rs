//! A labelled frame as points: depth back-projected on the tracker's sampling grid, each
//! point with the class distribution of its pixel, downsampled per voxel in the camera frame.

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3};
use semlink_nn::segment::LabelMap;
use semlink_rgbd::DepthImage;

use crate::localize::camera::Camera;
use crate::localize::camera::{UndistortGrid, STEP};
use crate::octree::LabelledScan;

/// Points in the camera frame with quantized class probabilities (1/255 steps), the form
/// kept per frame so the map can be rebuilt when loop closure moves keyframes.
#[derive(Debug, Clone)]
pub struct CameraScan {
    pub stamp_ns: u64,
    pub classes: usize,
    pub points_in_camera: Vec<[f32; 3]>,
    pub probs: Vec<u8>,
}

impl CameraScan {
    /// Back-projects every grid pixel with depth in `(0, max_depth_m]`; its distribution is the
    /// label map's at that grid cell (the map is made at grid size). Points falling in the
    /// same `voxel_m` cell are averaged.
    pub fn from_frame(
        stamp_ns: u64,
        cam: &Camera,
        grid: &UndistortGrid,
        depth: &DepthImage,
        labels: &LabelMap,
        max_depth_m: f64,
        voxel_m: f64,
    ) -> Self {
        let classes = labels.classes();
        let (cols, rows) = grid.size();
        let cols = cols.min(depth.width() / STEP).min(labels.width());
        let rows = rows.min(depth.height() / STEP).min(labels.height());
        let inv = 1.0 / voxel_m;
        let mut cells: HashMap<[i32; 3], usize> = HashMap::new();
        let mut sums: Vec<([f64; 3], Vec<f32>, u32)> = Vec::new();
        for r in 0..rows {
            for c in 0..cols {
                let raw = depth.get_pixel(c * STEP, r * STEP).0[0];
                let z = f64::from(raw) / cam.depth_scale;
                if raw == 0 || z > max_depth_m {
                    continue;
                }
                let (x, y) = grid.ray(c, r);
                let p = [x * z, y * z, z];
                let cell = p.map(|v| (v * inv).floor() as i32);
                let i = *cells.entry(cell).or_insert_with(|| {
                    sums.push(([0.0; 3], vec![0.0; classes], 0));
                    sums.len() - 1
                });
                let (sum, dist, n) = &mut sums[i];
                for k in 0..3 {
                    sum[k] += p[k];
                }
                for (d, v) in dist.iter_mut().zip(labels.probs_at(c, r)) {
                    *d += v;
                }
                *n += 1;
            }
        }
        let mut points_in_camera = Vec::with_capacity(sums.len());
        let mut probs = Vec::with_capacity(sums.len() * classes);
        for (sum, dist, n) in sums {
            let n = n as f64;
            points_in_camera.push(sum.map(|v| (v / n) as f32));
            probs.extend(
                dist.iter()
                    .map(|v| ((*v as f64 / n) * 255.0).round().clamp(0.0, 255.0) as u8),
            );
        }
        Self {
            stamp_ns,
            classes,
            points_in_camera,
            probs,
        }
    }

    pub fn len(&self) -> usize {
        self.points_in_camera.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points_in_camera.is_empty()
    }

    /// In the world frame, as the octree takes it.
    pub fn to_world(&self, world_from_camera: &Isometry3<f64>) -> LabelledScan {
        let origin = world_from_camera.translation.vector;
        let points_in_world = self
            .points_in_camera
            .iter()
            .map(|p| {
                let q = world_from_camera
                    * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                Point3::new(q.x as f32, q.y as f32, q.z as f32)
            })
            .collect();
        LabelledScan {
            origin_in_world: Point3::from(origin),
            points_in_world,
            class_probs: self.probs.iter().map(|&p| f32::from(p) / 255.0).collect(),
        }
    }

    pub fn memory_bytes(&self) -> usize {
        self.points_in_camera.len() * 12 + self.probs.len()
    }
}
