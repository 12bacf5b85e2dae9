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
        self.project_ray(
            (u - depth_camera.cx) / depth_camera.fx,
            (v - depth_camera.cy) / depth_camera.fy,
            z,
        )
    }

    /// [`Self::project`] from the depth camera's normalised ray `(xn, yn, 1)`.
    fn project_ray(&self, xn: f64, yn: f64, z: Option<f64>) -> [f64; 2] {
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
        // Per column and per row once: this runs on every frame as it loads.
        let xn: Vec<f64> = (0..w)
            .map(|u| (f64::from(u) - depth_camera.cx) / depth_camera.fx)
            .collect();
        let mut out = RgbImage::new(w, h);
        let mut row = vec![None; w as usize];
        for (v, out_row) in (0..h).zip(out.chunks_exact_mut(3 * w as usize)) {
            nearest_along_row(depth, v, depth_camera.depth_scale, &mut row);
            let yn = (f64::from(v) - depth_camera.cy) / depth_camera.fy;
            for ((z, xn), px) in row.iter().zip(&xn).zip(out_row.chunks_exact_mut(3)) {
                let [uc, vc] = self.project_ray(*xn, yn, *z);
                px.copy_from_slice(&sample_bilinear(rgb, uc, vc));
            }
        }
        Ok(out)
    }
}

/// Row `v`'s depth in metres, each hole filled with its nearest reading in the row.
fn nearest_along_row(depth: &DepthImage, v: u32, scale: f64, out: &mut [Option<f64>]) {
    let w = out.len();
    let start = v as usize * w;
    let readings = &depth.as_raw()[start..start + w];
    let metres = |d: u16| (d > 0).then(|| f64::from(d) / scale);
    // Forward, the last reading at or before each pixel; backward, the first
    // after it where that is nearer.
    let mut before_at = vec![None; w];
    let mut last = None;
    for (u, &d) in readings.iter().enumerate() {
        if let Some(z) = metres(d) {
            last = Some((u, z));
        }
        before_at[u] = last.map(|(at, _)| at);
        out[u] = last.map(|(_, z)| z);
    }
    let mut next: Option<(usize, f64)> = None;
    for u in (0..w).rev() {
        if let Some(z) = metres(readings[u]) {
            next = Some((u, z));
        } else if let Some((b, zb)) = next {
            if before_at[u].is_none_or(|a| b - u < u - a) {
                out[u] = Some(zb);
            }
        }
    }
}

/// Bilinear, clamped to the image: a colour pixel looked up just outside the
/// colour camera's view takes its edge's colour. Fixed-point weights (1/256):
/// this runs for every pixel of every frame, and a float `round` is a libm call
/// on the baseline x86-64 target.
fn sample_bilinear(img: &RgbImage, u: f64, v: f64) -> [u8; 3] {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let u = u.clamp(0.0, (w - 1) as f64);
    let v = v.clamp(0.0, (h - 1) as f64);
    let (u0, v0) = (u as usize, v as usize);
    let (u1, v1) = ((u0 + 1).min(w - 1), (v0 + 1).min(h - 1));
    let a = ((u - u0 as f64) * 256.0) as u32;
    let b = ((v - v0 as f64) * 256.0) as u32;
    let raw = img.as_raw();
    let (r0, r1) = (3 * v0 * w, 3 * v1 * w);
    let (c0, c1) = (3 * u0, 3 * u1);
    std::array::from_fn(|c| {
        let at = |i: usize| u32::from(raw[i + c]);
        let top = at(r0 + c0) * (256 - a) + at(r0 + c1) * a;
        let bottom = at(r1 + c0) * (256 - a) + at(r1 + c1) * a;
        ((top * (256 - b) + bottom * b + (1 << 15)) >> 16) as u8
    })
}

#[cfg(test)]
mod tests;
