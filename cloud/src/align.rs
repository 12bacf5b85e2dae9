//! Pairs decoded colour with depth by timestamp on the receiving side.
//!
//! Online version of TUM's association: an arriving half is matched with the
//! nearest pending half of the other kind within `max_diff_ns`; halves that can
//! no longer be matched (older than the newest stamp by more than the bound)
//! are counted as unpaired.

use std::collections::VecDeque;

use image::RgbImage;
use semlink_rgbd::{DepthImage, RgbdFrame};

pub struct FrameAligner {
    max_diff_ns: u64,
    rgb: VecDeque<(u64, RgbImage)>,
    depth: VecDeque<(u64, DepthImage)>,
    newest_ns: u64,
    unpaired: u64,
}

impl FrameAligner {
    pub fn new(max_diff_ns: u64) -> Self {
        Self {
            max_diff_ns,
            rgb: VecDeque::new(),
            depth: VecDeque::new(),
            newest_ns: 0,
            unpaired: 0,
        }
    }

    pub fn unpaired(&self) -> u64 {
        self.unpaired
    }

    /// Takes whatever halves arrived and returns the pairs completed by them.
    pub fn process(
        &mut self,
        rgb: Option<(u64, RgbImage)>,
        depth: Option<(u64, DepthImage)>,
    ) -> Vec<RgbdFrame> {
        let mut out = Vec::new();
        if let Some(r) = rgb {
            self.newest_ns = self.newest_ns.max(r.0);
            self.rgb.push_back(r);
        }
        if let Some(d) = depth {
            self.newest_ns = self.newest_ns.max(d.0);
            self.depth.push_back(d);
        }
        // Match closest pairs first, as the offline association does.
        loop {
            let mut best: Option<(u64, usize, usize)> = None;
            for (i, (tr, _)) in self.rgb.iter().enumerate() {
                for (j, (td, _)) in self.depth.iter().enumerate() {
                    let diff = tr.abs_diff(*td);
                    if diff < self.max_diff_ns && best.is_none_or(|(b, _, _)| diff < b) {
                        best = Some((diff, i, j));
                    }
                }
            }
            let Some((_, i, j)) = best else { break };
            if let (Some((rgb_stamp_ns, rgb)), Some((depth_stamp_ns, depth))) =
                (self.rgb.remove(i), self.depth.remove(j))
            {
                out.push(RgbdFrame {
                    rgb_stamp_ns,
                    depth_stamp_ns,
                    rgb,
                    depth,
                });
            }
        }
        self.evict();
        out.sort_by_key(|f| f.rgb_stamp_ns);
        out
    }

    /// Everything still pending can no longer be paired.
    pub fn flush(&mut self) -> u64 {
        let n = (self.rgb.len() + self.depth.len()) as u64;
        self.rgb.clear();
        self.depth.clear();
        self.unpaired += n;
        n
    }

    fn evict(&mut self) {
        let horizon = self.newest_ns.saturating_sub(2 * self.max_diff_ns);
        let before = self.rgb.len() + self.depth.len();
        self.rgb.retain(|r| r.0 >= horizon);
        self.depth.retain(|d| d.0 >= horizon);
        self.unpaired += (before - self.rgb.len() - self.depth.len()) as u64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn rgb(t: u64) -> Option<(u64, RgbImage)> {
        Some((t * MS, RgbImage::new(1, 1)))
    }

    fn depth(t: u64) -> Option<(u64, DepthImage)> {
        Some((t * MS, DepthImage::new(1, 1)))
    }

    #[test]
    fn pairs_halves_arriving_apart_and_counts_orphans() {
        let mut a = FrameAligner::new(20 * MS);
        assert_eq!(a.process(rgb(0), depth(1)).len(), 1);
        assert!(a.process(rgb(33), None).is_empty());
        let p = a.process(None, depth(35));
        assert_eq!((p[0].rgb_stamp_ns, p[0].depth_stamp_ns), (33 * MS, 35 * MS));
        // A colour frame whose depth never comes is evicted once time moves on.
        assert!(a.process(rgb(66), None).is_empty());
        assert_eq!(a.process(rgb(200), depth(201)).len(), 1);
        assert_eq!(a.unpaired(), 1);
        a.process(None, depth(300));
        assert_eq!(a.flush(), 1);
        assert_eq!(a.unpaired(), 2);
    }
}
