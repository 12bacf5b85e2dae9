//! Phase one of scan insertion, OctoMap's `computeUpdate`: the occupied cells
//! (scan end points within the maximum range) and the free cells (those the
//! rays from the origin pass through, origin cell included, end cell not),
//! each once, free cells that are occupied in this scan dropped. End points
//! beyond the maximum range add only free cells, along the ray cut at the
//! range. The tree is updated from these sets afterwards (phase two).
//!
//! Rays can be cast on several threads: each casts a share of the rays into
//! its own key set, the sets are then merged on the calling thread.

use nalgebra::Point3;
use rayon::prelude::*;

use super::key::{KeyCoder, VoxelKey};
use super::keyset::{KeyBits, KeyBox};
use super::ray::{norm_f32, sub_f32};
use super::raycast::{cast_rays, RayEnd};

/// The cells a scan updates, each listed once.
#[derive(Debug, Clone, Default)]
pub struct ScanKeys {
    pub occupied: Vec<VoxelKey>,
    pub free: Vec<VoxelKey>,
    /// End points beyond the maximum range (free space only).
    pub out_of_range: usize,
    /// End points outside the tree (dropped, as OctoMap does).
    pub out_of_tree: usize,
}

/// Buffers kept between scans so that inserting does not allocate.
#[derive(Debug, Default)]
pub struct ScanScratch {
    rays: Vec<RayEnd>,
    /// Keys of the end points within range (repeats included).
    hits: Vec<VoxelKey>,
    /// One per ray-casting share: the cells seen (occupied ones first) and
    /// the free ones it found.
    seen: Vec<KeyBits>,
    lists: Vec<Vec<VoxelKey>>,
}

impl ScanScratch {
    pub fn allocated_bytes(&self) -> usize {
        self.rays.capacity() * std::mem::size_of::<RayEnd>()
            + self.hits.capacity() * 6
            + self
                .seen
                .iter()
                .map(KeyBits::allocated_bytes)
                .sum::<usize>()
            + self.lists.iter().map(|l| l.capacity() * 6).sum::<usize>()
    }
}

/// How a scan is turned into cell updates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateConfig {
    /// Cast rays for free space (OctoMap always does; it costs most of the time).
    pub free_space: bool,
    /// End points farther than this add free space only; `None`: no limit.
    pub max_range_m: Option<f64>,
    /// Ray-casting shares (threads from rayon's pool); 0 = one per pool thread.
    pub threads: usize,
}

/// `OctoMap::computeUpdate(scan, origin, free_cells, occupied_cells, maxrange)`.
pub fn compute_update(
    coder: &KeyCoder,
    origin: Point3<f32>,
    points: &[Point3<f32>],
    cfg: &UpdateConfig,
    scratch: &mut ScanScratch,
    out: &mut ScanKeys,
) {
    out.occupied.clear();
    out.free.clear();
    out.out_of_range = 0;
    out.out_of_tree = 0;
    let o = [origin.x, origin.y, origin.z];
    let Some(origin_key) = coder.key_from_f32(o) else {
        // OctoMap's rays all fail then; end points still count as hits.
        occupied_only(coder, o, points, cfg.max_range_m, out);
        return;
    };
    // Pass 1: ray ends (cut at the maximum range), their keys, the key box.
    let mut bbox = KeyBox::around(origin_key);
    scratch.rays.clear();
    scratch.hits.clear();
    for p in points {
        let p = [p.x, p.y, p.z];
        let (end, hit) = match ray_end(o, p, cfg.max_range_m) {
            Some(end) => (end, true),
            None => {
                out.out_of_range += 1;
                (cut_at_range(o, p, cfg.max_range_m.unwrap_or(0.0)), false)
            }
        };
        match coder.key_from_f32(end) {
            Some(key) => {
                bbox.include(key);
                scratch.rays.push(RayEnd { end, key });
                if hit {
                    scratch.hits.push(key);
                }
            }
            // OctoMap drops both the ray and the hit then.
            None => out.out_of_tree += usize::from(hit),
        }
    }
    // The DDA can stray a cell past its end key; strays go to the hash set.
    let bbox = bbox.grown(1);
    let shares = match cfg.threads {
        0 => rayon::current_num_threads(),
        n => n,
    }
    .clamp(1, scratch.rays.len().max(1))
    // Each share has a bitset of the box: at most 128 MiB of them.
    .min(((1u64 << 30) / bbox.cells().max(1)).max(1) as usize);
    scratch.seen.resize_with(shares, KeyBits::default);
    scratch.lists.resize_with(shares, Vec::new);
    // Pass 2: occupied cells, into share 0's set (so that rays skip them).
    let (first, rest) = scratch.seen.split_at_mut(1);
    let seen0 = &mut first[0];
    seen0.reset(bbox);
    for &k in &scratch.hits {
        if seen0.insert(k) {
            out.occupied.push(k);
        }
    }
    // Pass 3: free cells, each share casting its part of the rays into its
    // own set (seeded with the occupied cells), merged into share 0's.
    if cfg.free_space && !scratch.rays.is_empty() {
        for other in rest.iter_mut() {
            other.reset(bbox);
            for &k in &out.occupied {
                other.insert(k);
            }
        }
        let chunk = scratch.rays.len().div_ceil(shares);
        let occupied = out.occupied.len();
        let cast = |(rays, (seen, list)): (&[RayEnd], (&mut KeyBits, &mut Vec<VoxelKey>))| {
            list.clear();
            cast_rays(coder, o, rays, seen, list);
        };
        if shares == 1 {
            scratch
                .rays
                .chunks(chunk)
                .zip(scratch.seen.iter_mut().zip(scratch.lists.iter_mut()))
                .for_each(cast);
        } else {
            scratch
                .rays
                .par_chunks(chunk)
                .zip(
                    scratch
                        .seen
                        .par_iter_mut()
                        .zip(scratch.lists.par_iter_mut()),
                )
                .for_each(cast);
        }
        let (first, rest) = scratch.seen.split_at_mut(1);
        out.free.extend_from_slice(&scratch.lists[0]);
        for (seen, list) in rest.iter_mut().zip(&scratch.lists[1..]) {
            for &k in list {
                if first[0].insert(k) {
                    out.free.push(k);
                }
            }
            seen.clear(list);
            seen.clear(&out.occupied[..occupied]);
        }
    }
    scratch.seen[0].clear(&out.free);
    scratch.seen[0].clear(&out.occupied);
}

