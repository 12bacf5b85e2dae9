//! Pairs a colour-only stream (a V4L2 camera) with a depth stream from another
//! device. The two clocks differ, so both are stamped on the host's clock on
//! arrival; each colour frame takes the nearest unused depth frame within the
//! bound (one-to-one, as TUM's `associate.py`),
//! and a colour frame with none in reach is dropped and counted, never sent
//! without depth.

use std::collections::VecDeque;

use image::RgbImage;
use semlink_proto::Intrinsics;
use semlink_rgbd::{DepthImage, RgbdFrame};

use super::RgbdSource;
use crate::{EdgeError, EdgeResult};

pub struct StampedColor {
    pub stamp_ns: u64,
    pub rgb: RgbImage,
}

pub struct StampedDepth {
    pub stamp_ns: u64,
    pub depth: DepthImage,
}

/// A live colour stream; `Ok(None)` when it ends. Not `Send`: device handles
/// often are not, and a device thread pairs its own streams.
pub trait ColorStream {
    fn describe(&self) -> String;
    /// Frames the camera delivered while the consumer was still busy.
    fn dropped(&self) -> u64 {
        0
    }
    fn next_color(&mut self) -> EdgeResult<Option<StampedColor>>;
}

/// A live depth stream, registered to the colour camera (same size, same
/// optical centre); `Ok(None)` when it ends.
pub trait DepthStream {
    fn describe(&self) -> String;
    fn next_depth(&mut self) -> EdgeResult<Option<StampedDepth>>;
}

pub struct PairedSource<C, D> {
    color: C,
    depth: D,
    intrinsics: Option<Intrinsics>,
    max_diff_ns: u64,
    pending: VecDeque<StampedDepth>,
    depth_done: bool,
    unpaired: u64,
}

impl<C: ColorStream, D: DepthStream> PairedSource<C, D> {
    pub fn new(color: C, depth: D, intrinsics: Option<Intrinsics>, max_diff_ns: u64) -> Self {
        Self {
            color,
            depth,
            intrinsics,
            max_diff_ns,
            pending: VecDeque::new(),
            depth_done: false,
            unpaired: 0,
        }
    }

    /// Colour frames dropped because no depth frame was within the bound.
    pub fn unpaired(&self) -> u64 {
        self.unpaired
    }

    /// Reads depth until one frame is past `stamp + bound` (so the nearest one
    /// is known) or the depth stream ends.
    fn fill_depth_to(&mut self, stamp_ns: u64) -> EdgeResult<()> {
        while !self.depth_done
            && self
                .pending
                .back()
                .is_none_or(|d| d.stamp_ns <= stamp_ns + self.max_diff_ns)
        {
            match self.depth.next_depth()? {
                Some(d) => self.pending.push_back(d),
                None => self.depth_done = true,
            }
        }
        Ok(())
    }

    fn take_nearest(&mut self, stamp_ns: u64) -> Option<StampedDepth> {
        // Depth older than what this colour frame could use is of no use to later ones.
        while self
            .pending
            .front()
            .is_some_and(|d| d.stamp_ns + self.max_diff_ns < stamp_ns)
        {
            self.pending.pop_front();
        }
        let (best, diff) = self
            .pending
            .iter()
            .enumerate()
            .map(|(i, d)| (i, d.stamp_ns.abs_diff(stamp_ns)))
            .min_by_key(|&(_, diff)| diff)?;
        if diff > self.max_diff_ns {
            return None;
        }
        // Everything before the chosen one is older still: drop it with it.
        self.pending.drain(..best).for_each(drop);
        self.pending.pop_front()
    }
}

impl<C: ColorStream + Send, D: DepthStream + Send> RgbdSource for PairedSource<C, D> {
    fn describe(&self) -> String {
        PairedSource::describe(self)
    }

    fn intrinsics(&self) -> Option<Intrinsics> {
        self.intrinsics.clone()
    }

    fn remaining(&self) -> Option<usize> {
        None
    }

    fn is_live(&self) -> bool {
        true
    }

    fn dropped_at_source(&self) -> u64 {
        self.unpaired + self.color.dropped()
    }

    fn next_frame(&mut self) -> EdgeResult<Option<RgbdFrame>> {
        self.next_pair()
    }
}

impl<C: ColorStream, D: DepthStream> PairedSource<C, D> {
    pub fn describe(&self) -> String {
        format!(
            "colour {} + depth {}",
            self.color.describe(),
            self.depth.describe()
        )
    }

