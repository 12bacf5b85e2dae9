//! Many rays from one origin into a key set: [`super::ray::for_each_ray_key`]
//! (OctoMap's `computeRayKeys`) with the same arithmetic, restructured for
//! throughput. A DDA step is a short chain of dependent operations (pick the
//! smallest crossing, advance it, compare); one ray at a time leaves the CPU
//! waiting on that chain and on mispredicted branches, so `LANES` (4) rays are
//! walked in lock step, each step branch-free (packed SSE2 or AVX2, see
//! `lanes`): the axis is chosen by masks, and the "reached the end cell"
//! test becomes a step count (a ray can only be in its end cell after
//! exactly `Σ|Δkey|` steps, each step moving one axis towards it). Each lane
//! also carries its cell's index in the key set's bitset, advanced by a
//! per-axis stride, so a visited cell goes straight to its bit.
//! `tests::walker_matches_compute_ray_keys` checks the cells against the
//! one-ray reference.

use super::key::{KeyCoder, VoxelKey};
use super::keyset::{Grid, KeyBits};
use super::ray::{for_each_ray_key, norm_f32, sub_f32};
use lanes::{unbias, Lanes, Portable, Stepper, LANES};

mod lanes;

/// A ray's end point and its cell (the caller computed it already).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayEnd {
    pub end: [f32; 3],
    pub key: VoxelKey,
}

/// One ray's DDA state; keys relative to the grid's `min`.
#[derive(Debug, Clone, Copy, Default)]
struct Lane {
    t: [f64; 3],
    dt: [f64; 3],
    step: [i32; 3],
    /// `step · stride`: the cell index change of a step along each axis.
    didx: [i32; 3],
    key: [i32; 3],
    idx: i32,
    end_idx: i32,
    /// Steps until the end cell can be reached; negative once past it.
    remaining: i32,
    length: f64,
}

/// The origin's part of every ray's set-up.
struct Origin {
    o: [f32; 3],
    key: VoxelKey,
    grid: Grid,
    /// The origin's key relative to the grid, and its cell index.
    rel: [i32; 3],
    idx: i32,
    resolution: f64,
    /// Voxel border ahead of the origin per axis, for a positive and a
    /// negative step: `keyToCoord(key) + (float)(±res/2)`.
    border: [[f64; 2]; 3],
}

impl Origin {
    fn new(coder: &KeyCoder, o: [f32; 3], grid: Grid) -> Option<Self> {
        let key = coder.key_from_f32(o)?;
        let res = coder.resolution_m();
        let border = [0, 1, 2].map(|i| {
            let c = coder.coord_from_key(key.0[i]);
            [
                c + f64::from((res * 0.5) as f32),
                c + f64::from((-res * 0.5) as f32),
            ]
        });
        let rel = [0, 1, 2].map(|i| i32::from(key.0[i]) - grid.min[i]);
        let idx = grid.index(rel)? as i32;
        Some(Self {
            o,
            key,
            grid,
            rel,
            idx,
            resolution: res,
            border,
        })
    }

    /// `computeRayKeys`' initialisation; `None` when the ray has no cells
    /// after the origin's (its end is in the origin's cell), or its end is
    /// outside the grid (the caller's box holds every end).
    #[inline(always)]
    fn lane(&self, ray: &RayEnd) -> Option<Lane> {
        if ray.key == self.key {
            return None;
        }
        let end_rel = [0, 1, 2].map(|i| i32::from(ray.key.0[i]) - self.grid.min[i]);
        let end_idx = self.grid.index(end_rel)? as i32;
        let mut direction = sub_f32(ray.end, self.o);
        let length = norm_f32(direction) as f32;
        for d in &mut direction {
            *d /= length;
        }
        let mut lane = Lane {
            length: f64::from(length),
            key: self.rel,
            idx: self.idx,
            end_idx,
            ..Lane::default()
        };
        for i in 0..3 {
            lane.remaining += (end_rel[i] - self.rel[i]).abs();
            let d = direction[i];
            if d != 0.0 {
                let positive = d > 0.0;
                lane.step[i] = if positive { 1 } else { -1 };
                lane.didx[i] = lane.step[i] * self.grid.stride[i] as i32;
                let border = self.border[i][usize::from(!positive)];
                lane.t[i] = (border - f64::from(self.o[i])) / f64::from(d);
                lane.dt[i] = self.resolution / f64::from(d.abs());
            } else {
                lane.t[i] = f64::MAX;
                lane.dt[i] = f64::MAX;
            }
        }
        Some(lane)
    }
}

