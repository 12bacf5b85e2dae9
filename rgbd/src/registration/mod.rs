//! Colour registered to depth, for cameras whose depth image is not (7-Scenes'
//! Kinect: its colour camera has a lens of its own, ~11 % wider, and sits ~3 cm
//! beside the depth camera, so a colour pixel's depth read at the same pixel is
//! another surface's at every edge). Each depth pixel takes the colour its 3D
//! point projects to: keypoints, their depth and the map then all live in the
//! depth camera, whose poses are the ones a depth-based reference (KinectFusion's)
//! gives. The other way round, depth warped into the colour camera as OpenNI
//! does, would leave holes where the colour camera sees past an edge.

mod estimate;

pub use estimate::{estimate_colour_camera, RegistrationEstimate, MIN_REGISTRATION_GAIN};

use image::RgbImage;
use semlink_proto::Intrinsics;

use crate::frame::{check_depth_matches, DepthImage};
use crate::RgbdResult;

/// The farthest a colour camera may sit from its depth camera: both are in one
/// sensor head (a Kinect's are 2.5 cm apart, a RealSense's under 6 cm).
pub const MAX_COLOUR_OFFSET_M: f64 = 0.1;

/// A colour camera beside the depth camera whose intrinsics a dump declares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColourCamera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// A point's coordinates in the colour camera minus its coordinates in the
    /// depth camera, metres. The two cameras' axes are taken as parallel, as in a
    /// sensor head whose lenses sit side by side on one rigid board; lens
    /// distortion of the colour camera is not modelled.
    pub offset_m: [f64; 3],
}

impl ColourCamera {
    /// A colour camera that is the depth camera: registering by it changes nothing.
    pub fn same_as(depth_camera: &Intrinsics) -> Self {
        Self {
            fx: depth_camera.fx,
            fy: depth_camera.fy,
            cx: depth_camera.cx,
            cy: depth_camera.cy,
            offset_m: [0.0; 3],
        }
    }

    /// Where depth pixel `(u, v)` at `z` metres (or at infinity: `None`) lands in
    /// the colour image.
    pub fn project(&self, depth_camera: &Intrinsics, u: f64, v: f64, z: Option<f64>) -> [f64; 2] {
        let xn = (u - depth_camera.cx) / depth_camera.fx;
        let yn = (v - depth_camera.cy) / depth_camera.fy;
        let [ox, oy, oz] = self.offset_m;
        match z {
            Some(z) if z + oz > 1e-3 => {
                let inv_zc = 1.0 / (z + oz);
                [
                    self.fx * (xn * z + ox) * inv_zc + self.cx,
                    self.fy * (yn * z + oy) * inv_zc + self.cy,
                ]
            }
            _ => [self.fx * xn + self.cx, self.fy * yn + self.cy],
        }
    }

    /// The colour image as the depth camera would have seen it. Where a depth
    /// pixel has no reading, the nearest reading along its row stands in (a hole
    /// is mostly the shadow beside an edge, at the depth next to it), and a row
    /// with none looks at infinity, where the offset no longer counts.
    pub fn register_to_depth(
        &self,
        rgb: &RgbImage,
        depth: &DepthImage,
        depth_camera: &Intrinsics,
    ) -> RgbdResult<RgbImage> {
        let (w, h) = rgb.dimensions();
        check_depth_matches(rgb, depth)?;
        let warp = Warp::new(self, depth_camera, w, h);
        let mut out = RgbImage::new(w, h);
        let mut inverse_depth = vec![0.0; w as usize];
        let mut coords = Vec::with_capacity(w as usize);
        for (v, out_row) in (0..h).zip(out.chunks_exact_mut(3 * w as usize)) {
            warp.inverse_depth_along_row(depth, v, &mut inverse_depth);
            warp.row(rgb, (v as usize, &inverse_depth), &mut coords, out_row);
        }
        Ok(out)
    }
}

/// [`ColourCamera::project`] rearranged for every pixel of every frame as it
/// loads (it ran at 18 ms a VGA frame in `f64`, most of a frame's load): with
/// `s = 1 / (z + oz)`, a pixel lands at `(a[u] + bx[u] s, c[v] + by[v] s)` in
/// colour pixels, so per pixel there is one reciprocal and two multiply-adds, in
/// `f32` (a VGA coordinate in 1/256 px is 18 bits, well inside its 24).
struct Warp {
    a: Vec<f32>,
    bx: Vec<f32>,
    c: Vec<f32>,
    by: Vec<f32>,
    /// `oz` in the depth image's units, and metres per unit.
    oz_units: f32,
    units_per_metre: f32,
}

