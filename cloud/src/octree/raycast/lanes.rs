//! The DDA state of [`LANES`] rays walked in lock step, and its step, in two
//! builds of the same operations: packed SSE2 (every x86-64 CPU, and a
//! portable fallback elsewhere) and AVX2, picked at run time. With AVX2 each
//! operation of a step is one instruction on all four lanes instead of two
//! on halves; the cell visits after each step are the same scalar code. On
//! the 2-core EPYC here that made the walk about a third faster
//! (`raycast::timing`, 3.7 → 2.4–2.8 ns per cell at 2 and 5 cm). Both
//! compare, add and take minima in IEEE double precision, without fused
//! multiply-adds, so they give the same cells (`raycast::tests` runs both).
//! Keeping the lanes in registers between refills instead of in [`Lanes`]
//! was tried and was slower: the compiler spilled them anyway.

use super::super::keyset::Grid;
use super::Lane;
use wide::{f64x4, CmpEq, CmpGt, CmpLt};

/// Rays walked together: one 4-lane vector per field.
pub(super) const LANES: usize = 4;

/// `2^52`: an integer `n` with `0 <= n < 2^31` is stored as `2^52 + n`, whose
/// low mantissa bits are `n` itself, so it can be read out without a
/// (saturating, branchy) float-to-int conversion.
const BIAS: f64 = 4_503_599_627_370_496.0;

/// The state of [`LANES`] rays, an array per field that a step loads as
/// one packed `f64` vector (keys, cell indices and counts are small
/// integers, exact in `f64`), so that a step is the same few packed
/// operations for all of them, and a lane is refilled by plain stores.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Lanes {
    t: [[f64; LANES]; 3],
    dt: [[f64; LANES]; 3],
    didx: [[f64; LANES]; 3],
    /// Biased by [`BIAS`].
    pub(super) idx: [f64; LANES],
    end_idx: [f64; LANES],
    length: [f64; LANES],
    /// The rest of each lane's [`Lane`] (the stepping state is above).
    rest: [Lane; LANES],
}

impl Lanes {
    #[inline(always)]
    pub(super) fn set(&mut self, l: usize, lane: &Lane) {
        for i in 0..3 {
            self.t[i][l] = lane.t[i];
            self.dt[i][l] = lane.dt[i];
            self.didx[i][l] = f64::from(lane.didx[i]);
        }
        self.idx[l] = BIAS + f64::from(lane.idx);
        self.end_idx[l] = BIAS + f64::from(lane.end_idx);
        self.length[l] = lane.length;
        self.rest[l] = *lane;
    }

    /// Lane `l` as a [`Lane`] (to finish it alone): its cell index and
    /// crossing times from here, its key recomputed from the index.
    pub(super) fn get(&self, l: usize, grid: &Grid) -> Lane {
        let mut lane = self.rest[l];
        lane.t = [0, 1, 2].map(|i| self.t[i][l]);
        lane.idx = unbias(self.idx[l]);
        lane.key = grid.rel_key(lane.idx);
        let travelled: i32 = (0..3)
            .map(|i| (lane.key[i] - self.rest[l].key[i]).abs())
            .sum();
        lane.remaining = self.rest[l].remaining - travelled;
        lane
    }
}

/// The integer `n` of a biased `2^52 + n` (`0 <= n < 2^31`).
#[inline(always)]
pub(super) fn unbias(x: f64) -> i32 {
    (x.to_bits() as u32) as i32
}

/// One DDA step of every lane, in some instruction set.
pub(super) trait Stepper: Copy {
    /// Bit `l` of the result is set when lane `l` is done.
    fn step(self, lanes: &mut Lanes) -> u32;
}

/// Packed SSE2 through `wide` (on other architectures, its portable build).
#[derive(Debug, Clone, Copy)]
pub(super) struct Portable;

