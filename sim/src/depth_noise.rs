//! Kinect v1-like depth from true depth: axial noise σ = k·z², disparity
//! quantised to 1/8 pixel, no reading below the near limit or (increasingly)
//! beyond the far one, projector shadows beside near objects, ragged holes at
//! depth edges and at grazing angles, blob-shaped and single-pixel dropouts.
//! Encoded as u16 at [`DEPTH_SCALE`] units per metre, 0 = no reading.

use rayon::prelude::*;
use semlink_rgbd::DepthImage;

use crate::camera::DEPTH_SCALE;
use crate::hash;
use crate::render::GBuffer;

#[derive(Debug, Clone, PartialEq)]
pub struct KinectModel {
    pub min_m: f64,
    /// Readings fade out linearly between `far_m` and `far_max_m`.
    pub far_m: f64,
    pub far_max_m: f64,
    /// σ_z = `sigma_k` · z².
    pub sigma_k: f64,
    /// Sensor baseline × focal length (m·px) for the disparity quantisation.
    pub baseline_focal: f64,
    pub subpixel: f64,
    /// Baseline (m) for the projector shadows, times the image's fx.
    pub baseline_m: f64,
    pub dropout: f64,
    pub blob_fraction: f64,
    /// Below this |cos| of incidence readings start to go missing.
    pub grazing_cos: f64,
    /// A neighbour nearer by this fraction of z marks a depth edge.
    pub edge_rel: f64,
}

impl Default for KinectModel {
    fn default() -> Self {
        Self {
            min_m: 0.5,
            far_m: 4.5,
            far_max_m: 6.0,
            sigma_k: 1.5e-3,
            baseline_focal: 0.075 * 580.0,
            subpixel: 8.0,
            baseline_m: 0.075,
            dropout: 0.003,
            blob_fraction: 0.015,
            grazing_cos: 0.15,
            edge_rel: 0.05,
        }
    }
}

impl KinectModel {
    /// Depth image from `g.depth_m`; `fx` is the image's focal length, `key`
    /// keys the noise (one per frame).
    pub fn apply(&self, g: &GBuffer, fx: f64, key: u64) -> DepthImage {
        let (w, h) = (g.width as usize, g.height as usize);
        let blobs = BlobField::new(w, h, hash::hash(&[key, 0xB10B]), self.blob_fraction);
        let mut out = vec![0u16; w * h];
        out.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
            let shadowed = projector_shadow(&g.depth_m[v * w..(v + 1) * w], self.baseline_m * fx);
            for (u, px) in row.iter_mut().enumerate() {
                let i = v * w + u;
                let base = hash::hash(&[key, i as u64]);
                let r = |salt: u64| hash::unit(hash::mix64(base ^ salt));
                let z = f64::from(g.depth_m[i]);
                let keep = z.is_finite()
                    && z >= self.min_m
                    && r(1) >= ((z - self.far_m) / (self.far_max_m - self.far_m)).clamp(0.0, 1.0)
                    && !(shadowed[u] && r(2) < 0.9)
                    && !(self.near_edge(g, u, v) && r(3) < 0.6)
                    && r(4)
                        >= ((self.grazing_cos - f64::from(g.cos_incidence[i])) / self.grazing_cos)
                            .clamp(0.0, 1.0)
                    && r(5) >= self.dropout
                    && !blobs.hole(u, v);
                if keep {
                    *px = self.measure(z, hash::approx_gaussian(hash::mix64(base ^ 6)));
                }
            }
        });
        DepthImage::from_raw(g.width, g.height, out)
            .unwrap_or_else(|| DepthImage::new(g.width, g.height))
    }

    /// A noisy, quantised reading of true depth `z` (m) in depth units.
    pub fn measure(&self, z: f64, n: f64) -> u16 {
        let noisy = z + self.sigma_k * z * z * n;
        // Both values are positive: adding ½ and truncating rounds.
        let steps = (self.baseline_focal / noisy.max(1e-3) * self.subpixel + 0.5) as u64;
        let quantised = self.baseline_focal * self.subpixel / steps.max(1) as f64;
        (quantised * DEPTH_SCALE + 0.5).clamp(1.0, f64::from(u16::MAX)) as u16
    }

    /// Whether a 4-neighbour is nearer or farther by more than `edge_rel · z`.
    fn near_edge(&self, g: &GBuffer, u: usize, v: usize) -> bool {
        let (w, h) = (g.width as usize, g.height as usize);
        let z = g.depth_m[v * w + u];
        let lim = self.edge_rel as f32 * z;
        let differs = |uu: usize, vv: usize| (g.depth_m[vv * w + uu] - z).abs() > lim;
        (u > 0 && differs(u - 1, v))
            || (u + 1 < w && differs(u + 1, v))
            || (v > 0 && differs(u, v - 1))
            || (v + 1 < h && differs(u, v + 1))
    }
}

