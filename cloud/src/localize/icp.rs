//! Point-to-plane ICP on the depth images (which arrive bit-exact), with
//! projective data association (KinectFusion style) and a Huber weight:
//! the geometric term that keeps tracking when the decoded colour is soft.
//! Hand-written: a few dozen lines of Gauss–Newton on a 6-vector; no crate
//! does projective point-to-plane ICP on an organised depth image.

use nalgebra::{Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use semlink_rgbd::DepthImage;

use super::camera::{Camera, UndistortGrid, STEP};

/// An organised vertex + normal map of one depth image, on the STEP grid.
#[derive(Clone)]
pub struct Surface {
    pub cols: u32,
    pub rows: u32,
    pub points: Vec<Option<Point3<f64>>>,
    pub normals: Vec<Option<Vector3<f64>>>,
}

impl Surface {
    pub fn from_depth(
        cam: &Camera,
        grid: &UndistortGrid,
        depth: &DepthImage,
        max_depth_m: f64,
    ) -> Self {
        let (grid_cols, grid_rows) = grid.size();
        let cols = grid_cols.min(depth.width() / STEP);
        let rows = grid_rows.min(depth.height() / STEP);
        let mut points = Vec::with_capacity((cols * rows) as usize);
        for r in 0..rows {
            for c in 0..cols {
                let raw = depth.get_pixel(c * STEP, r * STEP).0[0];
                let z = f64::from(raw) / cam.depth_scale;
                let (x, y) = grid.ray(c, r);
                points.push((raw != 0 && z < max_depth_m).then(|| Point3::new(x * z, y * z, z)));
            }
        }
        let at = |c: u32, r: u32| points[(r * cols + c) as usize];
        let mut normals = vec![None; points.len()];
        for r in 0..rows.saturating_sub(1) {
            for c in 0..cols.saturating_sub(1) {
                let (Some(p), Some(px), Some(py)) = (at(c, r), at(c + 1, r), at(c, r + 1)) else {
                    continue;
                };
                // Depth discontinuities make no plane.
                if (px.z - p.z).abs() > 0.05 * p.z || (py.z - p.z).abs() > 0.05 * p.z {
                    continue;
                }
                let n = (px - p).cross(&(py - p));
                let len = n.norm();
                if len > 0.0 {
                    let n = n / len;
                    // Facing the camera.
                    normals[(r * cols + c) as usize] =
                        Some(if n.dot(&p.coords) > 0.0 { -n } else { n });
                }
            }
        }
        Self {
            cols,
            rows,
            points,
            normals,
        }
    }

    fn lookup(&self, cam: &Camera, p: &Point3<f64>) -> Option<(Point3<f64>, Vector3<f64>)> {
        let px = cam.project(p)?;
        let c = (px.x / f64::from(STEP)).round();
        let r = (px.y / f64::from(STEP)).round();
        if c < 0.0 || r < 0.0 || c >= f64::from(self.cols) || r >= f64::from(self.rows) {
            return None;
        }
        let i = r as usize * self.cols as usize + c as usize;
        Some((self.points[i]?, self.normals[i]?))
    }
}

#[derive(Debug, Clone, Copy)]
pub struct IcpResult {
    /// Maps points of the moving frame into the reference frame.
    pub pose: Isometry3<f64>,
    pub inliers: usize,
    pub rmse_m: f64,
}

fn exp_se3(xi: &Vector6<f64>) -> Isometry3<f64> {
    // Small steps: first-order translation is fine, rotation exact.
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(xi[3], xi[4], xi[5]));
    Isometry3::from_parts(Translation3::new(xi[0], xi[1], xi[2]), rot)
}

