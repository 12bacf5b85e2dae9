//! A top-down picture of the map: for each ground-plane column, the
//! top-most occupied leaf's class colour, darker the lower it is, with a
//! scale bar (bottom left, black, its length in the log and in [`RenderInfo`]).
//!
//! "Up" is a parameter: z for z-up worlds; -y for TUM-style and our
//! localizer's world frame, the first camera's (y points down in it).

use std::path::Path;

use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use serde::Serialize;

use super::semantic_map::SemanticOctree;
use crate::{CloudError, CloudResult};

/// Which world direction points up (away from gravity).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UpAxis {
    Z,
    /// The first camera's frame (TUM, the localizer): y points down.
    NegY,
    /// Opposite to this gravity vector (world frame), e.g. from an IMU.
    Gravity(Vector3<f64>),
}

impl UpAxis {
    /// (up, right, image-up) unit vectors: the image's x axis is `right`, its
    /// upward direction `up × right`.
    fn basis(&self) -> CloudResult<[Vector3<f64>; 3]> {
        let up = match self {
            UpAxis::Z => Vector3::z(),
            UpAxis::NegY => -Vector3::y(),
            UpAxis::Gravity(g) => -g
                .try_normalize(1e-12)
                .ok_or_else(|| CloudError::Unsupported("gravity vector of length 0".into()))?,
        };
        let mut right = Vector3::x() - up * up.x;
        if right.norm() < 1e-6 {
            right = Vector3::z() - up * up.z;
        }
        let right = right.normalize();
        Ok([up, right, up.cross(&right)])
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderConfig {
    pub up: UpAxis,
    /// Pixel size; `None`: the map's resolution.
    pub metres_per_pixel: Option<f64>,
    pub shade_by_height: bool,
    pub scale_bar: bool,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            up: UpAxis::Z,
            metres_per_pixel: None,
            shade_by_height: true,
            scale_bar: true,
        }
    }
}

/// Where the picture lies in the world.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RenderInfo {
    pub width: u32,
    pub height: u32,
    pub metres_per_pixel: f64,
    /// Ground-plane coordinates (along `right`, along image-up) of the
    /// top-left corner of the image.
    pub top_left_m: [f64; 2],
    /// Length of the scale bar, when drawn.
    pub scale_bar_m: Option<f64>,
}

const BACKGROUND: Rgb<u8> = Rgb([255, 255, 255]);
/// Images above this many pixels a side are refused (choose a coarser pixel).
const MAX_SIDE: f64 = 16384.0;

impl SemanticOctree {
    pub fn render_top_down(&self, cfg: &RenderConfig) -> CloudResult<(RgbImage, RenderInfo)> {
        let mpp = cfg.metres_per_pixel.unwrap_or(self.resolution_m());
        if !(mpp.is_finite() && mpp > 0.0) {
            return Err(CloudError::Unsupported(format!("metres per pixel {mpp}")));
        }
        let [up, right, fwd] = cfg.up.basis()?;
        // (right, forward, top height, half size, colour) per occupied leaf.
        let cols: Vec<(f64, f64, f64, f64, [u8; 3])> = self
            .occupied_leaves()
            .map(|v| {
                let c = v.center.coords;
                let half = v.size_m / 2.0;
                let color = v.color.unwrap_or(super::palette::UNLABELLED);
                (c.dot(&right), c.dot(&fwd), c.dot(&up) + half, half, color)
            })
            .collect();
        let mut bounds = [f64::MAX, f64::MIN, f64::MAX, f64::MIN, f64::MAX, f64::MIN];
        for &(r, f, h, half, _) in &cols {
            bounds[0] = bounds[0].min(r - half);
            bounds[1] = bounds[1].max(r + half);
            bounds[2] = bounds[2].min(f - half);
            bounds[3] = bounds[3].max(f + half);
            bounds[4] = bounds[4].min(h);
            bounds[5] = bounds[5].max(h);
        }
        if cols.is_empty() {
            bounds = [0.0, mpp, 0.0, mpp, 0.0, 0.0];
        }
        let margin = 4.0 * mpp;
        let (r0, f1) = (bounds[0] - margin, bounds[3] + margin);
        let w = ((bounds[1] + margin - r0) / mpp).ceil();
        let h = ((f1 - (bounds[2] - margin)) / mpp).ceil() + if cfg.scale_bar { 12.0 } else { 0.0 };
        if w > MAX_SIDE || h > MAX_SIDE {
            return Err(CloudError::Unsupported(format!(
                "top-down render of {w}x{h} px at {mpp} m/px: choose a larger metres per pixel"
            )));
        }
        let (w, h) = (w as u32, h as u32);
        let mut img = RgbImage::from_pixel(w, h, BACKGROUND);
        let mut top = vec![f64::MIN; (w * h) as usize];
        let (hmin, hspan) = (bounds[4], (bounds[5] - bounds[4]).max(1e-9));
        for &(r, f, height, half, color) in &cols {
            let x0 = ((r - half - r0) / mpp).floor().max(0.0) as u32;
            let x1 = (((r + half - r0) / mpp).ceil() as u32).clamp(x0 + 1, w);
            let y0 = ((f1 - (f + half)) / mpp).floor().max(0.0) as u32;
            let y1 = (((f1 - (f - half)) / mpp).ceil() as u32).clamp(y0 + 1, h);
            let shade = if cfg.shade_by_height {
                0.35 + 0.65 * (height - hmin) / hspan
            } else {
                1.0
            };
            let px = Rgb(color.map(|c| (f64::from(c) * shade).round() as u8));
            for y in y0..y1 {
                for x in x0..x1 {
                    let i = (y * w + x) as usize;
                    if height > top[i] {
                        top[i] = height;
                        img.put_pixel(x, y, px);
                    }
                }
            }
        }
        let scale_bar_m = cfg.scale_bar.then(|| draw_scale_bar(&mut img, mpp));
        Ok((
            img,
            RenderInfo {
                width: w,
                height: h,
                metres_per_pixel: mpp,
                top_left_m: [r0, f1],
                scale_bar_m,
            },
        ))
    }

