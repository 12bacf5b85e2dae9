//! The camera trajectory: a smooth closed loop through the free middle of the
//! room (a rounded rectangle with a gentle lateral wobble), driven forward like a
//! robot that slows down in turns, with yaw sweeps, pitch nods and height changes
//! on their own clocks so that repeated laps see the room from new angles.
//!
//! Camera frame: x right, y down, z forward. World: z up, the room in x, y ≥ 0.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use rand::Rng;

use crate::aim::{look_offsets, view_score, Target};
use crate::geometry::V3;

/// Upper bound of the heading rate the path's speed profile allows (rad/s).
const MAX_HEADING_RATE: f64 = 25.0 * PI / 180.0;
/// Upper bound of the aim's turning rate at the top speed (rad/s).
const MAX_AIM_RATE: f64 = 18.0 * PI / 180.0;
/// Upper bound of the yaw sweep's own rate (rad/s).
const MAX_SWEEP_RATE: f64 = 12.0 * PI / 180.0;
/// Top nominal speed (m/s).
const MAX_SPEED: f64 = 0.58;
/// Sample spacing along the loop.
const STEP_M: f64 = 0.01;

/// `mean + amp * sin(2π t / period + phase)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Wave {
    mean: f64,
    amp: f64,
    period_s: f64,
    phase: f64,
}

impl Wave {
    fn at(&self, t: f64) -> f64 {
        self.mean + self.amp * (TAU * t / self.period_s + self.phase).sin()
    }

    fn random(rng: &mut impl Rng, mean: (f64, f64), amp: (f64, f64), period: (f64, f64)) -> Self {
        Self {
            mean: rng.random_range(mean.0..=mean.1),
            amp: rng.random_range(amp.0..=amp.1),
            period_s: rng.random_range(period.0..=period.1),
            phase: rng.random_range(0.0..TAU),
        }
    }
}

#[derive(Debug, Clone)]
pub struct CameraPath {
    /// One lap, closed: the last sample equals the first.
    xy: Vec<[f64; 2]>,
    heading: Vec<f64>,
    /// Arc length at each sample.
    s: Vec<f64>,
    /// Where the camera looks, relative to the heading (rad).
    look: Vec<f64>,
    /// Time at each sample during the first lap.
    t: Vec<f64>,
    lap_s: f64,
    /// Time along the loop at which a sequence starts.
    start_s: f64,
    heading_per_lap: f64,
    height: Wave,
    sweep: Wave,
    pitch: Wave,
}

impl CameraPath {
    /// A random loop in a room `[0, room_x] × [0, room_y]`, at least `0.5 m` from the walls.
    pub fn random(rng: &mut impl Rng, room_x: f64, room_y: f64) -> Self {
        let wobble = rng.random_range(0.0..0.1);
        // Half sizes leave a band of 1.05–1.6 m along the walls for furniture.
        let (band_x, band_y) = (rng.random_range(1.05..1.6), rng.random_range(1.05..1.6));
        let half = |len: f64, band: f64| (len / 2.0 - band).max(0.45).min(len / 2.0 - 0.5);
        let (a, b) = (half(room_x, band_x), half(room_y, band_y));
        let rc = rng.random_range(0.45..0.9f64).min(a).min(b);
        let center = [room_x / 2.0, room_y / 2.0];
        let mut xy = rounded_rectangle(center, a, b, rc, wobble, rng.random_range(0.0..TAU));
        // Start half-way along the first straight, away from any turn.
        let mid = ((a - rc) / STEP_M) as usize;
        let last = xy.len() - 1;
        xy.rotate_left(mid.min(last));
        let clockwise = rng.random_bool(0.5);
        if clockwise {
            xy.reverse();
        }
        // Until `aim_at` knows the furniture: ahead and across the room (left
        // of the heading when going counter-clockwise).
        let inward = if clockwise { -1.0 } else { 1.0 };
        let bias = inward * rng.random_range(20f64..50.0).to_radians();
        let v_mean = rng.random_range(0.38..0.5f64).min(MAX_SPEED - 0.08);
        let v_amp = rng.random_range(0.0..0.08);
        let v_phase = rng.random_range(0.0..TAU);
        let sweep_amp = rng.random_range(8f64..25.0).to_radians();
        let sweep_period = rng
            .random_range(8.0..14.0f64)
            .max(sweep_amp * TAU / MAX_SWEEP_RATE);
        let sweep = Wave {
            mean: 0.0,
            amp: sweep_amp,
            period_s: sweep_period,
            phase: rng.random_range(0.0..TAU),
        };
        let height = Wave::random(rng, (0.8, 1.4), (0.02, 0.15), (6.0, 12.0));
        let pitch = Wave::random(rng, (-18.0, -6.0), (3.0, 8.0), (5.0, 10.0));
        let pitch = Wave {
            mean: pitch.mean.to_radians(),
            amp: pitch.amp.to_radians(),
            ..pitch
        };
        let mut path = Self::from_loop(xy, |s, len| {
            v_mean + v_amp * (TAU * 2.0 * s / len + v_phase).sin()
        })
        .with_motion(height, sweep, pitch);
        path.look.iter_mut().for_each(|l| *l = bias);
        path
    }

