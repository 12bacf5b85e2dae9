//! The room's large planes, fitted once over a whole sequence in the world frame: the
//! up direction, the floor height, table-top heights and walls. Hand-written: the fits
//! are a few histograms and a RANSAC constrained to vertical planes, which no plane
//! fitting library offers as such.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use serde::Serialize;

/// A world-frame point with its unit normal (facing the camera that saw it).
#[derive(Debug, Clone, Copy)]
pub struct WorldSurfel {
    pub point: Vector3<f64>,
    pub normal: Vector3<f64>,
}

/// A vertical plane `normal · p = offset`, `normal` pointing into the room.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct WallPlane {
    pub normal: [f64; 3],
    pub offset: f64,
    pub inliers: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct SceneGeometry {
    pub up: [f64; 3],
    /// Height (`up · p`) of the floor, when the sequence sees one.
    pub floor_height: Option<f64>,
    /// Heights of large horizontal surfaces 0.55–1.15 m above the floor.
    pub table_heights: Vec<f64>,
    pub walls: Vec<WallPlane>,
}

/// Horizontal: normal within this angle of up; vertical: within it of horizontal.
const ORIENTATION_TOL_DEG: f64 = 12.0;
const HEIGHT_BIN_M: f64 = 0.01;
const WALL_DISTANCE_M: f64 = 0.03;
const WALL_NORMAL_TOL_DEG: f64 = 20.0;
/// A wall is tall and the room lies on one side of it: few points are seen behind it.
const WALL_MIN_HEIGHT_M: f64 = 0.8;
const WALL_MAX_BEHIND: f64 = 0.02;
const MAX_WALLS: usize = 8;
const RANSAC_ITERATIONS: usize = 600;
/// Fewer surfels than this on a plane over the whole sequence: too little to trust.
const MIN_PLANE_SAMPLES: usize = 300;

/// `camera_up`: the mean of the cameras' −y axes in the world (a hand-held or robot
/// camera is held roughly upright), refined here by the horizontal surfaces' normals.
/// `camera_height`: the cameras' mean height along `camera_up`, to tell a floor (well
/// below the camera) from a counter top when the floor is never seen.
pub fn fit_scene(
    samples: &[WorldSurfel],
    camera_up: Vector3<f64>,
    camera_centres: &[Vector3<f64>],
    seed: u64,
) -> SceneGeometry {
    let mut up = densest_normal(
        samples,
        camera_up.try_normalize(1e-9).unwrap_or(Vector3::z()),
    );
    let cos_tol = ORIENTATION_TOL_DEG.to_radians().cos();
    for cos in [20f64.to_radians().cos(), cos_tol] {
        let sum: Vector3<f64> = samples
            .iter()
            .filter(|s| s.normal.dot(&up) > cos)
            .map(|s| s.normal)
            .sum();
        if let Some(refined) = sum.try_normalize(1e-9) {
            up = refined;
        }
    }
    let horizontal: Vec<f64> = samples
        .iter()
        .filter(|s| s.normal.dot(&up) > cos_tol)
        .map(|s| s.point.dot(&up))
        .collect();
    let camera_height = if camera_centres.is_empty() {
        f64::INFINITY
    } else {
        camera_centres.iter().map(|c| c.dot(&up)).sum::<f64>() / camera_centres.len() as f64
    };
    let floor_height = floor_height(&horizontal, camera_height);
    let table_heights = floor_height
        .map(|f| table_heights(&horizontal, f))
        .unwrap_or_default();
    let sin_tol = ORIENTATION_TOL_DEG.to_radians().sin();
    let vertical: Vec<WorldSurfel> = samples
        .iter()
        .filter(|s| s.normal.dot(&up).abs() < sin_tol)
        .copied()
        .collect();
    let walls = fit_walls(&vertical, samples, &up, seed);
    SceneGeometry {
        up: up.into(),
        floor_height,
        table_heights,
        walls,
    }
}

/// The surfel normal within 60° of `guess` that most other normals lie within 10° of:
/// the horizontal surfaces' normal. The cameras' mean −y axis alone can be far off (a
/// camera rolled on purpose, as in TUM's fr1/rpy).
fn densest_normal(samples: &[WorldSurfel], guess: Vector3<f64>) -> Vector3<f64> {
    let near: Vec<Vector3<f64>> = samples
        .iter()
        .filter(|s| s.normal.dot(&guess) > 0.5)
        .map(|s| s.normal)
        .collect();
    if near.is_empty() {
        return guess;
    }
    let voters: Vec<&Vector3<f64>> = near.iter().step_by(near.len() / 20_000 + 1).collect();
    let cos10 = 10f64.to_radians().cos();
    near.iter()
        .step_by(near.len() / 1000 + 1)
        .max_by_key(|c| voters.iter().filter(|v| v.dot(c) > cos10).count())
        .copied()
        .unwrap_or(guess)
}

