//! Finding a dump's colour camera from its own frames, without ground truth:
//! depth edges (where the depth jumps) are object outlines, and the colour image
//! has its strongest gradients at those outlines only where it is registered.
//! The colour camera is the one under which the depth edges, projected into the
//! colour image, land on the strongest colour gradients (edge alignment, as
//! depth/colour calibration tools without a target do).

use argmin::core::{CostFunction, Error as ArgminError, Executor};
use argmin::solver::neldermead::NelderMead;
use image::RgbImage;
use semlink_proto::Intrinsics;

use super::{ColourCamera, MAX_COLOUR_OFFSET_M};
use crate::frame::{check_depth_matches, DepthImage};
use crate::{RgbdError, RgbdResult};

/// Registration pays only where it lines the edges up this much better than
/// taking the depth as registered. 7-Scenes' Kinect reads 2.05x; registered
/// frames read 1.00x where colour and depth are taken at one instant (rendered,
/// or registered by this module), but TUM fr1/rpy's, up to 11 ms apart in fast
/// turns, read 1.25x (20 frames over its first 100) to 1.30x (its first 5):
/// motion, not a second camera. 1.6 sits between.
pub const MIN_REGISTRATION_GAIN: f64 = 1.6;
/// A depth step this large between neighbours is an object's outline.
const DEPTH_EDGE_M: f64 = 0.1;
/// Edge points kept per frame (evenly spread): enough for the 5 parameters, few
/// enough that one candidate costs well under a millisecond per frame.
const MAX_EDGE_POINTS_PER_FRAME: usize = 4000;
/// Fewer edge points than this over all frames say nothing about registration.
const MIN_EDGE_POINTS: usize = 500;
const MAX_ITERATIONS: u64 = 600;

/// The colour camera found, and how well the edges line up under it (mean colour
/// gradient at the projected depth edges) against taking the depth as registered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegistrationEstimate {
    pub colour: ColourCamera,
    pub alignment: f64,
    pub alignment_as_registered: f64,
    pub edge_points: usize,
}

impl RegistrationEstimate {
    /// How many times better the edges line up registered than not.
    pub fn gain(&self) -> f64 {
        if self.alignment_as_registered > 0.0 {
            self.alignment / self.alignment_as_registered
        } else {
            f64::INFINITY
        }
    }

    pub fn worth_registering(&self) -> bool {
        self.gain() >= MIN_REGISTRATION_GAIN
    }
}

/// Estimates the colour camera (one focal length at the depth camera's aspect,
/// principal point, and the offset across the image plane) from a few frames of
/// one sensor, spread over a recording so that they see edges at many depths.
pub fn estimate_colour_camera(
    frames: &[(RgbImage, DepthImage)],
    depth_camera: &Intrinsics,
) -> RgbdResult<RegistrationEstimate> {
    let edges = frames
        .iter()
        .map(|(rgb, depth)| EdgeFrame::new(rgb, depth, depth_camera))
        .collect::<RgbdResult<Vec<_>>>()?;
    let edge_points = edges.iter().map(|e| e.points.len()).sum();
    if edge_points < MIN_EDGE_POINTS {
        return Err(RgbdError::Unsupported(format!(
            "registration: {edge_points} depth edge points in {} frames, {MIN_EDGE_POINTS} needed",
            frames.len()
        )));
    }
    let problem = Alignment {
        edges,
        depth_camera: depth_camera.clone(),
    };
    let as_registered = ColourCamera::same_as(depth_camera);
    let alignment_as_registered = problem.score(&as_registered);
    let start = coarse_start(&problem);
    let step = [10.0, 10.0, 10.0, 0.01, 0.01];
    let mut simplex = vec![start.clone()];
    for (i, s) in step.iter().enumerate() {
        let mut p = start.clone();
        p[i] += s;
        simplex.push(p);
    }
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(1e-4)
        .map_err(|e| RgbdError::Unsupported(format!("registration: {e}")))?;
    let best = Executor::new(&problem, solver)
        .configure(|s| s.max_iters(MAX_ITERATIONS))
        .run()
        .map_err(|e| RgbdError::Unsupported(format!("registration: {e}")))?
        .state
        .best_param
        .unwrap_or(start);
    let mut colour = problem.camera(&best);
    let mut alignment = problem.score(&colour);
    if alignment < alignment_as_registered {
        (colour, alignment) = (as_registered, alignment_as_registered);
    }
    Ok(RegistrationEstimate {
        colour,
        alignment,
        alignment_as_registered,
        edge_points,
    })
}

/// The best of a coarse grid, so that the simplex starts in the right basin: the
/// alignment is flat a few pixels away from an edge.
fn coarse_start(problem: &Alignment) -> Vec<f64> {
    let k = &problem.depth_camera;
    let mut best = (f64::NEG_INFINITY, vec![k.fx, k.cx, k.cy, 0.0, 0.0]);
    for focal in [0.84, 0.87, 0.90, 0.93, 0.96, 1.0, 1.04] {
        for dcx in [-15.0, 0.0, 15.0] {
            for dcy in [-15.0, 0.0, 15.0] {
                for ox in [-0.03, 0.0, 0.03] {
                    let p = vec![k.fx * focal, k.cx + dcx, k.cy + dcy, ox, 0.0];
                    let s = problem.score(&problem.camera(&p));
                    if s > best.0 {
                        best = (s, p);
                    }
                }
            }
        }
    }
    best.1
}

