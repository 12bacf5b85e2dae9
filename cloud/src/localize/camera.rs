//! The pinhole camera with Brown–Conrady distortion (OpenCV's k1 k2 p1 p2 k3
//! order, as in the frame header), depth back-projection, the undistortion
//! grid depth images are sampled on, and the undistorted pinhole tracking projects with.

use nalgebra::{Point2, Point3};
use semlink_proto::Intrinsics;

#[derive(Debug, Clone)]
pub struct Camera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// k1 k2 p1 p2 k3 (zeros when the header has none).
    pub dist: [f64; 5],
    /// Depth units per metre.
    pub depth_scale: f64,
    pub width: u32,
    pub height: u32,
    /// Seconds from the first row's exposure to the last's (0: global shutter).
    pub rolling_shutter_s: f64,
}

impl Camera {
    pub fn new(k: &Intrinsics, width: u32, height: u32) -> Self {
        let mut dist = [0.0; 5];
        for (d, v) in dist.iter_mut().zip(&k.distortion) {
            *d = *v;
        }
        Self {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            dist,
            depth_scale: if k.depth_scale > 0.0 {
                k.depth_scale
            } else {
                5000.0
            },
            width,
            height,
            rolling_shutter_s: k.rolling_shutter_s,
        }
    }

    pub fn has_distortion(&self) -> bool {
        self.dist.iter().any(|d| *d != 0.0)
    }

    /// Normalized coordinates → distorted normalized coordinates.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.dist;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Distorted pixel → normalized undistorted coordinates (fixed-point
    /// iteration, as OpenCV's `undistortPoints` does).
    pub fn undistort_normalized(&self, u: f64, v: f64) -> (f64, f64) {
        let xd = (u - self.cx) / self.fx;
        let yd = (v - self.cy) / self.fy;
        if !self.has_distortion() {
            return (xd, yd);
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let (dx, dy) = self.distort(x, y);
            x -= dx - xd;
            y -= dy - yd;
        }
        (x, y)
    }

    /// The same camera without lens distortion: the camera of
    /// [`Camera::undistort_pixel`]'s pixels.
    pub fn without_distortion(&self) -> Camera {
        Camera {
            dist: [0.0; 5],
            ..self.clone()
        }
    }

    /// Distorted pixel → the pixel an undistorted pinhole camera with the same
    /// `fx fy cx cy` sees it at ([`Pinhole`]'s image).
    pub fn undistort_pixel(&self, p: &Point2<f64>) -> Point2<f64> {
        let (x, y) = self.undistort_normalized(p.x, p.y);
        Point2::new(self.fx * x + self.cx, self.fy * y + self.cy)
    }

    /// A point in the camera frame → its (distorted) pixel, if in front.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        if p.z <= 1e-6 {
            return None;
        }
        let (xd, yd) = self.distort(p.x / p.z, p.y / p.z);
        Some(Point2::new(self.fx * xd + self.cx, self.fy * yd + self.cy))
    }

    /// Pixel + raw depth value → point in the camera frame (metres).
    pub fn backproject(&self, u: f64, v: f64, raw_depth: u16) -> Option<Point3<f64>> {
        if raw_depth == 0 {
            return None;
        }
        let z = f64::from(raw_depth) / self.depth_scale;
        let (x, y) = self.undistort_normalized(u, v);
        Some(Point3::new(x * z, y * z, z))
    }
}

/// Sampling step on the depth image (every STEP-th pixel in x and y) for ICP
/// surfaces and map scans.
pub const STEP: u32 = 4;

/// Undistorted normalized coordinates of every STEP-grid pixel, computed once
/// per camera (the iterative undistortion is the costly part of a surface).
pub struct UndistortGrid {
    cols: u32,
    rows: u32,
    rays: Vec<(f64, f64)>,
}

impl UndistortGrid {
    pub fn new(cam: &Camera) -> Self {
        let cols = cam.width / STEP;
        let rows = cam.height / STEP;
        let rays = (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (c, r)))
            .map(|(c, r)| cam.undistort_normalized(f64::from(c * STEP), f64::from(r * STEP)))
            .collect();
        Self { cols, rows, rays }
    }

    /// Grid columns and rows (pixels `c * STEP`, `r * STEP`).
    pub fn size(&self) -> (u32, u32) {
        (self.cols, self.rows)
    }

    /// Undistorted normalized coordinates of grid cell (c, r).
    pub fn ray(&self, c: u32, r: u32) -> (f64, f64) {
        self.rays[(r * self.cols + c) as usize]
    }
}

/// The undistorted pinhole camera of a [`Camera`], with ORB-SLAM's RGB-D
/// stereo baseline term: keypoints are undistorted once, then projection is linear.
#[derive(Debug, Clone, Copy)]
pub struct Pinhole {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// `fx · baseline` of the virtual stereo pair that turns depth into a
    /// right-image coordinate (`u_r = u − bf / z`).
    pub bf: f64,
}

/// ORB-SLAM's virtual baseline for RGB-D cameras (8 cm).
pub const VIRTUAL_BASELINE_M: f64 = 0.08;

impl Pinhole {
    pub fn of(camera: &Camera) -> Self {
        Self {
            fx: camera.fx,
            fy: camera.fy,
            cx: camera.cx,
            cy: camera.cy,
            bf: camera.fx * VIRTUAL_BASELINE_M,
        }
    }

    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        (p.z > 1e-6)
            .then(|| Point2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// The virtual right-image coordinate of a pixel at `depth`.
    pub fn right(&self, u: f64, depth: f64) -> f64 {
        u - self.bf / depth
    }

    /// A 640x480 camera for the tracker's tests.
    #[cfg(test)]
    pub fn test_vga() -> Self {
        Self {
            fx: 520.0,
            fy: 520.0,
            cx: 320.0,
            cy: 240.0,
            bf: 520.0 * VIRTUAL_BASELINE_M,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backprojection_inverts_projection_with_distortion() {
        let mut k = Intrinsics::tum_freiburg1();
        k.depth_scale = 5000.0;
        let cam = Camera::new(&k, 640, 480);
        assert!(cam.has_distortion());
        for (u, v) in [(10.0, 12.0), (320.0, 240.0), (600.0, 470.0)] {
            let p = cam.backproject(u, v, 7500).expect("depth");
            assert!((p.z - 1.5).abs() < 1e-12);
            let px = cam.project(&p).expect("in front");
            assert!(
                (px.x - u).abs() < 1e-3 && (px.y - v).abs() < 1e-3,
                "{px:?} vs {u},{v}"
            );
        }
        assert!(cam.backproject(1.0, 1.0, 0).is_none());
    }
}