/// `Some(p)` when `p` is within range of `o` (OctoMap's test, in its precision).
#[inline]
fn ray_end(o: [f32; 3], p: [f32; 3], max_range_m: Option<f64>) -> Option<[f32; 3]> {
    match max_range_m {
        Some(r) if farther_than(sub_f32(p, o), r) => None,
        _ => Some(p),
    }
}

/// `norm_f32(v) > r`, OctoMap's range test (the square root, in double, of
/// the f32 sum of squares), deciding by the squares unless they are within
/// a millionth of each other: the square root is monotonic and correctly
/// rounded, so away from that band it cannot change the answer, and it is a
/// long-latency instruction on every end point of every scan.
#[inline]
fn farther_than(v: [f32; 3], r: f64) -> bool {
    const BAND: f64 = 1e-6;
    if r > 0.0 {
        let sq = f64::from(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
        let r2 = r * r;
        if sq < r2 * (1.0 - BAND) {
            return false;
        }
        if sq > r2 * (1.0 + BAND) {
            return true;
        }
    }
    norm_f32(v) > r
}

/// OctoMap's `origin + (p - origin).normalized() * (float) maxrange`.
#[inline]
fn cut_at_range(o: [f32; 3], p: [f32; 3], max_range_m: f64) -> [f32; 3] {
    let mut d = sub_f32(p, o);
    let len = norm_f32(d);
    if len > 0.0 {
        for v in &mut d {
            *v /= len as f32;
        }
    }
    let r = max_range_m as f32;
    [o[0] + d[0] * r, o[1] + d[1] * r, o[2] + d[2] * r]
}

/// With the origin outside the tree no ray can be cast.
fn occupied_only(
    coder: &KeyCoder,
    o: [f32; 3],
    points: &[Point3<f32>],
    max_range_m: Option<f64>,
    out: &mut ScanKeys,
) {
    let mut seen = super::key::KeySet::default();
    for p in points {
        let p = [p.x, p.y, p.z];
        if ray_end(o, p, max_range_m).is_none() {
            out.out_of_range += 1;
            continue;
        }
        match coder.key_from_f32(p) {
            Some(k) => {
                if seen.insert(k) {
                    out.occupied.push(k);
                }
            }
            None => out.out_of_tree += 1,
        }
    }
}

/// Whether an end point counts as a hit (within the maximum range), by
/// OctoMap's test.
#[inline]
pub fn is_in_range(origin: Point3<f32>, p: Point3<f32>, max_range_m: Option<f64>) -> bool {
    ray_end([origin.x, origin.y, origin.z], [p.x, p.y, p.z], max_range_m).is_some()
}

#[cfg(test)]
mod tests {
    use super::super::key::KeySet;
    use super::super::ray::{for_each_ray_key, KeyRay};
    use super::*;

    /// OctoMap's `computeUpdate`, transcribed with hash sets.
    fn reference(
        coder: &KeyCoder,
        o: Point3<f32>,
        points: &[Point3<f32>],
        max_range: Option<f64>,
    ) -> (KeySet, KeySet) {
        let (mut free, mut occupied) = (KeySet::default(), KeySet::default());
        let o3 = [o.x, o.y, o.z];
        let mut ray = KeyRay::new();
        for p in points {
            let p3 = [p.x, p.y, p.z];
            if max_range.is_none_or(|r| norm_f32(sub_f32(p3, o3)) <= r) {
                if ray.compute(coder, o3, p3) {
                    free.extend(ray.keys().iter().copied());
                }
                if let Some(k) = coder.key_from_f32(p3) {
                    occupied.insert(k);
                }
            } else {
                let end = cut_at_range(o3, p3, max_range.unwrap_or(0.0));
                for_each_ray_key(coder, o3, end, |k| {
                    free.insert(k);
                });
            }
        }
        free.retain(|k| !occupied.contains(k));
        (free, occupied)
    }

    fn scan(n: usize, seed: u64) -> Vec<Point3<f32>> {
        let mut uniform = super::super::test_rand::uniform(seed);
        let mut rand = move || uniform() as f32;
        (0..n)
            .map(|i| {
                // A wall at z ≈ 2-3 m and some far points.
                let far = i % 17 == 0;
                Point3::new(
                    rand() * 4.0 - 2.0,
                    rand() * 3.0 - 1.5,
                    if far { 7.0 + rand() } else { 2.0 + rand() },
                )
            })
            .collect()
    }

    #[test]
    fn cells_are_octomaps_compute_update() {
        let coder = KeyCoder::new(0.05);
        let o = Point3::new(0.11f32, -0.07, 0.02);
        let points = scan(4000, 0xdead_beef_1234_5678);
        let mut scratch = ScanScratch::default();
        let mut out = ScanKeys::default();
        for (max_range, threads, free_space) in [
            (Some(5.0), 1, true),
            (None, 1, true),
            (Some(2.5), 3, true),
            (Some(5.0), 1, false),
        ] {
            let cfg = UpdateConfig {
                free_space,
                max_range_m: max_range,
                threads,
            };
            compute_update(&coder, o, &points, &cfg, &mut scratch, &mut out);
            let (free, occupied) = reference(&coder, o, &points, max_range);
            let got_occ: KeySet = out.occupied.iter().copied().collect();
            assert_eq!(got_occ.len(), out.occupied.len(), "occupied listed twice");
            assert_eq!(got_occ, occupied, "{cfg:?}");
            let got_free: KeySet = out.free.iter().copied().collect();
            assert_eq!(got_free.len(), out.free.len(), "free listed twice");
            if free_space {
                assert_eq!(got_free, free, "{cfg:?}");
            } else {
                assert!(out.free.is_empty());
            }
            let expected_far = points
                .iter()
                .filter(|p| {
                    max_range
                        .is_some_and(|r| norm_f32(sub_f32([p.x, p.y, p.z], [o.x, o.y, o.z])) > r)
                })
                .count();
            assert_eq!(out.out_of_range, expected_far, "{cfg:?}");
        }
    }

    #[test]
    fn the_range_test_is_the_square_roots() {
        let mut uniform = super::super::test_rand::uniform(0x1234_5678_9abc_def0);
        let mut rand = move || uniform() as f32;
        for r in [5.0, 0.3, 1e-3, 0.0, -1.0, f64::INFINITY] {
            for _ in 0..20_000 {
                let v = [rand() - 0.5, rand() - 0.5, rand() - 0.5].map(|c| c * 4.0 * r as f32);
                let v = if r.is_finite() {
                    v
                } else {
                    [rand(), 1e30, 0.0]
                };
                // Points at the boundary too: the direction scaled to length r.
                let n = norm_f32(v) as f32;
                let at = v.map(|c| if n > 0.0 { c / n * r as f32 } else { c });
                for v in [v, at] {
                    assert_eq!(farther_than(v, r), norm_f32(v) > r, "{v:?} {r}");
                }
            }
        }
        assert!(!farther_than([f32::NAN, 0.0, 0.0], 1.0));
    }

    #[test]
    fn empty_scans_and_origins_outside_the_tree() {
        let coder = KeyCoder::new(0.01);
        let mut scratch = ScanScratch::default();
        let mut out = ScanKeys::default();
        let cfg = UpdateConfig {
            free_space: true,
            max_range_m: None,
            threads: 1,
        };
        compute_update(&coder, Point3::origin(), &[], &cfg, &mut scratch, &mut out);
        assert!(out.free.is_empty() && out.occupied.is_empty());
        let far = Point3::new(1000.0f32, 0.0, 0.0);
        let pts = [Point3::new(0.5f32, 0.5, 0.5), Point3::new(0.5, 0.5, 0.515)];
        compute_update(&coder, far, &pts, &cfg, &mut scratch, &mut out);
        assert_eq!(out.occupied.len(), 2);
        assert!(out.free.is_empty());
    }
}