/// One DDA step of one ray; `true` with `lane.key` a free cell, `false` when done.
#[inline(always)]
fn step_one(lane: &mut Lane) -> bool {
    let [t0, t1, t2] = lane.t;
    let c01 = t0 < t1;
    let s0 = c01 & (t0 < t2);
    let s1 = !c01 & (t1 < t2);
    // Exactly one axis steps.
    let i = if s0 {
        0
    } else if s1 {
        1
    } else {
        2
    };
    lane.t[i] += lane.dt[i];
    lane.key[i] += lane.step[i];
    lane.idx += lane.didx[i];
    lane.remaining -= 1;
    if lane.remaining == 0 && lane.idx == lane.end_idx {
        return false;
    }
    let [t0, t1, t2] = lane.t;
    let m = if t1 < t0 { t1 } else { t0 };
    let m = if t2 < m { t2 } else { m };
    m <= lane.length
}

/// The bitset being filled and the list of new cells.
struct Sink<'a> {
    grid: Grid,
    words: &'a mut [u64],
    out: &'a mut Vec<VoxelKey>,
}

impl Sink<'_> {
    /// Marks a cell; lists it when new. A ray's cells stay within one cell
    /// of its end and origin cells on every axis (a step past that would
    /// start beyond the segment's end, by at least a cell's width), so they
    /// are inside the box, which holds every end cell with a one-cell margin.
    #[inline(always)]
    fn visit(&mut self, idx: i32, rel: [i32; 3]) {
        let bit = 1u64 << (idx & 63);
        if let Some(word) = self.words.get_mut((idx >> 6) as usize) {
            if *word & bit == 0 {
                *word |= bit;
                self.out.push(VoxelKey(
                    [0, 1, 2].map(|i| (rel[i] + self.grid.min[i]) as u16),
                ));
            }
        }
    }

    /// `visit` by cell index alone: the key is computed only when new.
    #[inline(always)]
    fn visit_index(&mut self, idx: i32) {
        let bit = 1u64 << (idx & 63);
        if let Some(word) = self.words.get_mut((idx >> 6) as usize) {
            if *word & bit == 0 {
                *word |= bit;
                let rel = self.grid.rel_key(idx);
                self.out.push(VoxelKey(
                    [0, 1, 2].map(|i| (rel[i] + self.grid.min[i]) as u16),
                ));
            }
        }
    }

    fn finish(&mut self, mut lane: Lane) {
        while step_one(&mut lane) {
            self.visit(lane.idx, lane.key);
        }
    }
}

/// Rays set up at a time: independent set-ups (divisions, a square root)
/// overlap in the pipeline, where set-up on demand would wait for each.
const SETUP_BATCH: usize = 128;

/// The rays still to walk, set up in batches.
struct Pending<'a, 'r> {
    origin: &'a Origin,
    rays: std::slice::Iter<'r, RayEnd>,
    buf: Vec<Lane>,
    next: usize,
}

impl Iterator for Pending<'_, '_> {
    type Item = Lane;

    #[inline(always)]
    fn next(&mut self) -> Option<Lane> {
        if self.next == self.buf.len() {
            self.buf.clear();
            self.next = 0;
            let origin = self.origin;
            self.buf.extend(
                self.rays
                    .by_ref()
                    .take(SETUP_BATCH)
                    .filter_map(|r| origin.lane(r)),
            );
            while self.buf.is_empty() {
                // A whole batch without cells (ends in the origin's cell).
                if self.rays.len() == 0 {
                    return None;
                }
                self.buf.extend(
                    self.rays
                        .by_ref()
                        .take(SETUP_BATCH)
                        .filter_map(|r| origin.lane(r)),
                );
            }
        }
        let lane = self.buf[self.next];
        self.next += 1;
        Some(lane)
    }
}