impl Warp {
    fn new(colour: &ColourCamera, k: &Intrinsics, w: u32, h: u32) -> Self {
        let [ox, oy, oz] = colour.offset_m;
        let xn = (0..w).map(|u| (f64::from(u) - k.cx) / k.fx);
        let yn = (0..h).map(|v| (f64::from(v) - k.cy) / k.fy);
        let (a, bx) = xn
            .map(|x| {
                let a = colour.fx * x + colour.cx;
                (a as f32, (colour.fx * (ox - x * oz)) as f32)
            })
            .unzip();
        let (c, by) = yn
            .map(|y| {
                let c = colour.fy * y + colour.cy;
                (c as f32, (colour.fy * (oy - y * oz)) as f32)
            })
            .unzip();
        Self {
            a,
            bx,
            c,
            by,
            oz_units: (oz * k.depth_scale) as f32,
            units_per_metre: k.depth_scale as f32,
        }
    }

    /// Row `v`'s `1 / (z + oz)` per pixel, each hole filled with its nearest
    /// reading in the row; 0 (infinity) where the row has none, or where a point
    /// would be at or behind the colour camera.
    fn inverse_depth_along_row(&self, depth: &DepthImage, v: u32, out: &mut [f32]) {
        let w = out.len();
        let start = v as usize * w;
        let readings = &depth.as_raw()[start..start + w];
        let s = |d: u16| {
            let units = f32::from(d) + self.oz_units;
            // A millimetre in front of the colour camera at the least, as `project` asks.
            if units > 1e-3 * self.units_per_metre {
                self.units_per_metre / units
            } else {
                0.0
            }
        };
        // Forward, the last reading at or before each pixel; backward, the first
        // after it where that is nearer.
        let mut last: Option<(usize, f32)> = None;
        let mut before_at = vec![usize::MAX; w];
        for (u, &d) in readings.iter().enumerate() {
            if d > 0 {
                last = Some((u, s(d)));
            }
            if let Some((at, value)) = last {
                before_at[u] = at;
                out[u] = value;
            } else {
                out[u] = 0.0;
            }
        }
        let mut next: Option<(usize, f32)> = None;
        for u in (0..w).rev() {
            let d = readings[u];
            if d > 0 {
                next = Some((u, out[u]));
            } else if let Some((b, value)) = next {
                let a = before_at[u];
                if a == usize::MAX || b - u < u - a {
                    out[u] = value;
                }
            }
        }
    }

    /// One output row, bilinear and clamped to the image: a colour pixel looked up
    /// just outside the colour camera's view takes its edge's colour. Fixed-point
    /// weights (1/256), the coordinate truncated towards the pixel's top-left. Each
    /// lookup reads two pixel pairs, one per row, as one slice each (the last
    /// column and row are reached at weight 255/256 of their own pixel).
    fn row(
        &self,
        rgb: &RgbImage,
        (v, inverse_depth): (usize, &[f32]),
        coords: &mut Vec<(u32, u32)>,
        out: &mut [u8],
    ) {
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let raw = rgb.as_raw();
        if w < 2 || h < 2 {
            // Nothing to interpolate between: the first pixel's colour.
            for px in out.chunks_exact_mut(3) {
                px.copy_from_slice(&raw[..3]);
            }
            return;
        }
        let stride = 3 * w;
        let (u_max, v_max) = (((w - 1) * 256 - 1) as f32, ((h - 1) * 256 - 1) as f32);
        let (c, by) = (self.c[v], self.by[v]);
        // Coordinates first, in a loop of its own that the compiler vectorizes;
        // then the lookups, which it cannot.
        coords.clear();
        coords.extend(
            inverse_depth
                .iter()
                .zip(&self.a)
                .zip(&self.bx)
                .map(|((&s, &a), &bx)| {
                    // `as` saturates and maps NaN to 0; the clamp keeps it in the image.
                    let uf = ((a + bx * s) * 256.0).clamp(0.0, u_max) as u32;
                    let vf = ((c + by * s) * 256.0).clamp(0.0, v_max) as u32;
                    (uf, vf)
                }),
        );
        for (px, &(uf, vf)) in out.chunks_exact_mut(3).zip(coords.iter()) {
            let (uf, vf) = (uf as usize, vf as usize);
            let (fa, fb) = ((uf & 255) as u32, (vf & 255) as u32);
            let at = 3 * (uf >> 8) + (vf >> 8) * stride;
            let (Some(top), Some(bottom)) =
                (raw.get(at..at + 6), raw.get(at + stride..at + stride + 6))
            else {
                continue;
            };
            for (ch, dst) in px.iter_mut().enumerate() {
                let t = u32::from(top[ch]) * (256 - fa) + u32::from(top[ch + 3]) * fa;
                let b = u32::from(bottom[ch]) * (256 - fa) + u32::from(bottom[ch + 3]) * fa;
                *dst = ((t * (256 - fb) + b * fb + (1 << 15)) >> 16) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests;
