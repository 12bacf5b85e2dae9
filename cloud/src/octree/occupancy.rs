//! Log-odds occupancy, OctoMap's `OccupancyOcTreeBase` sensor model: a hit
//! adds `logodds(prob_hit)`, a miss `logodds(prob_miss)`, the sum is clamped
//! to `[logodds(clamp_min), logodds(clamp_max)]`, and a cell is occupied at
//! or above `logodds(occupancy_threshold)`. Defaults are OctoMap's.

use serde::{Deserialize, Serialize};

use super::tree::Payload;
use crate::{CloudError, CloudResult};

/// OctoMap's `logodds`: computed in `f64`, stored as `f32`.
pub fn logodds(probability: f64) -> f32 {
    (probability / (1.0 - probability)).ln() as f32
}

/// OctoMap's `probability`.
pub fn probability(log_odds: f32) -> f64 {
    1.0 - 1.0 / (1.0 + f64::from(log_odds).exp())
}

/// The sensor model in probabilities, as configured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OccupancyParams {
    pub prob_hit: f64,
    pub prob_miss: f64,
    pub clamp_min: f64,
    pub clamp_max: f64,
    pub occupancy_threshold: f64,
}

impl Default for OccupancyParams {
    fn default() -> Self {
        Self {
            prob_hit: 0.7,
            prob_miss: 0.4,
            clamp_min: 0.1192,
            clamp_max: 0.971,
            occupancy_threshold: 0.5,
        }
    }
}

/// The sensor model in log-odds, ready to apply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OccupancyModel {
    params: OccupancyParams,
    pub hit: f32,
    pub miss: f32,
    pub min: f32,
    pub max: f32,
    pub threshold: f32,
}

impl OccupancyModel {
    pub fn new(params: OccupancyParams) -> CloudResult<Self> {
        let p = params;
        let open = |v: f64| v > 0.0 && v < 1.0;
        if ![
            p.prob_hit,
            p.prob_miss,
            p.clamp_min,
            p.clamp_max,
            p.occupancy_threshold,
        ]
        .into_iter()
        .all(open)
            || p.prob_hit <= 0.5
            || p.prob_miss >= 0.5
            || p.clamp_min >= p.clamp_max
        {
            return Err(CloudError::Unsupported(format!(
                "occupancy model {p:?}: probabilities must be in (0, 1), prob_hit > 0.5, \
                 prob_miss < 0.5, clamp_min < clamp_max"
            )));
        }
        Ok(Self {
            params,
            hit: logodds(p.prob_hit),
            miss: logodds(p.prob_miss),
            min: logodds(p.clamp_min),
            max: logodds(p.clamp_max),
            threshold: logodds(p.occupancy_threshold),
        })
    }

    pub fn params(&self) -> OccupancyParams {
        self.params
    }

    /// The update a hit (`true`) or a miss applies.
    #[inline]
    pub fn delta(&self, hit: bool) -> f32 {
        if hit {
            self.hit
        } else {
            self.miss
        }
    }

    /// `updateNodeLogOdds`: add, then clamp.
    #[inline]
    pub fn apply(&self, log_odds: &mut f32, delta: f32) {
        *log_odds += delta;
        if *log_odds < self.min {
            *log_odds = self.min;
        } else if *log_odds > self.max {
            *log_odds = self.max;
        }
    }

    /// OctoMap's early abort in `updateNode`: already at the clamp the
    /// update pushes towards.
    #[inline]
    pub fn is_noop(&self, log_odds: f32, delta: f32) -> bool {
        (delta >= 0.0 && log_odds >= self.max) || (delta <= 0.0 && log_odds <= self.min)
    }

    #[inline]
    pub fn is_occupied(&self, log_odds: f32) -> bool {
        log_odds >= self.threshold
    }
}

impl Default for OccupancyModel {
    fn default() -> Self {
        let p = OccupancyParams::default();
        Self {
            params: p,
            hit: logodds(p.prob_hit),
            miss: logodds(p.prob_miss),
            min: logodds(p.clamp_min),
            max: logodds(p.clamp_max),
            threshold: logodds(p.occupancy_threshold),
        }
    }
}

/// OctoMap's `OcTreeNode` payload: one log-odds value.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Occupancy {
    pub log_odds: f32,
}

impl Payload for Occupancy {
    fn can_merge(&self, first: &Self) -> bool {
        self.log_odds == first.log_odds
    }

    fn from_children<'a>(children: impl Iterator<Item = &'a Self>) -> Self {
        Self {
            log_odds: children.fold(-f32::MAX, |m, c| m.max(c.log_odds)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_octomaps() {
        let m = OccupancyModel::default();
        // liboctomap 1.9.7 getProbHitLog() etc., printed with %f.
        assert!((m.hit - 0.847_298).abs() < 1e-6);
        assert!((m.miss + 0.405_465).abs() < 1e-6);
        assert!((m.min + 2.000_028).abs() < 1e-6);
        assert!((m.max - 3.511_031).abs() < 1e-6);
        assert_eq!(m.threshold, 0.0);
        assert_eq!(
            OccupancyModel::new(OccupancyParams::default()).ok(),
            Some(m)
        );
    }

    #[test]
    fn clamps_and_stops_at_the_bounds() {
        let m = OccupancyModel::default();
        let mut v = 0.0f32;
        for _ in 0..10 {
            m.apply(&mut v, m.hit);
        }
        assert_eq!(v, m.max);
        assert!(m.is_noop(v, m.hit));
        assert!(!m.is_noop(v, m.miss));
        for _ in 0..20 {
            m.apply(&mut v, m.miss);
        }
        assert_eq!(v, m.min);
        assert!(m.is_noop(v, m.miss));
        assert!(!m.is_occupied(v));
        m.apply(&mut v, m.hit);
        assert!(
            (probability(v)
                - 0.1192 / (1.0 - 0.1192) * 0.7
                    / 0.3
                    / (1.0 + 0.1192 / (1.0 - 0.1192) * 0.7 / 0.3))
                .abs()
                < 1e-5
        );
    }

    #[test]
    fn rejects_inconsistent_models() {
        let bad = OccupancyParams {
            prob_hit: 0.4,
            ..OccupancyParams::default()
        };
        assert!(OccupancyModel::new(bad).is_err());
        let bad = OccupancyParams {
            clamp_min: 0.99,
            ..OccupancyParams::default()
        };
        assert!(OccupancyModel::new(bad).is_err());
    }
}
