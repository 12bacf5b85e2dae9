//! Relocalization and loop closing: keyframes ranked by a global thumbnail
//! descriptor, verified by PnP (+ ICP), and for a loop, pose-graph
//! optimization of every keyframe.

use image::GrayImage;
use nalgebra::Isometry3;

use super::{FrameData, Tracker};
use crate::localize::camera::Camera;
use crate::localize::features::Features;
use crate::localize::graph::{self, Edge};
use crate::localize::icp::{self, Surface};

/// 32x24 zero-mean unit-norm thumbnail: a cheap global descriptor whose dot
/// product is the normalized cross-correlation of two views.
pub(super) fn thumbnail(gray: &GrayImage) -> Vec<f32> {
    let small = image::imageops::resize(gray, 32, 24, image::imageops::FilterType::Triangle);
    let v: Vec<f32> = small.as_raw().iter().map(|&p| f32::from(p)).collect();
    let mean = v.iter().sum::<f32>() / v.len() as f32;
    let centred: Vec<f32> = v.iter().map(|x| x - mean).collect();
    let norm = centred.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
    centred.iter().map(|x| x / norm).collect()
}

fn similarity(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

impl Tracker {
    fn ranked_candidates(&self, thumb: &[f32], exclude_from: usize) -> Vec<(usize, f32)> {
        let mut c: Vec<(usize, f32)> = self.keyframes[..exclude_from.min(self.keyframes.len())]
            .iter()
            .enumerate()
            .map(|(i, k)| (i, similarity(thumb, &k.thumbnail)))
            .collect();
        c.sort_by(|a, b| b.1.total_cmp(&a.1));
        c
    }

    pub(super) fn relocalize(
        &self,
        camera: &Camera,
        data: &FrameData,
    ) -> Option<(usize, Isometry3<f64>, usize)> {
        for (kf, _) in self
            .ranked_candidates(&data.thumbnail, self.keyframes.len())
            .into_iter()
            .take(5)
        {
            if let Some((cur_from_ref, inliers)) =
                self.pnp_against(camera, &self.keyframes[kf], data)
            {
                if inliers >= self.cfg.min_inliers * 2 {
                    return Some((kf, cur_from_ref.inverse(), inliers));
                }
            }
        }
        None
    }

    /// Looks for a loop at the new keyframe `id`; optimizes the graph if found.
    pub(super) fn close_loop(&mut self, camera: &Camera, id: usize) -> bool {
        if !self.cfg.loop_closure || id < self.cfg.loop_min_gap {
            return false;
        }
        let candidates = self.ranked_candidates(
            &self.keyframes[id].thumbnail,
            id + 1 - self.cfg.loop_min_gap,
        );
        let new = &self.keyframes[id];
        let data = FrameData {
            features: Features {
                keypoints: new.features.keypoints.clone(),
                descriptors: new.features.descriptors.clone(),
            },
            points: new.points.clone(),
            surface: Surface {
                cols: new.surface.cols,
                rows: new.surface.rows,
                points: new.surface.points.clone(),
                normals: new.surface.normals.clone(),
            },
            thumbnail: new.thumbnail.clone(),
        };
        for (cand, sim) in candidates.into_iter().take(3) {
            if sim < self.cfg.loop_min_similarity {
                break;
            }
            let Some((cur_from_ref, inliers)) =
                self.pnp_against(camera, &self.keyframes[cand], &data)
            else {
                continue;
            };
            if inliers < self.cfg.loop_min_inliers {
                continue;
            }
            let initial = cur_from_ref.inverse();
            let relative = icp::align(
                camera,
                &self.keyframes[cand].surface,
                &data.surface,
                initial,
                10,
            )
            .filter(|r| r.rmse_m < 0.02)
            .map_or(initial, |r| r.pose);
            self.edges.push(Edge {
                from: cand,
                to: id,
                relative,
                is_loop: true,
            });
            let poses: Vec<Isometry3<f64>> = self.keyframes.iter().map(|k| k.pose).collect();
            if let Some(optimized) = graph::optimize(&poses, &self.edges) {
                for (k, p) in self.keyframes.iter_mut().zip(optimized) {
                    k.pose = p;
                }
            }
            self.loops += 1;
            tracing::info!(
                keyframe = id,
                with = cand,
                inliers,
                similarity = sim,
                "loop closed"
            );
            return true;
        }
        false
    }
}
