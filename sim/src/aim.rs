//! Where the camera looks along its loop: at each point, the direction within
//! reach of the heading that has the most furniture in view, smoothed along
//! the loop and limited in how fast it may turn per metre travelled.

use std::f64::consts::PI;

/// Something worth looking at, with a weight (about its size in metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub xy: [f64; 2],
    pub weight: f64,
}

/// Largest look offset from the heading (rad).
pub const MAX_OFFSET: f64 = 75.0 * PI / 180.0;
const HALF_FOV: f64 = 31.0 * PI / 180.0;
const SMOOTH_M: f64 = 0.6;

/// Look offsets (rad, relative to the heading) per sample of a closed loop
/// (`xy[n-1] == xy[0]`), changing by at most `slope` rad per metre of arc.
pub fn look_offsets(
    xy: &[[f64; 2]],
    heading: &[f64],
    s: &[f64],
    targets: &[Target],
    slope: f64,
) -> Vec<f64> {
    let n = xy.len();
    if n < 3 || targets.is_empty() {
        return vec![0.0; n];
    }
    let m = n - 1;
    let raw: Vec<f64> = (0..m)
        .map(|i| best_offset(xy[i], heading[i], targets))
        .collect();
    // Box filter over ±SMOOTH_M of arc, around the loop.
    let step = s[m] / m as f64;
    let half = ((SMOOTH_M / step) as usize).clamp(1, m / 2);
    let mut prefix = vec![0.0; 2 * m + 1];
    for k in 0..2 * m {
        prefix[k + 1] = prefix[k] + raw[k % m];
    }
    let mut out: Vec<f64> = (0..m)
        .map(|i| {
            let (a, b) = (i + m - half, i + m + half + 1);
            let sum = prefix[b.min(2 * m)] - prefix[a.min(2 * m)]
                + if b > 2 * m { prefix[b - 2 * m] } else { 0.0 };
            sum / (2 * half + 1) as f64
        })
        .collect();
    // Slope limit: alternating passes around the loop until nothing moves.
    let limit = slope * step;
    for _ in 0..8 {
        let mut moved = false;
        for k in 1..=2 * m {
            let (i, prev) = (k % m, (k - 1) % m);
            let clamped = out[i].clamp(out[prev] - limit, out[prev] + limit);
            moved |= clamped != out[i];
            out[i] = clamped;
        }
        for k in (0..2 * m).rev() {
            let (i, next) = (k % m, (k + 1) % m);
            let clamped = out[i].clamp(out[next] - limit, out[next] + limit);
            moved |= clamped != out[i];
            out[i] = clamped;
        }
        if !moved {
            break;
        }
    }
    out.push(out[0]);
    out
}

/// The offset from `heading` (5° steps) that sees the most target weight.
fn best_offset(p: [f64; 2], heading: f64, targets: &[Target]) -> f64 {
    let steps = (MAX_OFFSET.to_degrees() / 5.0) as i32;
    let mut best = (f64::NEG_INFINITY, 0.0);
    for k in -steps..=steps {
        let offset = f64::from(k) * 5f64.to_radians();
        let score = view_score(p, heading + offset, targets) - 0.02 * offset.abs();
        if score > best.0 {
            best = (score, offset);
        }
    }
    best.1
}

/// Target weight in view from `p` looking along `dir`, nearer counting more.
pub fn view_score(p: [f64; 2], dir: f64, targets: &[Target]) -> f64 {
    targets
        .iter()
        .map(|t| {
            let (dx, dy) = (t.xy[0] - p[0], t.xy[1] - p[1]);
            let d = dx.hypot(dy);
            let off = wrap(dy.atan2(dx) - dir) / HALF_FOV;
            (1.0 - off * off).max(0.0) * t.weight / d.max(1.0)
        })
        .sum()
}

fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turns_towards_targets_within_the_slope_limit() {
        // A circle of radius 1 around the origin, counter-clockwise; one target outside at +x.
        let n = 629;
        let xy: Vec<[f64; 2]> = (0..n)
            .map(|i| {
                let a = i as f64 / (n - 1) as f64 * 2.0 * PI;
                [a.cos(), a.sin()]
            })
            .collect();
        let heading: Vec<f64> = (0..n)
            .map(|i| i as f64 / (n - 1) as f64 * 2.0 * PI + PI / 2.0)
            .collect();
        let s: Vec<f64> = (0..n)
            .map(|i| i as f64 / (n - 1) as f64 * 2.0 * PI)
            .collect();
        let targets = [Target {
            xy: [4.0, 0.0],
            weight: 1.0,
        }];
        let slope = 0.5;
        let off = look_offsets(&xy, &heading, &s, &targets, slope);
        assert_eq!(off.len(), n);
        assert_eq!(off[0], off[n - 1]);
        for i in 1..n {
            assert!(
                (off[i] - off[i - 1]).abs() <= slope * (s[i] - s[i - 1]) + 1e-9,
                "at {i}"
            );
        }
        // At angle 0 heading is +y: the target at +x is to the right (negative offset).
        assert!(off[0] < -0.2, "{}", off[0]);
        assert!(off.iter().all(|o| o.abs() <= MAX_OFFSET + 1e-9));
    }
}