/// One frame's colour gradient magnitude and its depth edges.
struct EdgeFrame {
    gradient: Vec<f32>,
    width: usize,
    height: usize,
    /// `(u, v, z)`: the near side of each depth step, in depth pixels and metres.
    points: Vec<[f64; 3]>,
}

impl EdgeFrame {
    fn new(rgb: &RgbImage, depth: &DepthImage, k: &Intrinsics) -> RgbdResult<Self> {
        let (w, h) = rgb.dimensions();
        check_depth_matches(rgb, depth)?;
        let grey = image::imageops::blur(&crate::frame::luma(rgb), 1.0);
        let (width, height) = (w as usize, h as usize);
        let at = |u: usize, v: usize| f32::from(grey.get_pixel(u as u32, v as u32)[0]);
        let mut gradient = vec![0.0f32; width * height];
        for v in 1..height.saturating_sub(1) {
            for u in 1..width.saturating_sub(1) {
                let gx = at(u + 1, v - 1) + 2.0 * at(u + 1, v) + at(u + 1, v + 1)
                    - at(u - 1, v - 1)
                    - 2.0 * at(u - 1, v)
                    - at(u - 1, v + 1);
                let gy = at(u - 1, v + 1) + 2.0 * at(u, v + 1) + at(u + 1, v + 1)
                    - at(u - 1, v - 1)
                    - 2.0 * at(u, v - 1)
                    - at(u + 1, v - 1);
                gradient[v * width + u] = gx.hypot(gy);
            }
        }
        let z = |u: usize, v: usize| {
            let d = depth.get_pixel(u as u32, v as u32)[0];
            (d > 0).then(|| f64::from(d) / k.depth_scale)
        };
        let mut points = Vec::new();
        for v in 0..height {
            for u in 0..width {
                let Some(z0) = z(u, v) else { continue };
                for (nu, nv) in [(u + 1, v), (u, v + 1)] {
                    if nu >= width || nv >= height {
                        continue;
                    }
                    match z(nu, nv) {
                        Some(z1) if z1 - z0 > DEPTH_EDGE_M => points.push([u as f64, v as f64, z0]),
                        Some(z1) if z0 - z1 > DEPTH_EDGE_M => {
                            points.push([nu as f64, nv as f64, z1])
                        }
                        _ => {}
                    }
                }
            }
        }
        let keep = points.len().div_ceil(MAX_EDGE_POINTS_PER_FRAME).max(1);
        let points = points.into_iter().step_by(keep).collect();
        Ok(Self {
            gradient,
            width,
            height,
            points,
        })
    }

    /// Sum of the gradient at the points' projections and how many landed inside.
    fn gather(&self, colour: &ColourCamera, k: &Intrinsics) -> (f64, usize) {
        let (mut sum, mut n) = (0.0, 0usize);
        let (w, h) = (self.width as f64, self.height as f64);
        for &[u, v, z] in &self.points {
            let [uc, vc] = colour.project(k, u, v, Some(z));
            if !(uc >= 0.0 && vc >= 0.0 && uc < w - 1.0 && vc < h - 1.0) {
                continue;
            }
            // Both are >= 0 here, where `as` truncates as floor would.
            let (u0, v0) = (uc as usize, vc as usize);
            let (a, b) = (uc - u0 as f64, vc - v0 as f64);
            let g = |u: usize, v: usize| f64::from(self.gradient[v * self.width + u]);
            sum += (g(u0, v0) * (1.0 - a) + g(u0 + 1, v0) * a) * (1.0 - b)
                + (g(u0, v0 + 1) * (1.0 - a) + g(u0 + 1, v0 + 1) * a) * b;
            n += 1;
        }
        (sum, n)
    }
}

struct Alignment {
    edges: Vec<EdgeFrame>,
    depth_camera: Intrinsics,
}

impl Alignment {
    /// `[focal, cx, cy, offset x, offset y]` as a colour camera.
    fn camera(&self, p: &[f64]) -> ColourCamera {
        let k = &self.depth_camera;
        ColourCamera {
            fx: p[0],
            fy: p[0] * k.fy / k.fx,
            cx: p[1],
            cy: p[2],
            offset_m: [p[3], p[4], 0.0],
        }
    }

    /// Mean colour gradient at the projected edges; 0 for a camera no sensor head has.
    fn score(&self, c: &ColourCamera) -> f64 {
        let k = &self.depth_camera;
        let plausible = (0.5 * k.fx..=1.5 * k.fx).contains(&c.fx)
            && c.offset_m.iter().all(|o| o.abs() <= MAX_COLOUR_OFFSET_M);
        if !plausible {
            return 0.0;
        }
        let (sum, n) = self
            .edges
            .iter()
            .map(|e| e.gather(c, k))
            .fold((0.0, 0), |(s, n), (s1, n1)| (s + s1, n + n1));
        // Half the edges must stay in view: a camera that looks past them all
        // would score on whatever few it keeps.
        let total: usize = self.edges.iter().map(|e| e.points.len()).sum();
        if n == 0 || 2 * n < total {
            0.0
        } else {
            sum / n as f64
        }
    }
}

impl CostFunction for &Alignment {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, p: &Self::Param) -> Result<f64, ArgminError> {
        Ok(-self.score(&self.camera(p)))
    }
}
