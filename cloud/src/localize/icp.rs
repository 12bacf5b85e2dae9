//! Point-to-plane ICP on the depth images (which arrive bit-exact), with
//! projective data association (KinectFusion style) and a Huber weight:
//! the geometric term that keeps tracking when the decoded colour is soft.
//! Hand-written: a few dozen lines of Gauss–Newton on a 6-vector; no crate
//! does projective point-to-plane ICP on an organised depth image.

use nalgebra::{Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use semlink_rgbd::DepthImage;

use super::camera::{Camera, UndistortGrid, STEP};

/// A normal is the cross product of the points this many grid cells either
/// side (central differences, 16 px across at STEP 4). Neighbouring cells are
/// too close for Kinect-like depth: 4 px apart at 2.5 m is 1.9 cm laterally,
/// about one step of its disparity quantisation, so their normals mostly face
/// the camera whatever the surface does, and point-to-plane ICP slid along walls
/// (a `semlink-sim` sequence facing walls and a person: 98 cm ATE, 2.1 with
/// these normals and the motion model's prediction as ICP's start).
pub const NORMAL_RADIUS_CELLS: u32 = 2;
/// How far (relative to its depth) a point may lie off the midpoint of its
/// neighbours and still be on a plane: Kinect-like noise is ~1.4 cm at 3 m.
const CREASE_REL: f64 = 0.02;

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
        // Depth discontinuities make no plane: each cell's step along the span
        // within 5 % of its depth (a floor seen at a grazing angle changes
        // depth fast, but steadily).
        let smooth = |cells: &mut dyn Iterator<Item = (u32, u32)>| {
            let mut last: Option<Point3<f64>> = None;
            for (c, r) in cells {
                let q = at(c, r)?;
                if last.is_some_and(|l| (q.z - l.z).abs() > 0.05 * l.z) {
                    return None;
                }
                last = Some(q);
            }
            last
        };
        let radius = NORMAL_RADIUS_CELLS;
        let mut normals = vec![None; points.len()];
        for r in radius..rows.saturating_sub(radius) {
            for c in radius..cols.saturating_sub(radius) {
                let Some(p) = at(c, r) else {
                    continue;
                };
                let (Some(left), Some(right), Some(up), Some(down)) = (
                    smooth(&mut (0..=radius).map(|k| (c - k, r))),
                    smooth(&mut (0..=radius).map(|k| (c + k, r))),
                    smooth(&mut (0..=radius).map(|k| (c, r - k))),
                    smooth(&mut (0..=radius).map(|k| (c, r + k))),
                ) else {
                    continue;
                };
                // A crease (floor meeting wall) is no plane either: its point
                // lies off the midpoints of its neighbours, and the normal across
                // it would be the two planes' average.
                let bend = CREASE_REL * p.z;
                if (p - left.lerp(&right, 0.5)).norm() > bend
                    || (p - up.lerp(&down, 0.5)).norm() > bend
                {
                    continue;
                }
                let n = (right - left).cross(&(down - up));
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
    /// How well the worst-observed direction of the pose is fixed by the
    /// surfaces: the smallest eigenvalue of the last step's information per
    /// point, rotations in units of the scene's mean depth (1 for a plane
    /// facing the camera, along its normal). A bare wall leaves its in-plane
    /// translations and the turn about its normal near 0: ICP then slides.
    pub min_information: f64,
}

/// The smallest eigenvalue of `h` per point, its rotation block scaled by
/// the mean depth so that turning and moving compare on one scale.
fn min_information(h: &Matrix6<f64>, n: usize, mean_depth: f64) -> f64 {
    let d = mean_depth.max(0.1);
    let s = Matrix6::from_diagonal(&Vector6::new(1.0, 1.0, 1.0, 1.0 / d, 1.0 / d, 1.0 / d));
    let scaled = s * h * s / n.max(1) as f64;
    scaled.symmetric_eigenvalues().min()
}

fn exp_se3(xi: &Vector6<f64>) -> Isometry3<f64> {
    // Small steps: first-order translation is fine, rotation exact.
    let rot = UnitQuaternion::from_scaled_axis(Vector3::new(xi[3], xi[4], xi[5]));
    Isometry3::from_parts(Translation3::new(xi[0], xi[1], xi[2]), rot)
}

/// Projective association: a moving point pairs with the reference cell it
/// projects into when within this distance along the cell's normal, the
/// distance shrinking by `ASSOCIATION_SHRINK` per solve down to
/// `ASSOCIATION_MIN_M`.
pub(crate) const ASSOCIATION_START_M: f64 = 0.10;
pub(crate) const ASSOCIATION_SHRINK: f64 = 0.6;
pub(crate) const ASSOCIATION_MIN_M: f64 = 0.02;
/// Huber's kernel on the point-to-plane distance.
const HUBER_M: f64 = 0.01;

/// One moving point paired with the reference surface.
pub(crate) struct Pairing {
    /// The point in the moving surface's frame.
    pub moving: Point3<f64>,
    /// The same point in the reference's frame.
    pub in_reference: Point3<f64>,
    /// The reference cell's normal (reference frame).
    pub normal: Vector3<f64>,
    /// Signed point-to-plane distance.
    pub distance: f64,
    /// Huber's weight of `distance`.
    pub weight: f64,
}

/// `moving`'s points with a normal, placed by `reference_from_moving`,
/// paired with the `reference` cells they project into within `max_distance_m`
/// (ICP's association, shared with the tracker's depth term).
pub(crate) fn pairings<'a>(
    cam: &'a Camera,
    reference: &'a Surface,
    moving: &'a Surface,
    reference_from_moving: Isometry3<f64>,
    max_distance_m: f64,
) -> impl Iterator<Item = Pairing> + 'a {
    moving
        .points
        .iter()
        .zip(&moving.normals)
        .filter_map(move |(p, n_mov)| {
            let (Some(p), Some(_)) = (p, n_mov) else {
                return None;
            };
            let q = reference_from_moving * p;
            let (r_pt, r_n) = reference.lookup(cam, &q)?;
            let e = r_n.dot(&(q - r_pt));
            if e.abs() > max_distance_m {
                return None;
            }
            let weight = if e.abs() <= HUBER_M {
                1.0
            } else {
                HUBER_M / e.abs()
            };
            Some(Pairing {
                moving: *p,
                in_reference: q,
                normal: r_n,
                distance: e,
                weight,
            })
        })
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
    let mut max_dist = ASSOCIATION_START_M;
    let mut last = None;
    for _ in 0..iterations {
        let mut h = Matrix6::<f64>::zeros();
        let mut g = Vector6::<f64>::zeros();
        let mut n_used = 0usize;
        let mut sq = 0.0;
        let mut depth_sum = 0.0;
        for pair in pairings(cam, reference, moving, pose, max_dist) {
            let (q, r_n, e, w) = (pair.in_reference, pair.normal, pair.distance, pair.weight);
            // d e / d xi for a left perturbation: [n, q x n].
            let qxn = q.coords.cross(&r_n);
            let j = Vector6::new(r_n.x, r_n.y, r_n.z, qxn.x, qxn.y, qxn.z);
            h += w * j * j.transpose();
            g += w * j * e;
            n_used += 1;
            sq += e * e;
            depth_sum += q.z;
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
            min_information: min_information(&h, n_used, depth_sum / n_used as f64),
        });
        max_dist = (max_dist * ASSOCIATION_SHRINK).max(ASSOCIATION_MIN_M);
        if step.norm() < 1e-6 {
            break;
        }
    }
    last
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use semlink_proto::Intrinsics;

    /// A synthetic depth image: a floor, a wall and a box, seen from `pose`.
    pub(crate) fn render(cam: &Camera, pose: &Isometry3<f64>) -> DepthImage {
        // Planes: z = 3 (wall), y = 1 (floor), x = -0.8 (side wall).
        render_planes(cam, pose, &[(2, 3.0), (1, 1.0), (0, -0.8)])
    }

    /// Depth of axis-aligned planes `(axis, offset)` seen from `pose`.
    fn render_planes(cam: &Camera, pose: &Isometry3<f64>, planes: &[(usize, f64)]) -> DepthImage {
        let inv = pose.inverse();
        DepthImage::from_fn(cam.width, cam.height, |u, v| {
            let (x, y) = cam.undistort_normalized(f64::from(u), f64::from(v));
            let dir = pose.rotation * Vector3::new(x, y, 1.0);
            let o = pose.translation.vector;
            let mut best = f64::INFINITY;
            for &(axis, d) in planes {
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
        // The frames' own size: at 320x240 the floor is 7 grid rows, and
        // normals spanning NORMAL_RADIUS_CELLS either side leave it 3.
        let cam = Camera::new(&Intrinsics::tum_freiburg1(), 640, 480);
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

    /// Depth as a Kinect v1 reports it: disparity quantised to 1/8 pixel
    /// (`semlink-sim`'s model), so that an oblique wall at 2-3 m is a staircase
    /// of ~2 cm steps.
    fn kinect_quantised(z: f64) -> f64 {
        let bf8 = 0.075 * 580.0 * 8.0;
        bf8 / (bf8 / z).round()
    }

    #[test]
    fn normals_of_a_quantised_oblique_wall_follow_the_wall() {
        let cam = Camera::new(&Intrinsics::tum_freiburg1(), 640, 480);
        // The wall z = 2.5 + 0.6 x, turned 31 degrees away from the camera.
        let truth = Vector3::new(0.6, 0.0, -1.0).normalize();
        let depth = DepthImage::from_fn(cam.width, cam.height, |u, v| {
            let (x, _) = cam.undistort_normalized(f64::from(u), f64::from(v));
            let z = 2.5 / (1.0 - 0.6 * x);
            image::Luma([(kinect_quantised(z) * cam.depth_scale) as u16])
        });
        let grid = UndistortGrid::new(&cam);
        let surface = Surface::from_depth(&cam, &grid, &depth, 8.0);
        let mut errors: Vec<f64> = surface
            .normals
            .iter()
            .flatten()
            .map(|n| n.dot(&truth).abs().min(1.0).acos().to_degrees())
            .collect();
        assert!(errors.len() > 10_000, "{} normals", errors.len());
        errors.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        // Normals from neighbouring cells (before): median 16.6 degrees, the
        // staircase's treads facing the camera; these: 5.0.
        assert!(median < 10.0, "median normal error {median:.1} degrees");
    }

    #[test]
    fn a_bare_wall_leaves_directions_free_and_a_corner_does_not() {
        let cam = Camera::new(&Intrinsics::tum_freiburg1(), 640, 480);
        let grid = UndistortGrid::new(&cam);
        // Turned towards the side wall, so that the wall is oblique and its
        // quantised depth a staircase.
        let a = Isometry3::new(Vector3::zeros(), Vector3::new(0.0, -0.4, 0.0));
        let b = a * Isometry3::new(Vector3::new(0.01, 0.0, 0.01), Vector3::new(0.0, 0.01, 0.0));
        // Kinect-quantised, as a sensor gives it (an exact plane makes the
        // normal equations singular, and ICP refuses it outright).
        let surface = |pose: &Isometry3<f64>, planes: &[(usize, f64)]| {
            let mut depth = render_planes(&cam, pose, planes);
            for px in depth.pixels_mut() {
                let z = f64::from(px.0[0]) / cam.depth_scale;
                if z > 0.0 {
                    px.0[0] = (kinect_quantised(z) * cam.depth_scale) as u16;
                }
            }
            Surface::from_depth(&cam, &grid, &depth, 8.0)
        };
        let info = |planes: &[(usize, f64)]| {
            let ra = surface(&a, planes);
            let rb = surface(&b, planes);
            align(&cam, &ra, &rb, Isometry3::identity(), 10)
                .expect("fits")
                .min_information
        };
        let wall = info(&[(2, 3.0)]);
        let corner = info(&[(2, 3.0), (1, 1.0), (0, -0.8)]);
        assert!(wall < 1e-3, "a plane fixes 3 of the 6 directions: {wall}");
        assert!(corner > 0.005, "three planes fix all six: {corner}");
    }
}
