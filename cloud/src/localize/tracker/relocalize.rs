//! Relocalization: keyframes ranked by a global thumbnail descriptor and
//! verified by PnP (the loop closer ranks its candidates the same way).

use image::GrayImage;
use nalgebra::Isometry3;

use super::{FrameData, Tracker};
use crate::localize::camera::Camera;

/// 32x24 zero-mean unit-norm thumbnail: a cheap global descriptor whose dot
/// product is the normalized cross-correlation of two views.
fn thumbnail(gray: &GrayImage) -> Vec<f32> {
    let small = image::imageops::resize(gray, 32, 24, image::imageops::FilterType::Triangle);
    let v: Vec<f32> = small.as_raw().iter().map(|&p| f32::from(p)).collect();
    let mean = v.iter().sum::<f32>() / v.len() as f32;
    let centred: Vec<f32> = v.iter().map(|x| x - mean).collect();
    let norm = centred.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
    centred.iter().map(|x| x / norm).collect()
}

/// A frame's [`thumbnail`], made the first time it is asked for: only keyframes
/// and a lost frame's relocalization need one, and the resize was 6 % of the
/// tracking thread's time in a profile of 7-Scenes (~1 ms a VGA frame).
pub(super) struct Thumbnail {
    grey: GrayImage,
    made: std::cell::OnceCell<Vec<f32>>,
}

impl Thumbnail {
    pub(super) fn of(grey: GrayImage) -> Self {
        Self {
            grey,
            made: std::cell::OnceCell::new(),
        }
    }

    /// One that is already made (a test's frame without an image).
    #[cfg(test)]
    pub(super) fn made(thumbnail: Vec<f32>) -> Self {
        Self {
            grey: GrayImage::new(0, 0),
            made: thumbnail.into(),
        }
    }

    pub(super) fn get(&self) -> &[f32] {
        self.made.get_or_init(|| thumbnail(&self.grey))
    }

    pub(super) fn into_vec(self) -> Vec<f32> {
        let Self { grey, made } = self;
        made.into_inner().unwrap_or_else(|| thumbnail(&grey))
    }
}

pub(super) fn similarity(a: &[f32], b: &[f32]) -> f32 {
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
            .ranked_candidates(data.thumbnail.get(), self.keyframes.len())
            .into_iter()
            .take(5)
        {
            if let Some((cur_from_ref, inliers)) =
                self.pnp_against(camera, &self.keyframes[kf], data, self.cfg.min_inliers * 2)
            {
                return Some((kf, cur_from_ref.inverse(), inliers));
            }
        }
        None
    }
}