struct Histogram {
    min: f64,
    counts: Vec<usize>,
}

impl Histogram {
    fn of(values: &[f64]) -> Option<Self> {
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !min.is_finite() || !max.is_finite() || max - min > 100.0 {
            return None;
        }
        let mut counts = vec![0; ((max - min) / HEIGHT_BIN_M) as usize + 1];
        for v in values {
            counts[((v - min) / HEIGHT_BIN_M) as usize] += 1;
        }
        Some(Self { min, counts })
    }

    fn height(&self, bin: usize) -> f64 {
        self.min + (bin as f64 + 0.5) * HEIGHT_BIN_M
    }

    fn bin(&self, h: f64) -> usize {
        (((h - self.min) / HEIGHT_BIN_M).max(0.0) as usize).min(self.counts.len() - 1)
    }

    /// Count in a 3-bin window: the peaks of noisy planes spread over neighbours.
    fn smoothed(&self, bin: usize) -> usize {
        let lo = bin.saturating_sub(1);
        let hi = (bin + 1).min(self.counts.len() - 1);
        self.counts[lo..=hi].iter().sum()
    }

    /// Mean height of the values within ±2 bins of `bin`'s peak.
    fn refine(&self, values: &[f64], bin: usize) -> f64 {
        let c = self.height(bin);
        let near: Vec<f64> = values
            .iter()
            .copied()
            .filter(|v| (v - c).abs() <= 2.0 * HEIGHT_BIN_M)
            .collect();
        if near.is_empty() {
            c
        } else {
            near.iter().sum::<f64>() / near.len() as f64
        }
    }
}

/// The lowest strong horizontal peak, if it lies at least 0.9 m below the cameras.
fn floor_height(horizontal: &[f64], camera_height: f64) -> Option<f64> {
    let hist = Histogram::of(horizontal)?;
    let total = horizontal.len();
    // Robust minimum: skip the lowest 0.5 % (noise below the floor).
    let mut acc = 0;
    let mut start = 0;
    for (i, c) in hist.counts.iter().enumerate() {
        acc += c;
        if acc * 200 >= total {
            start = i;
            break;
        }
    }
    let end = hist.bin(hist.height(start) + 0.15);
    let peak = (start..=end).max_by_key(|&b| hist.smoothed(b))?;
    if hist.smoothed(peak) * 50 < total || hist.smoothed(peak) < MIN_PLANE_SAMPLES {
        return None;
    }
    let h = hist.refine(horizontal, peak);
    (camera_height - h > 0.9).then_some(h)
}

/// Up to two strong horizontal peaks 0.55–1.15 m above the floor.
fn table_heights(horizontal: &[f64], floor: f64) -> Vec<f64> {
    let Some(hist) = Histogram::of(horizontal) else {
        return Vec::new();
    };
    let (lo, hi) = (hist.bin(floor + 0.55), hist.bin(floor + 1.15));
    let mut peaks: Vec<usize> = (lo..=hi)
        .filter(|&b| {
            let s = hist.smoothed(b);
            s * 20 >= horizontal.len()
                && s >= MIN_PLANE_SAMPLES
                && (b.saturating_sub(5)..=(b + 5).min(hist.counts.len() - 1))
                    .all(|o| hist.smoothed(o) <= s)
        })
        .collect();
    peaks.sort_by_key(|&b| std::cmp::Reverse(hist.smoothed(b)));
    peaks.dedup_by(|a, b| a.abs_diff(*b) < 5);
    peaks
        .into_iter()
        .take(2)
        .map(|b| hist.refine(horizontal, b))
        .collect()
}