/// Casts a ray from `origin` to each of `rays` and inserts the cells OctoMap
/// would return for them into `seen`; cells new to `seen` are pushed to `out`.
/// Pre-seed `seen` with cells that must not be listed (the occupied ones).
/// Every ray end must lie in `seen`'s box, grown by one cell (a ray never
/// leaves that, see `Sink::visit`).
pub fn cast_rays(
    coder: &KeyCoder,
    origin: [f32; 3],
    rays: &[RayEnd],
    seen: &mut KeyBits,
    out: &mut Vec<VoxelKey>,
) {
    if !seen.is_dense() {
        // A box too large for a bitset: one ray at a time into the hash set.
        for r in rays {
            for_each_ray_key(coder, origin, r.end, |k| {
                if seen.insert(k) {
                    out.push(k);
                }
            });
        }
        return;
    }
    cast_rays_dense(coder, origin, rays, seen, out);
}

/// The vector instructions `cast_rays` runs on this CPU: "avx2" or "sse2"
/// ("portable" off x86-64).
pub fn simd_in_use() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    let simd = if pulp::x86::V3::is_available() {
        "avx2"
    } else {
        "sse2"
    };
    #[cfg(not(target_arch = "x86_64"))]
    let simd = "portable";
    simd
}

/// The walk with the widest vectors the CPU has (see `lanes`).
fn cast_rays_dense(
    coder: &KeyCoder,
    origin: [f32; 3],
    rays: &[RayEnd],
    seen: &mut KeyBits,
    out: &mut Vec<VoxelKey>,
) {
    #[cfg(target_arch = "x86_64")]
    if let Some(v3) = pulp::x86::V3::try_new() {
        return v3.vectorize(|| walk(lanes::Avx2(v3), coder, origin, rays, seen, out));
    }
    walk(Portable, coder, origin, rays, seen, out);
}

#[inline(always)]
fn walk<S: Stepper>(
    stepper: S,
    coder: &KeyCoder,
    origin: [f32; 3],
    rays: &[RayEnd],
    seen: &mut KeyBits,
    out: &mut Vec<VoxelKey>,
) {
    let (grid, words, _) = seen.parts();
    let Some(origin) = Origin::new(coder, origin, grid) else {
        return; // every ray fails
    };
    let mut sink = Sink { grid, words, out };
    let mut pending = Pending {
        origin: &origin,
        rays: rays.iter(),
        buf: Vec::with_capacity(SETUP_BATCH),
        next: 0,
    };
    let mut lanes = Lanes::default();
    let mut filled = 0;
    while filled < LANES {
        match pending.next() {
            Some(lane) => {
                lanes.set(filled, &lane);
                filled += 1;
            }
            None => break,
        }
    }
    if filled > 0 {
        // Every ray with cells starts with the origin's.
        sink.visit(origin.idx, origin.rel);
    }
    if filled < LANES {
        for l in 0..filled {
            sink.finish(lanes.get(l, &grid));
        }
        return;
    }
    // All lanes busy while rays remain.
    loop {
        let done = stepper.step(&mut lanes);
        for (l, i) in lanes.idx.iter().enumerate() {
            if done & (1 << l) == 0 {
                sink.visit_index(unbias(*i));
            }
        }
        if done == 0 {
            continue;
        }
        let mut active = [true; LANES];
        for (l, a) in active.iter_mut().enumerate() {
            if done & (1 << l) != 0 {
                match pending.next() {
                    Some(lane) => lanes.set(l, &lane),
                    None => *a = false,
                }
            }
        }
        if active.contains(&false) {
            // Out of rays: finish the others one by one.
            for l in (0..LANES).filter(|&l| active[l]) {
                sink.finish(lanes.get(l, &grid));
            }
            return;
        }
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod timing;
