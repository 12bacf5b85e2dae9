//! The pinhole camera: Kinect v1 intrinsics scaled to the image size.

use semlink_proto::Intrinsics;

use crate::geometry::V3;

/// Depth units per metre in the depth PNGs (TUM / Kinect convention).
pub const DEPTH_SCALE: f64 = 5000.0;

/// A pinhole camera; pixel `(u, v)` has its centre at `(u, v)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Camera {
    /// Kinect v1 (fx = fy = 525, cx = 319.5, cy = 239.5 at 640x480), scaled to
    /// the resolution: `f·s`, `(c + 0.5)·s − 0.5`.
    pub fn kinect(width: u32, height: u32) -> Self {
        let (sx, sy) = (f64::from(width) / 640.0, f64::from(height) / 480.0);
        Self {
            width,
            height,
            fx: 525.0 * sx,
            fy: 525.0 * sy,
            cx: 320.0 * sx - 0.5,
            cy: 240.0 * sy - 0.5,
        }
    }

    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            distortion: Vec::new(),
            depth_scale: DEPTH_SCALE,
            // The renderer exposes every row at the frame's pose.
            rolling_shutter_s: 0.0,
        }
    }

    /// Direction through pixel `(u, v)` in the camera frame, with z = 1.
    pub fn ray_camera(&self, u: f64, v: f64) -> V3 {
        V3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsics_scale_with_resolution() {
        let k = Camera::kinect(640, 480);
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (525.0, 525.0, 319.5, 239.5));
        let s = Camera::kinect(160, 120);
        assert_eq!((s.fx, s.fy, s.cx, s.cy), (131.25, 131.25, 79.5, 59.5));
        assert_eq!(s.intrinsics().depth_scale, 5000.0);
    }
}