    /// The next colour frame with its depth; `Ok(None)` when colour ends.
    pub fn next_pair(&mut self) -> EdgeResult<Option<RgbdFrame>> {
        loop {
            let Some(color) = self.color.next_color()? else {
                return Ok(None);
            };
            self.fill_depth_to(color.stamp_ns)?;
            let Some(depth) = self.take_nearest(color.stamp_ns) else {
                self.unpaired += 1;
                if self.depth_done && self.pending.is_empty() {
                    return Err(EdgeError::Source(format!(
                        "the depth stream ({}) ended; colour frames cannot go out without depth",
                        self.depth.describe()
                    )));
                }
                tracing::debug!(
                    stamp_ns = color.stamp_ns,
                    "colour frame with no depth in reach dropped"
                );
                continue;
            };
            if depth.depth.dimensions() != color.rgb.dimensions() {
                return Err(EdgeError::Source(format!(
                    "depth is {}x{} but colour is {}x{}: set both streams to the same mode (depth registered to colour)",
                    depth.depth.width(),
                    depth.depth.height(),
                    color.rgb.width(),
                    color.rgb.height()
                )));
            }
            return Ok(Some(RgbdFrame {
                rgb_stamp_ns: color.stamp_ns,
                depth_stamp_ns: depth.stamp_ns,
                rgb: color.rgb,
                depth: depth.depth,
            }));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Colors(VecDeque<u64>);
    struct Depths(VecDeque<u64>);

    impl ColorStream for Colors {
        fn describe(&self) -> String {
            "test colour".into()
        }
        fn next_color(&mut self) -> EdgeResult<Option<StampedColor>> {
            Ok(self.0.pop_front().map(|stamp_ns| StampedColor {
                stamp_ns,
                rgb: RgbImage::new(4, 2),
            }))
        }
    }

    impl DepthStream for Depths {
        fn describe(&self) -> String {
            "test depth".into()
        }
        fn next_depth(&mut self) -> EdgeResult<Option<StampedDepth>> {
            Ok(self.0.pop_front().map(|stamp_ns| StampedDepth {
                stamp_ns,
                depth: DepthImage::new(4, 2),
            }))
        }
    }

    const MS: u64 = 1_000_000;

    fn source(colors: &[u64], depths: &[u64]) -> PairedSource<Colors, Depths> {
        PairedSource::new(
            Colors(colors.iter().map(|c| c * MS).collect()),
            Depths(depths.iter().map(|d| d * MS).collect()),
            None,
            20 * MS,
        )
    }

    #[test]
    fn pairs_each_colour_frame_with_the_nearest_depth() {
        // Uneven offsets, and one colour frame with depth just out of reach.
        let mut s = source(
            &[0, 33, 66, 100, 133, 300, 333],
            &[5, 45, 85, 110, 140, 325, 365],
        );
        let mut pairs = Vec::new();
        let err = loop {
            match s.next_frame() {
                Ok(Some(f)) => pairs.push((f.rgb_stamp_ns / MS, f.depth_stamp_ns / MS)),
                Ok(None) => break None,
                Err(e) => break Some(e),
            }
        };
        assert_eq!(
            pairs,
            vec![
                (0, 5),
                (33, 45),
                (66, 85),
                (100, 110),
                (133, 140),
                (333, 325)
            ]
        );
        assert!(err.is_none());
        assert_eq!(s.unpaired(), 1);
    }

    #[test]
    fn colour_without_depth_is_dropped_and_counted() {
        let mut s = source(&[0, 100, 200], &[1, 199]);
        let a = s.next_frame().expect("ok").expect("frame");
        assert_eq!(a.depth_stamp_ns, MS);
        let b = s.next_frame().expect("ok").expect("frame");
        assert_eq!((b.rgb_stamp_ns, b.depth_stamp_ns), (200 * MS, 199 * MS));
        assert_eq!(s.unpaired(), 1);
        // The pipeline's summary sees it as a drop at the source.
        assert_eq!(s.dropped_at_source(), 1);
        assert!(s.next_frame().expect("ok").is_none());
    }

    #[test]
    fn a_dead_depth_stream_is_an_error_not_silence() {
        let mut s = source(&[0, 100, 200], &[0]);
        assert!(s.next_frame().expect("ok").is_some());
        let err = s.next_frame().expect_err("depth ended");
        assert!(err.to_string().contains("test depth"), "{err}");
    }
}