/// Vertical planes by RANSAC on the vertical surfels, largest first.
fn fit_walls(
    vertical: &[WorldSurfel],
    all: &[WorldSurfel],
    up: &Vector3<f64>,
    seed: u64,
) -> Vec<WallPlane> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let cos_normal = WALL_NORMAL_TOL_DEG.to_radians().cos();
    let mut remaining: Vec<WorldSurfel> = vertical.to_vec();
    let min_inliers = (vertical.len() / 33).max(MIN_PLANE_SAMPLES);
    let mut walls = Vec::new();
    while walls.len() < MAX_WALLS && remaining.len() >= min_inliers {
        let mut best: Option<(Vector3<f64>, f64, usize)> = None;
        for _ in 0..RANSAC_ITERATIONS {
            let a = remaining[rng.random_range(0..remaining.len())];
            let b = remaining[rng.random_range(0..remaining.len())];
            let Some(mut n) = (b.point - a.point).cross(up).try_normalize(1e-6) else {
                continue;
            };
            if n.dot(&a.normal) < 0.0 {
                n = -n;
            }
            if n.dot(&a.normal) < cos_normal || n.dot(&b.normal) < cos_normal {
                continue;
            }
            let d = n.dot(&a.point);
            let count = remaining
                .iter()
                .filter(|s| is_on(s, &n, d, cos_normal))
                .count();
            if best.is_none_or(|(_, _, c)| count > c) {
                best = Some((n, d, count));
            }
        }
        let Some((n, d, count)) = best else { break };
        if count < min_inliers {
            break;
        }
        let (inliers, rest): (Vec<WorldSurfel>, Vec<WorldSurfel>) =
            remaining.iter().partition(|s| is_on(s, &n, d, cos_normal));
        remaining = rest;
        let heights = inliers.iter().map(|s| s.point.dot(up));
        let (lo, hi) = heights.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), h| {
            (lo.min(h), hi.max(h))
        });
        let behind = all.iter().filter(|s| n.dot(&s.point) - d < -0.10).count();
        tracing::debug!(
            count,
            height = hi - lo,
            behind,
            all = all.len(),
            "wall candidate"
        );
        if hi - lo >= WALL_MIN_HEIGHT_M && (behind as f64) < WALL_MAX_BEHIND * all.len() as f64 {
            walls.push(WallPlane {
                normal: n.into(),
                offset: d,
                inliers: count,
            });
        }
    }
    walls
}

fn is_on(s: &WorldSurfel, n: &Vector3<f64>, d: f64, cos_normal: f64) -> bool {
    (n.dot(&s.point) - d).abs() < WALL_DISTANCE_M && n.dot(&s.normal) > cos_normal
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A box room 4 x 3 m, 2.5 m high, z up, seen from inside, plus a table top at 0.75 m.
    fn room() -> Vec<WorldSurfel> {
        let mut s = Vec::new();
        let mut push = |p: [f64; 3], n: [f64; 3]| {
            s.push(WorldSurfel {
                point: Vector3::from(p),
                normal: Vector3::from(n),
            })
        };
        for i in 0..40 {
            for j in 0..30 {
                let (x, y) = (i as f64 * 0.1, j as f64 * 0.1);
                push([x, y, 0.0], [0.0, 0.0, 1.0]);
            }
            for k in 0..25 {
                let (x, z) = (i as f64 * 0.1, k as f64 * 0.1);
                push([x, 0.0, z], [0.0, 1.0, 0.0]);
                push([x, 3.0, z], [0.0, -1.0, 0.0]);
            }
        }
        for j in 0..30 {
            for k in 0..25 {
                let (y, z) = (j as f64 * 0.1, k as f64 * 0.1);
                push([0.0, y, z], [1.0, 0.0, 0.0]);
            }
        }
        for i in 0..20 {
            for j in 0..20 {
                push(
                    [1.5 + i as f64 * 0.05, 1.0 + j as f64 * 0.05, 0.75],
                    [0.0, 0.0, 1.0],
                );
            }
        }
        s
    }

    #[test]
    fn finds_the_floor_the_table_and_the_walls() {
        let cams = vec![Vector3::new(2.0, 1.5, 1.4)];
        let g = fit_scene(&room(), Vector3::new(0.1, 0.0, 1.0), &cams, 7);
        assert!(
            (Vector3::from(g.up) - Vector3::z()).norm() < 1e-6,
            "{:?}",
            g.up
        );
        let f = g.floor_height.expect("floor");
        assert!(f.abs() < 0.01, "{f}");
        assert_eq!(g.table_heights.len(), 1, "{:?}", g.table_heights);
        assert!((g.table_heights[0] - 0.75).abs() < 0.01);
        assert_eq!(g.walls.len(), 3, "{:?}", g.walls);
        for w in &g.walls {
            let n = Vector3::from(w.normal);
            assert!(n.z.abs() < 1e-9);
            // Into the room: the room's centre is on the normal's side.
            assert!(n.dot(&Vector3::new(2.0, 1.5, 1.0)) > w.offset);
        }
    }

    #[test]
    fn a_counter_near_the_cameras_is_not_a_floor() {
        let top: Vec<WorldSurfel> = (0..2000)
            .map(|i| WorldSurfel {
                point: Vector3::new(i as f64 * 0.001, 0.0, 0.9),
                normal: Vector3::z(),
            })
            .collect();
        let cams = vec![Vector3::new(0.0, 0.0, 1.4)];
        let g = fit_scene(&top, Vector3::z(), &cams, 1);
        assert_eq!(g.floor_height, None);
    }
}