    pub fn write_top_down_png(&self, path: &Path, cfg: &RenderConfig) -> CloudResult<RenderInfo> {
        let (img, info) = self.render_top_down(cfg)?;
        img.save(path)
            .map_err(|e| CloudError::Internal(format!("{}: {e}", path.display())))?;
        tracing::info!(
            path = %path.display(),
            width = info.width,
            height = info.height,
            metres_per_pixel = info.metres_per_pixel,
            scale_bar_m = ?info.scale_bar_m,
            "top-down map render"
        );
        Ok(info)
    }
}

/// A black bar of a round length about a fifth of the width, bottom left,
/// with end ticks; returns its length in metres.
fn draw_scale_bar(img: &mut RgbImage, mpp: f64) -> f64 {
    let (w, h) = img.dimensions();
    let target = f64::from(w) * mpp / 5.0;
    let mut len = 0.01;
    for l in [
        0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0,
    ] {
        if l <= target {
            len = l;
        }
    }
    let px = ((len / mpp).round() as u32).clamp(1, w.saturating_sub(4).max(1));
    let black = Rgb([0, 0, 0]);
    let y = h.saturating_sub(5);
    for x in 2..(2 + px).min(w) {
        for dy in 0..2 {
            img.put_pixel(x, (y + dy).min(h - 1), black);
        }
    }
    for x in [2, (1 + px).min(w - 1)] {
        for yy in h.saturating_sub(10)..h.saturating_sub(3) {
            img.put_pixel(x, yy, black);
        }
    }
    len
}

#[cfg(test)]
mod tests {
    use super::super::scan::InsertConfig;
    use super::super::semantic_map::{test_scan, SemanticMapConfig};
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn top_down_shows_the_top_most_class() {
        let mut map = SemanticOctree::new(SemanticMapConfig::new(0.05, 8)).expect("map");
        map.insert_scan(&test_scan(8, Point3::origin()), &InsertConfig::default())
            .expect("insert");
        let flat = RenderConfig {
            up: UpAxis::NegY,
            shade_by_height: false,
            ..RenderConfig::default()
        };
        let (img, info) = map.render_top_down(&flat).expect("render");
        assert_eq!(info.metres_per_pixel, 0.05);
        assert!(info.scale_bar_m.is_some());
        // -y up: right = x, image up = z.
        let px = |x: f64, z: f64| {
            (
                ((x - info.top_left_m[0]) / info.metres_per_pixel) as u32,
                ((info.top_left_m[1] - z) / info.metres_per_pixel) as u32,
            )
        };
        let (u, v) = px(0.01, 1.01);
        assert_eq!(img.get_pixel(u, v).0, map.palette().color(5), "floor");
        let (u, v) = px(0.01, 2.51);
        assert_eq!(img.get_pixel(u, v).0, map.palette().color(2), "wall");
        let (u, v) = px(0.01, 0.1);
        assert_eq!(*img.get_pixel(u, v), BACKGROUND, "nothing seen there");
        // z up: the wall's top row is the top-most at (x, y = 0).
        let (img_z, info_z) = map
            .render_top_down(&RenderConfig {
                up: UpAxis::Z,
                shade_by_height: false,
                ..RenderConfig::default()
            })
            .expect("render");
        let u = ((0.01 - info_z.top_left_m[0]) / 0.05) as u32;
        let v = ((info_z.top_left_m[1] - 0.01) / 0.05) as u32;
        assert_eq!(img_z.get_pixel(u, v).0, map.palette().color(2));
        // A gravity vector along +y is the same as -y up.
        let (img_g, _) = map
            .render_top_down(&RenderConfig {
                up: UpAxis::Gravity(nalgebra::Vector3::new(0.0, 9.81, 0.0)),
                ..flat
            })
            .expect("render");
        assert_eq!(img_g, img);
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("top.png");
        let written = map.write_top_down_png(&path, &flat).expect("png");
        assert_eq!(written, info);
        assert_eq!(image::open(&path).expect("png").to_rgb8(), img);
        assert!(map
            .render_top_down(&RenderConfig {
                metres_per_pixel: Some(1e-5),
                ..flat
            })
            .is_err());
    }
}