    /// Aims the camera along the loop at the most target weight in view, and
    /// starts the sequence where the view is best (so that short ones see furniture).
    pub fn aim_at(&mut self, targets: &[Target]) {
        let slope = MAX_AIM_RATE / MAX_SPEED;
        self.look = look_offsets(&self.xy, &self.heading, &self.s, targets, slope);
        let best = (0..self.xy.len() - 1)
            .map(|i| {
                (
                    view_score(self.xy[i], self.heading[i] + self.look[i], targets),
                    i,
                )
            })
            .fold((f64::NEG_INFINITY, 0), |a, b| if b.0 > a.0 { b } else { a });
        self.start_s = self.t[best.1];
    }

    fn with_motion(mut self, height: Wave, sweep: Wave, pitch: Wave) -> Self {
        self.height = height;
        self.sweep = sweep;
        self.pitch = pitch;
        self
    }

    /// Timing along a closed polyline (first point not repeated) for a nominal
    /// speed `v(s, lap_length)`, slowed where the turn would be too fast.
    fn from_loop(mut xy: Vec<[f64; 2]>, v_nominal: impl Fn(f64, f64) -> f64) -> Self {
        xy.push(xy[0]);
        let n = xy.len();
        let mut s = vec![0.0; n];
        let mut heading = vec![0.0; n];
        for i in 1..n {
            let (dx, dy) = (xy[i][0] - xy[i - 1][0], xy[i][1] - xy[i - 1][1]);
            s[i] = s[i - 1] + dx.hypot(dy);
            let h = dy.atan2(dx);
            let prev = if i == 1 { h } else { heading[i - 1] };
            heading[i] = prev + wrap(h - prev);
        }
        heading[0] = heading[1];
        let len = s[n - 1];
        // Curvature per sample, then the worst within ±0.3 m so the camera slows before a turn.
        let kappa: Vec<f64> = (0..n)
            .map(|i| {
                let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
                ((heading[b] - heading[a]) / (s[b] - s[a]).max(1e-9)).abs()
            })
            .collect();
        let w = (0.3 / STEP_M) as usize;
        let v: Vec<f64> = (0..n)
            .map(|i| {
                let k = (i.saturating_sub(w)..(i + w + 1).min(n))
                    .map(|j| kappa[j])
                    .fold(0.0, f64::max);
                v_nominal(s[i], len).min(MAX_HEADING_RATE / k.max(1e-9))
            })
            .collect();
        let mut t = vec![0.0; n];
        for i in 1..n {
            t[i] = t[i - 1] + (s[i] - s[i - 1]) / (0.5 * (v[i] + v[i - 1]));
        }
        let still = Wave {
            mean: 0.0,
            amp: 0.0,
            period_s: 1.0,
            phase: 0.0,
        };
        Self {
            heading_per_lap: heading[n - 1] - heading[0],
            lap_s: t[n - 1],
            start_s: 0.0,
            xy,
            heading,
            look: vec![0.0; n],
            s,
            t,
            height: Wave { mean: 1.0, ..still },
            sweep: still,
            pitch: still,
        }
    }

    /// Floor positions along one lap, about every `step_m`.
    pub fn corridor(&self, step_m: f64) -> Vec<[f64; 2]> {
        let every = ((step_m / STEP_M).round() as usize).max(1);
        self.xy.iter().step_by(every).copied().collect()
    }

    pub fn lap_seconds(&self) -> f64 {
        self.lap_s
    }

    /// Camera-to-world pose `t_s` seconds after the start.
    pub fn world_from_camera(&self, t_s: f64) -> Isometry3<f64> {
        let t_s = t_s + self.start_s;
        let laps = (t_s / self.lap_s).floor();
        let tau = t_s - laps * self.lap_s;
        let i = self
            .t
            .partition_point(|&x| x <= tau)
            .clamp(1, self.t.len() - 1)
            - 1;
        let f = ((tau - self.t[i]) / (self.t[i + 1] - self.t[i])).clamp(0.0, 1.0);
        let lerp = |a: f64, b: f64| a + (b - a) * f;
        let x = lerp(self.xy[i][0], self.xy[i + 1][0]);
        let y = lerp(self.xy[i][1], self.xy[i + 1][1]);
        let heading = lerp(self.heading[i], self.heading[i + 1]) + laps * self.heading_per_lap;
        let look = lerp(self.look[i], self.look[i + 1]);
        let yaw = heading + look + self.sweep.at(t_s);
        let rotation = camera_rotation(yaw, self.pitch.at(t_s));
        Isometry3::from_parts(Translation3::new(x, y, self.height.at(t_s)), rotation)
    }
}