impl Stepper for Portable {
    #[inline(always)]
    fn step(self, lanes: &mut Lanes) -> u32 {
        let [t0, t1, t2] = lanes.t.map(f64x4::new);
        // OctoMap's choice: t0 < t1 ? (t0 < t2 ? 0 : 2) : (t1 < t2 ? 1 : 2),
        // as all-ones / all-zeros lane masks.
        let c01 = t0.cmp_lt(t1);
        let s0 = c01 & t0.cmp_lt(t2);
        let s1 = !c01 & t1.cmp_lt(t2);
        let s2 = !(s0 | s1);
        let [d0, d1, d2] = lanes.dt.map(f64x4::new);
        // A masked-off increment is +0.0, which leaves t (>= 0) as it was.
        let (n0, n1, n2) = (t0 + (s0 & d0), t1 + (s1 & d1), t2 + (s2 & d2));
        lanes.t = [n0.to_array(), n1.to_array(), n2.to_array()];
        let [i0, i1, i2] = lanes.didx.map(f64x4::new);
        let idx = f64x4::new(lanes.idx) + ((s0 & i0) | (s1 & i1) | (s2 & i2));
        lanes.idx = idx.to_array();
        // std::min(std::min(t0, t1), t2), as OctoMap takes it (no NaNs here).
        let m = n0.fast_min(n1).fast_min(n2);
        // In the end cell: its index, which no other cell of the box has (the
        // ray's cells are all in the box, see `Sink::visit`).
        let at_end = idx.cmp_eq(f64x4::new(lanes.end_idx));
        (at_end | m.cmp_gt(f64x4::new(lanes.length))).move_mask() as u32
    }
}

/// [`Portable`]'s operations one for one, on 256-bit registers. The token
/// proves the CPU has AVX2; the walk runs inside `V3::vectorize`, so that
/// these inline into code compiled for it.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
pub(super) struct Avx2(pub(super) pulp::x86::V3);

#[cfg(target_arch = "x86_64")]
impl Stepper for Avx2 {
    #[inline(always)]
    fn step(self, lanes: &mut Lanes) -> u32 {
        use std::arch::x86_64::{__m256d, _CMP_EQ_OQ, _CMP_GT_OQ, _CMP_LT_OQ};
        let avx = self.0.avx;
        let v = |a: [f64; LANES]| -> __m256d { pulp::cast(a) };
        let a = |x: __m256d| -> [f64; LANES] { pulp::cast(x) };
        let [t0, t1, t2] = lanes.t.map(v);
        let c01 = avx._mm256_cmp_pd::<_CMP_LT_OQ>(t0, t1);
        let s0 = avx._mm256_and_pd(c01, avx._mm256_cmp_pd::<_CMP_LT_OQ>(t0, t2));
        let s1 = avx._mm256_andnot_pd(c01, avx._mm256_cmp_pd::<_CMP_LT_OQ>(t1, t2));
        let s01 = avx._mm256_or_pd(s0, s1);
        let [d0, d1, d2] = lanes.dt.map(v);
        let n0 = avx._mm256_add_pd(t0, avx._mm256_and_pd(s0, d0));
        let n1 = avx._mm256_add_pd(t1, avx._mm256_and_pd(s1, d1));
        // `andnot(s0 | s1, d2)`: d2 where neither of the others steps.
        let n2 = avx._mm256_add_pd(t2, avx._mm256_andnot_pd(s01, d2));
        lanes.t = [a(n0), a(n1), a(n2)];
        let [i0, i1, i2] = lanes.didx.map(v);
        let didx = avx._mm256_or_pd(
            avx._mm256_or_pd(avx._mm256_and_pd(s0, i0), avx._mm256_and_pd(s1, i1)),
            avx._mm256_andnot_pd(s01, i2),
        );
        let idx = avx._mm256_add_pd(v(lanes.idx), didx);
        lanes.idx = a(idx);
        // `minpd` as `fast_min`: the second operand unless the first is smaller.
        let m = avx._mm256_min_pd(avx._mm256_min_pd(n0, n1), n2);
        let at_end = avx._mm256_cmp_pd::<_CMP_EQ_OQ>(idx, v(lanes.end_idx));
        let past = avx._mm256_cmp_pd::<_CMP_GT_OQ>(m, v(lanes.length));
        avx._mm256_movemask_pd(avx._mm256_or_pd(at_end, past)) as u32
    }
}
