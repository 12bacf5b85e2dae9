//! Colour–depth association by nearest timestamp, as TUM's `associate.py`.

use super::IndexEntry;

/// TUM's default `--max_difference` (0.02 s).
pub const DEFAULT_MAX_DIFF_NS: u64 = 20_000_000;

/// One associated pair: indices into the colour and depth lists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Association {
    pub rgb: usize,
    pub depth: usize,
}

/// Greedy matching on ascending |Δt| below `max_diff_ns`, each stamp used once,
/// result in colour-time order. Same pairs as `associate.py` with offset 0
/// (ties broken by colour then depth stamp, as Python's tuple sort does).
/// Both lists must be sorted by time, which `read_index` guarantees.
pub fn associate(rgb: &[IndexEntry], depth: &[IndexEntry], max_diff_ns: u64) -> Vec<Association> {
    // Candidate pairs only within the window: O(n log n + candidates), not O(n·m).
    let mut candidates: Vec<(u64, u64, u64, usize, usize)> = Vec::new();
    for (i, r) in rgb.iter().enumerate() {
        let start = depth.partition_point(|d| d.stamp_ns.saturating_add(max_diff_ns) <= r.stamp_ns);
        for (j, d) in depth.iter().enumerate().skip(start) {
            let diff = d.stamp_ns.abs_diff(r.stamp_ns);
            if d.stamp_ns > r.stamp_ns && diff >= max_diff_ns {
                break;
            }
            if diff < max_diff_ns {
                candidates.push((diff, r.stamp_ns, d.stamp_ns, i, j));
            }
        }
    }
    candidates.sort_unstable();
    let mut rgb_used = vec![false; rgb.len()];
    let mut depth_used = vec![false; depth.len()];
    let mut pairs = Vec::new();
    for (_, _, _, i, j) in candidates {
        if !rgb_used[i] && !depth_used[j] {
            rgb_used[i] = true;
            depth_used[j] = true;
            pairs.push(Association { rgb: i, depth: j });
        }
    }
    pairs.sort_unstable_by_key(|a| a.rgb);
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn list(stamps_ms: &[u64]) -> Vec<IndexEntry> {
        stamps_ms
            .iter()
            .map(|&ms| IndexEntry {
                stamp_ns: ms * 1_000_000,
                file: PathBuf::from(format!("{ms}.png")),
            })
            .collect()
    }

    #[test]
    fn nearest_within_bound_each_used_once() {
        let rgb = list(&[0, 33, 66, 200]);
        let depth = list(&[1, 30, 40, 67, 300]);
        let pairs = associate(&rgb, &depth, DEFAULT_MAX_DIFF_NS);
        assert_eq!(
            pairs,
            vec![
                Association { rgb: 0, depth: 0 },
                Association { rgb: 1, depth: 1 },
                Association { rgb: 2, depth: 3 },
            ]
        );
    }

    #[test]
    fn matches_brute_force_greedy() {
        // Irregular stamps with many near-ties: compare with the O(n·m) definition.
        let rgb: Vec<u64> = (0..60).map(|i| i * 33 + (i * 7) % 11).collect();
        let depth: Vec<u64> = (0..70).map(|i| i * 29 + (i * 5) % 13).collect();
        let (r, d) = (list(&rgb), list(&depth));
        let mut all: Vec<(u64, u64, u64, usize, usize)> = Vec::new();
        for (i, a) in r.iter().enumerate() {
            for (j, b) in d.iter().enumerate() {
                let diff = a.stamp_ns.abs_diff(b.stamp_ns);
                if diff < DEFAULT_MAX_DIFF_NS {
                    all.push((diff, a.stamp_ns, b.stamp_ns, i, j));
                }
            }
        }
        all.sort();
        let (mut ur, mut ud, mut expected) = (vec![false; 60], vec![false; 70], Vec::new());
        for (_, _, _, i, j) in all {
            if !ur[i] && !ud[j] {
                ur[i] = true;
                ud[j] = true;
                expected.push(Association { rgb: i, depth: j });
            }
        }
        expected.sort_by_key(|a| a.rgb);
        assert_eq!(associate(&r, &d, DEFAULT_MAX_DIFF_NS), expected);
    }
}
