//! Class distributions and their Bayesian fusion.
//!
//! Per observation of a cell, `p(c | z_1..t) ∝ p(z_t | c) · p(c | z_1..t-1)`,
//! with the likelihood `p(z_t | c)` = the segmenter's softmax probabilities
//! for the cell (averaged over the scan's points in it), normalised, then
//! floored at [`FusionConfig::likelihood_floor`] and renormalised, so that
//! one confident frame cannot rule a class out. The posterior is floored too
//! ([`FusionConfig::posterior_floor`]): after many agreeing frames a class
//! keeps a small probability and a few frames that see it can bring it back,
//! where an unfloored product would underflow to zero and lock it out.
//!
//! Fusion runs on probabilities, not log-probabilities: an update is a
//! product and one normalising sum per class, while log space would need a
//! logarithm per class per observation and an exponential per class to
//! normalise (the floors keep the products far from underflow).
//!
//! Storage. The class count is fixed per map, any size (21 for VOC, 150 for
//! ADE20K). Distributions live in an arena of `n_classes` `f32`s per entry,
//! and a leaf holds a `u32` index into it, or none: free space, most of the
//! leaves (rays cross many more cells than they end in), never pays for a
//! distribution, and the octree's nodes stay 12 bytes whatever the class
//! count. A fixed in-node array would make every node, free or not, carry
//! the largest class count allowed.

use serde::{Deserialize, Serialize};

use super::tree::Payload;
use crate::{CloudError, CloudResult};

/// The probability floors of fusion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FusionConfig {
    /// Minimum per-class likelihood of one observation (after normalising).
    pub likelihood_floor: f32,
    /// Minimum per-class posterior.
    pub posterior_floor: f32,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            likelihood_floor: 1e-3,
            posterior_floor: 1e-6,
        }
    }
}

impl FusionConfig {
    pub fn validate(&self, n_classes: usize) -> CloudResult<()> {
        let ok = |f: f32| f.is_finite() && f >= 0.0 && f * n_classes as f32 <= 0.5;
        if ok(self.likelihood_floor) && ok(self.posterior_floor) {
            Ok(())
        } else {
            Err(CloudError::Unsupported(format!(
                "fusion floors {self:?}: each must be >= 0 and at most 0.5 / n_classes ({n_classes})"
            )))
        }
    }
}

/// No class distribution (free space, or not yet hit).
pub const NO_CLASSES: u32 = u32::MAX;

/// The semantic octree's payload: occupancy log-odds and the index of the
/// leaf's class distribution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SemanticCell {
    pub log_odds: f32,
    pub classes: u32,
}

impl Default for SemanticCell {
    fn default() -> Self {
        Self {
            log_odds: 0.0,
            classes: NO_CLASSES,
        }
    }
}

impl SemanticCell {
    pub fn has_classes(&self) -> bool {
        self.classes != NO_CLASSES
    }
}

impl Payload for SemanticCell {
    /// Equal occupancy, and no class distribution: leaves that have one each
    /// hold their own evidence and are never merged.
    fn can_merge(&self, first: &Self) -> bool {
        self.log_odds == first.log_odds && !self.has_classes() && !first.has_classes()
    }

    fn from_children<'a>(children: impl Iterator<Item = &'a Self>) -> Self {
        Self {
            log_odds: children.fold(-f32::MAX, |m, c| m.max(c.log_odds)),
            classes: NO_CLASSES,
        }
    }
}

/// The arena of class distributions.
#[derive(Debug, Clone, Default)]
pub struct ClassDistributions {
    n_classes: usize,
    probs: Vec<f32>,
}

impl ClassDistributions {
    pub fn new(n_classes: usize) -> Self {
        Self {
            n_classes,
            probs: Vec::new(),
        }
    }

    pub fn n_classes(&self) -> usize {
        self.n_classes
    }