/// Pixels of a row the projector (to the camera's right) cannot light: those
/// whose projector column falls behind that of a nearer pixel to their right.
fn projector_shadow(depth_row: &[f32], baseline_px_m: f64) -> Vec<bool> {
    let mut out = vec![false; depth_row.len()];
    let mut min_col = f64::INFINITY;
    for u in (0..depth_row.len()).rev() {
        let z = f64::from(depth_row[u]).max(1e-3);
        let col = u as f64 - baseline_px_m / z;
        out[u] = min_col < col - 0.5;
        min_col = min_col.min(col);
    }
    out
}

/// Smooth random holes: value noise on an 8-pixel lattice, thresholded.
struct BlobField {
    cells_w: usize,
    values: Vec<f32>,
    threshold: f32,
}

const BLOB_CELL: usize = 8;

impl BlobField {
    fn new(w: usize, h: usize, key: u64, fraction: f64) -> Self {
        let (cw, ch) = (w / BLOB_CELL + 2, h / BLOB_CELL + 2);
        let values = (0..cw * ch)
            .map(|i| hash::unit(hash::hash(&[key, i as u64])) as f32)
            .collect();
        // Bilinear smoothing pulls the extremes in: the threshold is set on the
        // lattice so that roughly `fraction` of the pixels fall in a hole.
        let threshold = 1.0 - (2.0 * fraction).min(1.0) as f32;
        Self {
            cells_w: cw,
            values,
            threshold,
        }
    }

    fn hole(&self, u: usize, v: usize) -> bool {
        let (cu, cv) = (u / BLOB_CELL, v / BLOB_CELL);
        let (fu, fv) = (
            (u % BLOB_CELL) as f32 / BLOB_CELL as f32,
            (v % BLOB_CELL) as f32 / BLOB_CELL as f32,
        );
        let at = |x: usize, y: usize| self.values[y * self.cells_w + x];
        let top = at(cu, cv) + (at(cu + 1, cv) - at(cu, cv)) * fu;
        let bottom = at(cu, cv + 1) + (at(cu + 1, cv + 1) - at(cu, cv + 1)) * fu;
        top + (bottom - top) * fv > self.threshold
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn measurement_noise_and_quantisation_match_kinect() {
        let m = KinectModel::default();
        for z in [0.8, 1.5, 3.0, 4.0] {
            let n = 4000;
            let readings: Vec<f64> = (0..n)
                .map(|i| f64::from(m.measure(z, hash::gaussian(hash::mix64(i)))) / DEPTH_SCALE)
                .collect();
            let mean = readings.iter().sum::<f64>() / n as f64;
            let sd = (readings.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
            let step = z * z / (m.baseline_focal * m.subpixel);
            assert!(
                (mean - z).abs() < 0.2 * step + 3.0 * sd / (n as f64).sqrt(),
                "z {z}: mean {mean}"
            );
            let expected = ((m.sigma_k * z * z).powi(2) + step * step / 12.0).sqrt();
            assert!(
                (sd / expected - 1.0).abs() < 0.25,
                "z {z}: sd {sd} vs {expected}"
            );
        }
    }

    #[test]
    fn shadow_falls_left_of_a_near_object() {
        let mut row = vec![3.0f32; 100];
        for z in &mut row[50..60] {
            *z = 1.0;
        }
        let s = projector_shadow(&row, 0.075 * 525.0);
        // Width b·f·(1/1 − 1/3) ≈ 26 px, left of column 50.
        let shadow: Vec<usize> = (0..100).filter(|&u| s[u]).collect();
        assert_eq!(shadow.last(), Some(&49));
        assert!((24..=28).contains(&shadow.len()), "{}", shadow.len());
        assert!(shadow.iter().all(|&u| u < 50));
    }
}