/// Refines `initial` (moving → reference) by point-to-plane ICP.
pub fn align(
    cam: &Camera,
    reference: &Surface,
    moving: &Surface,
    initial: Isometry3<f64>,
    iterations: usize,
) -> Option<IcpResult> {
    let mut pose = initial;
    let mut max_dist = 0.10;
    let huber = 0.01;
    let mut last = None;
    for _ in 0..iterations {
        let mut h = Matrix6::<f64>::zeros();
        let mut g = Vector6::<f64>::zeros();
        let mut n_used = 0usize;
        let mut sq = 0.0;
        for (p, n_mov) in moving.points.iter().zip(&moving.normals) {
            let (Some(p), Some(_)) = (p, n_mov) else {
                continue;
            };
            let q = pose * p;
            let Some((r_pt, r_n)) = reference.lookup(cam, &q) else {
                continue;
            };
            let e = r_n.dot(&(q - r_pt));
            if e.abs() > max_dist {
                continue;
            }
            let w = if e.abs() <= huber {
                1.0
            } else {
                huber / e.abs()
            };
            // d e / d xi for a left perturbation: [n, q x n].
            let qxn = q.coords.cross(&r_n);
            let j = Vector6::new(r_n.x, r_n.y, r_n.z, qxn.x, qxn.y, qxn.z);
            h += w * j * j.transpose();
            g += w * j * e;
            n_used += 1;
            sq += e * e;
        }
        if n_used < 100 {
            return None;
        }
        let step = h.cholesky()?.solve(&(-g));
        pose = exp_se3(&step) * pose;
        last = Some(IcpResult {
            pose,
            inliers: n_used,
            rmse_m: (sq / n_used as f64).sqrt(),
        });
        max_dist = (max_dist * 0.6).max(0.02);
        if step.norm() < 1e-6 {
            break;
        }
    }
    last
}

#[cfg(test)]
mod tests {
    use super::*;
    use semlink_proto::Intrinsics;

    /// A synthetic depth image: a floor, a wall and a box, seen from `pose`.
    fn render(cam: &Camera, pose: &Isometry3<f64>) -> DepthImage {
        let inv = pose.inverse();
        DepthImage::from_fn(cam.width, cam.height, |u, v| {
            let (x, y) = cam.undistort_normalized(f64::from(u), f64::from(v));
            let dir = pose.rotation * Vector3::new(x, y, 1.0);
            let o = pose.translation.vector;
            // Planes: z = 3 (wall), y = 1 (floor), x = -0.8 (side wall).
            let mut best = f64::INFINITY;
            for (axis, d) in [(2usize, 3.0), (1, 1.0), (0, -0.8)] {
                if dir[axis].abs() > 1e-9 {
                    let t = (d - o[axis]) / dir[axis];
                    if t > 0.0 {
                        best = best.min(t);
                    }
                }
            }
            let hit = Point3::from(o + dir * best);
            let z = (inv * hit).z;
            image::Luma([if z.is_finite() && z < 6.0 {
                (z * cam.depth_scale) as u16
            } else {
                0
            }])
        })
    }

    #[test]
    fn recovers_a_small_motion_between_two_views() {
        let cam = Camera::new(&Intrinsics::tum_freiburg1(), 320, 240);
        let cam = Camera {
            fx: cam.fx / 2.0,
            fy: cam.fy / 2.0,
            cx: cam.cx / 2.0,
            cy: cam.cy / 2.0,
            ..cam
        };
        let a = Isometry3::identity();
        let b = Isometry3::new(
            Vector3::new(0.03, -0.02, 0.04),
            Vector3::new(0.02, -0.03, 0.01),
        );
        let grid = UndistortGrid::new(&cam);
        let ra = Surface::from_depth(&cam, &grid, &render(&cam, &a), 8.0);
        let rb = Surface::from_depth(&cam, &grid, &render(&cam, &b), 8.0);
        // moving = b's points, into a's frame: a⁻¹ b = b.
        let res = align(&cam, &ra, &rb, Isometry3::identity(), 20).expect("converges");
        let err = res.pose.inverse() * b;
        assert!(err.translation.vector.norm() < 2e-3, "{:?}", res.pose);
        assert!(err.rotation.angle() < 2e-3, "{:?}", res.pose);
    }
}
