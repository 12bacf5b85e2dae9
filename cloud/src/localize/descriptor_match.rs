//! Hamming distances of ORB descriptors and brute-force matching with Lowe's
//! ratio test.
//!
//! Written here rather than through OpenCV's `BFMatcher`: in Debian's build
//! (baseline SSE3, so its popcount is emulated) a 1000 × 1000 `knnMatch` took
//! 10–14 ms of a tracking frame on this machine, and every fallback to
//! keyframe matching, relocalization and loop check pays it. With the CPU's
//! `popcnt`, chosen at run time so that the binary still runs on a CPU without
//! it, the same match takes a fraction of that (`semlink-cloud track` logs it
//! at trace level).

/// An ORB descriptor's 256 bits.
pub type Descriptor = [u8; 32];

/// A best match is kept only this close (bits of 256): the bound this matching
/// had on OpenCV's matcher, stricter than guided matching's `TH_HIGH` (100)
/// because brute force over the whole image has no position to narrow it.
pub const MAX_MATCH_DISTANCE: u32 = 64;

/// Hamming distance of two ORB descriptors.
#[inline(always)]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    let word = |d: &Descriptor, k: usize| {
        let mut w = [0u8; 8];
        w.copy_from_slice(&d[8 * k..8 * k + 8]);
        u64::from_le_bytes(w)
    };
    (0..4).map(|k| (word(a, k) ^ word(b, k)).count_ones()).sum()
}

/// `(query index, train index)` pairs whose best distance is under `ratio` times
/// the second best (Lowe's test) and at most [`MAX_MATCH_DISTANCE`]; each train
/// descriptor goes to the first query that takes it, in query order.
pub fn match_ratio(query: &[Descriptor], train: &[Descriptor], ratio: f32) -> Vec<(usize, usize)> {
    if query.is_empty() || train.is_empty() {
        return Vec::new();
    }
    let best = two_nearest(query, train);
    let mut used = vec![false; train.len()];
    let mut out = Vec::with_capacity(query.len());
    for (q, (t, d1, d2)) in best.into_iter().enumerate() {
        // No second candidate (one train descriptor): the ratio test passes.
        let distinct = d2 == u32::MAX || (d1 as f32) < ratio * d2 as f32;
        if distinct && d1 <= MAX_MATCH_DISTANCE && !used[t] {
            used[t] = true;
            out.push((q, t));
        }
    }
    out
}

/// Runs `f` compiled with the CPU's `popcnt` where it has one: the Hamming
/// distances in `f` (inlined into it) are then one instruction a word instead of
/// the baseline target's bit arithmetic. The baseline build stays, for a CPU
/// without it.
// The one unsafe call: a `target_feature` function on a CPU just checked to
// have the feature (std's runtime dispatch; no well-kept crate does less).
#[allow(unsafe_code)]
#[inline(always)]
pub fn with_popcnt<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("popcnt") {
        // SAFETY: the CPU has popcnt, the only feature the function enables.
        return unsafe { popcnt_enabled(f) };
    }
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "popcnt")]
fn popcnt_enabled<R>(f: impl FnOnce() -> R) -> R {
    f()
}

/// For each query: `(nearest train index, its distance, the second distance)`
/// (`u32::MAX` where there is no second); ties go to the lower train index.
fn two_nearest(query: &[Descriptor], train: &[Descriptor]) -> Vec<(usize, u32, u32)> {
    with_popcnt(|| two_nearest_portable(query, train))
}

#[inline(always)]
fn two_nearest_portable(query: &[Descriptor], train: &[Descriptor]) -> Vec<(usize, u32, u32)> {
    query
        .iter()
        .map(|q| {
            let (mut t1, mut d1, mut d2) = (0, u32::MAX, u32::MAX);
            for (t, d) in train.iter().enumerate() {
                let d = hamming(q, d);
                if d < d1 {
                    (t1, d1, d2) = (t, d, d1);
                } else if d < d2 {
                    d2 = d;
                }
            }
            (t1, d1, d2)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A descriptor `bits` bits away from all-zero.
    fn with_bits(bits: usize) -> Descriptor {
        let mut d = [0u8; 32];
        for i in 0..bits {
            d[i / 8] |= 1 << (i % 8);
        }
        d
    }

    #[test]
    fn hamming_counts_the_differing_bits() {
        assert_eq!(hamming(&with_bits(0), &with_bits(0)), 0);
        assert_eq!(hamming(&with_bits(0), &with_bits(256)), 256);
        assert_eq!(hamming(&with_bits(10), &with_bits(200)), 190);
    }

    #[test]
    fn the_ratio_test_keeps_distinct_matches_and_drops_ambiguous_ones() {
        let train = [with_bits(0), with_bits(100), with_bits(200)];
        // 2 from train 0 and 98 from train 1: distinct. 150 is 50 from both
        // train 1 and 2: ambiguous. 120 is 20 from train 1 but 80 from 2, and
        // train 1 is taken by then, so it goes unmatched.
        let query = [with_bits(2), with_bits(98), with_bits(150), with_bits(120)];
        assert_eq!(match_ratio(&query, &train, 0.8), vec![(0, 0), (1, 1)]);
    }

    #[test]
    fn a_best_match_beyond_the_distance_bound_is_dropped() {
        let train = [with_bits(0), with_bits(256)];
        assert!(match_ratio(&[with_bits(70)], &train, 0.8).is_empty());
        assert_eq!(match_ratio(&[with_bits(60)], &train, 0.8), vec![(0, 0)]);
        // One train descriptor: no second best, the ratio test passes.
        assert_eq!(
            match_ratio(&[with_bits(5)], &[with_bits(0)], 0.8),
            vec![(0, 0)]
        );
        assert!(match_ratio(&[], &train, 0.8).is_empty());
    }

    #[test]
    fn the_popcnt_path_and_the_portable_one_agree() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut random = || {
            let mut d = [0u8; 32];
            for b in &mut d {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                *b = state as u8;
            }
            d
        };
        let query: Vec<Descriptor> = (0..50).map(|_| random()).collect();
        let train: Vec<Descriptor> = (0..70).map(|_| random()).collect();
        assert_eq!(
            two_nearest(&query, &train),
            two_nearest_portable(&query, &train)
        );
    }
}