/// World-from-camera rotation for a camera looking along `yaw` (from +x, about +z),
/// tilted up by `pitch`, without roll.
pub fn camera_rotation(yaw: f64, pitch: f64) -> UnitQuaternion<f64> {
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let forward = V3::new(cp * cy, cp * sy, sp);
    let right = V3::new(sy, -cy, 0.0);
    let down = forward.cross(&right);
    let m = Matrix3::from_columns(&[right, down, forward]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(TAU) - PI
}

/// Counter-clockwise rounded rectangle around `c` with half sizes `a`, `b`, corner
/// radius `rc`, pushed inwards by `wobble * sin(...)` (a whole number of waves per lap).
fn rounded_rectangle(
    c: [f64; 2],
    a: f64,
    b: f64,
    rc: f64,
    wobble: f64,
    phase: f64,
) -> Vec<[f64; 2]> {
    let (sa, sb) = (a - rc, b - rc);
    // Straight edges (start, direction, length), each followed by a 90° arc.
    let edges = [
        ([c[0] - sa, c[1] - b], [1.0, 0.0], 2.0 * sa),
        ([c[0] + a, c[1] - sb], [0.0, 1.0], 2.0 * sb),
        ([c[0] + sa, c[1] + b], [-1.0, 0.0], 2.0 * sa),
        ([c[0] - a, c[1] + sb], [0.0, -1.0], 2.0 * sb),
    ];
    let arc_len = rc * FRAC_PI_2;
    let perimeter: f64 = edges.iter().map(|e| e.2 + arc_len).sum();
    let waves = (perimeter / 3.0).round().max(1.0);
    let n = (perimeter / STEP_M).ceil() as usize;
    (0..n)
        .map(|k| {
            let mut s = k as f64 * perimeter / n as f64;
            let mut out = ([0.0; 2], [1.0, 0.0]);
            for (q, (start, dir, len)) in edges.iter().enumerate() {
                if s <= *len {
                    out = ([start[0] + dir[0] * s, start[1] + dir[1] * s], *dir);
                    break;
                }
                s -= len;
                if s <= arc_len || q == 3 {
                    // Arc after edge q: centre inside the corner, from angle -π/2 + qπ/2.
                    let end = [start[0] + dir[0] * len, start[1] + dir[1] * len];
                    let center = [end[0] - dir[1] * rc, end[1] + dir[0] * rc];
                    let ang = -FRAC_PI_2 + q as f64 * FRAC_PI_2 + (s / rc.max(1e-9));
                    out = (
                        [center[0] + rc * ang.cos(), center[1] + rc * ang.sin()],
                        [-ang.sin(), ang.cos()],
                    );
                    break;
                }
                s -= arc_len;
            }
            let (p, t) = out;
            let s_total = k as f64 * perimeter / n as f64;
            let push = wobble * (0.5 + 0.5 * (TAU * waves * s_total / perimeter + phase).sin());
            // Inwards = left of the counter-clockwise tangent.
            [p[0] - t[1] * push, p[1] + t[0] * push]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn loop_stays_inside_and_closes() {
        let xy = rounded_rectangle([2.0, 3.0], 1.0, 1.5, 0.5, 0.0, 0.0);
        for p in &xy {
            assert!(p[0] >= 1.0 - 1e-9 && p[0] <= 3.0 + 1e-9, "{p:?}");
            assert!(p[1] >= 1.5 - 1e-9 && p[1] <= 4.5 + 1e-9, "{p:?}");
        }
        let step = |i: usize, j: usize| (xy[i][0] - xy[j][0]).hypot(xy[i][1] - xy[j][1]);
        for i in 1..xy.len() {
            assert!(step(i, i - 1) < 2.0 * STEP_M, "gap at {i}");
        }
        assert!(step(0, xy.len() - 1) < 2.0 * STEP_M);
    }

    #[test]
    fn motion_is_smooth_slow_and_clear_of_walls() {
        for seed in 0..20 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let (rx, ry) = (rng.random_range(3.0..8.0), rng.random_range(3.0..8.0));
            let path = CameraPath::random(&mut rng, rx, ry);
            let dt = 1.0 / 30.0;
            let mut prev = path.world_from_camera(0.0);
            for k in 1..(40.0 / dt) as usize {
                let pose = path.world_from_camera(k as f64 * dt);
                let p = pose.translation.vector;
                assert!(
                    p.x >= 0.5 - 1e-6 && p.x <= rx - 0.5 + 1e-6,
                    "seed {seed}: {p:?}"
                );
                assert!(
                    p.y >= 0.5 - 1e-6 && p.y <= ry - 0.5 + 1e-6,
                    "seed {seed}: {p:?}"
                );
                assert!((0.6..=1.6).contains(&p.z));
                let speed = (p - prev.translation.vector).norm() / dt;
                let rate = pose.rotation.angle_to(&prev.rotation).to_degrees() / dt;
                assert!(speed < 0.65, "seed {seed}: {speed} m/s");
                assert!(rate < 60.0, "seed {seed}: {rate} deg/s at frame {k}");
                prev = pose;
            }
        }
    }

    #[test]
    fn camera_axes_follow_the_tum_convention() {
        let r = camera_rotation(0.0, 0.0);
        // Camera z (forward) = world +x, camera x (right) = world -y, camera y (down) = world -z.
        assert!((r * V3::z() - V3::x()).norm() < 1e-12);
        assert!((r * V3::x() + V3::y()).norm() < 1e-12);
        assert!((r * V3::y() + V3::z()).norm() < 1e-12);
    }
}
