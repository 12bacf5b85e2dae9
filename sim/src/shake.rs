//! A hand-held camera's shake on top of the path: roll, pitch and yaw
//! oscillations about the camera's own axes, as TUM fr1/rpy's operator turns
//! the sensor (up to ~1 rad/s about every axis), so that trackers are tested on
//! fast rotation with ground truth.

use std::f64::consts::TAU;

use nalgebra::{UnitQuaternion, Vector3};

/// Periods of the three oscillations (s): incommensurate, so the motion does
/// not repeat within a sequence.
const PERIODS_S: [f64; 3] = [1.7, 2.3, 1.3];

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shake {
    /// Peak angular rate about each axis (rad/s); 0 is no shake.
    pub peak_rad_s: f64,
    phases: [f64; 3],
}

impl Shake {
    pub fn new(peak_rad_s: f64, seed: u64) -> Self {
        let phase =
            |k: u64| (crate::hash::hash(&[seed, 0x5ba4e, k]) % 10_000) as f64 / 10_000.0 * TAU;
        Self {
            peak_rad_s: if peak_rad_s.is_finite() {
                peak_rad_s.max(0.0)
            } else {
                0.0
            },
            phases: [phase(0), phase(1), phase(2)],
        }
    }

    /// The camera's rotation at `t_s`, in its own frame (x right, y down, z forward).
    pub fn rotation(&self, t_s: f64) -> UnitQuaternion<f64> {
        if self.peak_rad_s == 0.0 {
            return UnitQuaternion::identity();
        }
        // a·sin(ωt) turns at most a·ω: the amplitude that peaks at the rate.
        let angle = |k: usize| {
            let omega = TAU / PERIODS_S[k];
            self.peak_rad_s / omega * (omega * t_s + self.phases[k]).sin()
        };
        UnitQuaternion::from_scaled_axis(Vector3::new(angle(0), angle(1), angle(2)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turns_at_the_asked_rate_and_not_faster() {
        let shake = Shake::new(1.0, 3);
        let dt = 1.0 / 300.0;
        let fastest = (0..3000)
            .map(|i| {
                let t = i as f64 * dt;
                (shake.rotation(t).inverse() * shake.rotation(t + dt)).angle() / dt
            })
            .fold(0.0, f64::max);
        // Three axes at up to 1 rad/s each: at most √3 together, and close to it.
        assert!(fastest > 1.0 && fastest < 3f64.sqrt() + 0.05, "{fastest}");
        assert_eq!(Shake::new(0.0, 3).rotation(1.0), UnitQuaternion::identity());
    }
}