    /// Live distributions.
    pub fn len(&self) -> usize {
        self.probs.len() / self.n_classes.max(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn clear(&mut self) {
        self.probs.clear();
    }

    /// A new distribution with these values (copied), its index.
    pub fn push(&mut self, values: &[f32]) -> CloudResult<u32> {
        if values.len() != self.n_classes {
            return Err(CloudError::Internal(format!(
                "class distribution of {} values, map has {} classes",
                values.len(),
                self.n_classes
            )));
        }
        let i = self.probs.len() / self.n_classes.max(1);
        if i >= NO_CLASSES as usize {
            return Err(CloudError::Internal("class distribution arena full".into()));
        }
        self.probs.extend_from_slice(values);
        Ok(i as u32)
    }

    /// A uniform prior.
    pub fn push_uniform(&mut self) -> CloudResult<u32> {
        let n = self.n_classes;
        let i = self.probs.len() / n.max(1);
        if i >= NO_CLASSES as usize {
            return Err(CloudError::Internal("class distribution arena full".into()));
        }
        self.probs.resize(self.probs.len() + n, 1.0 / n as f32);
        Ok(i as u32)
    }

    pub fn get(&self, i: u32) -> &[f32] {
        let n = self.n_classes;
        &self.probs[i as usize * n..(i as usize + 1) * n]
    }

    fn get_mut(&mut self, i: u32) -> &mut [f32] {
        let n = self.n_classes;
        &mut self.probs[i as usize * n..(i as usize + 1) * n]
    }

    /// Fuses one observation's likelihood (already normalised and floored,
    /// see [`likelihood`]) into distribution `i`.
    pub fn fuse(&mut self, i: u32, likelihood: &[f32], cfg: &FusionConfig) {
        fuse_into(self.get_mut(i), likelihood, cfg.posterior_floor);
    }

    /// Most probable class and its probability.
    pub fn argmax(&self, i: u32) -> (u16, f32) {
        argmax(self.get(i))
    }

    pub fn allocated_bytes(&self) -> usize {
        self.probs.capacity() * 4
    }
}

/// An observation's likelihood: `probs` normalised (uniform when they sum to
/// nothing), floored, renormalised, written to `out`.
pub fn likelihood(probs: &[f32], floor: f32, out: &mut [f32]) {
    let n = probs.len();
    let sum: f32 = probs
        .iter()
        .map(|p| p.max(0.0))
        .filter(|p| p.is_finite())
        .sum();
    if !(sum > 0.0 && sum.is_finite()) {
        out.fill(1.0 / n as f32);
        return;
    }
    let mut total = 0.0;
    for (o, p) in out.iter_mut().zip(probs) {
        let v = if p.is_finite() { p.max(0.0) / sum } else { 0.0 };
        *o = v.max(floor);
        total += *o;
    }
    for o in out.iter_mut() {
        *o /= total;
    }
}

/// `posterior ∝ prior · likelihood`, normalised, floored, renormalised.
pub fn fuse_into(prior: &mut [f32], likelihood: &[f32], floor: f32) {
    let mut total = 0.0;
    for (p, l) in prior.iter_mut().zip(likelihood) {
        *p *= *l;
        total += *p;
    }
    if !(total > 0.0 && total.is_finite()) {
        // Cannot happen with floors > 0; start again from the observation.
        prior.copy_from_slice(likelihood);
        return;
    }
    let mut renorm = 0.0;
    for p in prior.iter_mut() {
        *p = (*p / total).max(floor);
        renorm += *p;
    }
    for p in prior.iter_mut() {
        *p /= renorm;
    }
}

/// Index and value of the largest entry (the first of ties).
pub fn argmax(probs: &[f32]) -> (u16, f32) {
    let mut best = (0u16, f32::NEG_INFINITY);
    for (i, &p) in probs.iter().enumerate() {
        if p > best.1 {
            best = (i as u16, p);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fusion_converges_to_the_observed_class_and_the_floors_hold() {
        let cfg = FusionConfig::default();
        let n = 5;
        let mut arena = ClassDistributions::new(n);
        let i = arena.push_uniform().expect("push");
        let mut l = vec![0.0; n];
        // A noisy segmenter that favours class 3.
        likelihood(&[0.1, 0.2, 0.1, 0.5, 0.1], cfg.likelihood_floor, &mut l);
        assert!((l.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        for _ in 0..200 {
            arena.fuse(i, &l, &cfg);
        }
        let (class, conf) = arena.argmax(i);
        assert_eq!(class, 3);
        assert!(conf > 0.999, "{conf}");
        let bound = cfg.posterior_floor / (1.0 + n as f32 * cfg.posterior_floor);
        assert!(
            arena.get(i).iter().all(|&p| p >= bound),
            "{:?}",
            arena.get(i)
        );
        // A certain observation of class 0 is floored: class 3 is not ruled out.
        likelihood(&[1.0, 0.0, 0.0, 0.0, 0.0], cfg.likelihood_floor, &mut l);
        let floor = cfg.likelihood_floor / (1.0 + n as f32 * cfg.likelihood_floor);
        assert!(l[1..].iter().all(|&p| p >= floor && p < 2.0 * floor));
        // And the floored posterior lets class 0 take over after a few frames.
        let mut frames = 0;
        while arena.argmax(i).0 != 0 {
            arena.fuse(i, &l, &cfg);
            frames += 1;
            assert!(frames < 10, "class 0 never recovers");
        }
    }

    #[test]
    fn degenerate_observations_are_uniform() {
        let mut l = vec![0.0; 4];
        likelihood(&[0.0; 4], 1e-3, &mut l);
        assert_eq!(l, vec![0.25; 4]);
        likelihood(&[f32::NAN, 1.0, 0.0, 0.0], 1e-3, &mut l);
        assert_eq!(argmax(&l).0, 1);
    }

    #[test]
    fn arena_holds_distributions_until_cleared() {
        let mut arena = ClassDistributions::new(3);
        let a = arena.push(&[0.2, 0.3, 0.5]).expect("push");
        let b = arena.push_uniform().expect("push");
        assert_ne!(a, b);
        assert_eq!(arena.get(a), &[0.2, 0.3, 0.5]);
        assert_eq!(arena.len(), 2);
        assert!(arena.push(&[1.0]).is_err());
        arena.clear();
        assert!(arena.is_empty());
    }
}
