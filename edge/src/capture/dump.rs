//! A recorded TUM-layout dump as a source, played once or looped (a soak, a demo
//! that runs for as long as it is watched), like `rosbag play --loop --rate`.

use std::path::Path;
use std::time::{Duration, Instant};

use semlink_proto::Intrinsics;
use semlink_rgbd::tum::TumDump;
use semlink_rgbd::RgbdFrame;

use super::{Pace, RgbdSource};
use crate::EdgeResult;

pub struct DumpSource {
    dump: TumDump,
    next: usize,
    pace: Pace,
    clock: Option<(Instant, u64)>,
    size: Option<(u32, u32)>,
    /// Plays of the dump, 0: until stopped.
    loops: u32,
    /// Plays finished so far.
    played: u32,
    /// Recorded time is divided by this.
    rate: f64,
    /// What each play moves the stamps on by: the dump's span plus one frame
    /// interval, so that stamps keep rising (the cloud keys frames by stamp).
    period_ns: u64,
    /// The first play's frames, reused by the later ones when they fit in
    /// [`LOOP_CACHE_MAX_BYTES`] (decoding PNGs again would be most of the edge's work).
    cache: Option<Vec<RgbdFrame>>,
}

/// Decoded frames a looped dump keeps in memory at most; a larger dump is read
/// from disk on every play.
pub const LOOP_CACHE_MAX_BYTES: u64 = 1 << 30;

impl DumpSource {
    pub fn open(dir: &Path, max_diff_ns: u64, pace: Pace) -> EdgeResult<Self> {
        let dump = TumDump::open_with_max_diff(dir, max_diff_ns)?;
        let size = if dump.is_empty() {
            None
        } else {
            let first = dump.load(0)?;
            Some((first.width(), first.height()))
        };
        let stamps = dump.associated_stamps();
        let span = match (stamps.first(), stamps.last()) {
            (Some(a), Some(b)) => b.0.saturating_sub(a.0),
            _ => 0,
        };
        let interval = span / (stamps.len().max(2) as u64 - 1);
        Ok(Self {
            dump,
            next: 0,
            pace,
            clock: None,
            size,
            loops: 1,
            played: 0,
            rate: 1.0,
            period_ns: span + interval.max(1),
            cache: None,
        })
    }

    /// Plays the dump `loops` times (0: until stopped) at `rate` times the recorded
    /// speed. Play `k` (from 0) has its stamps moved on by `k` × the dump's period.
    pub fn looped(mut self, loops: u32, rate: f64) -> Self {
        self.loops = loops;
        self.rate = rate;
        let frame_bytes = self
            .size
            .map_or(0, |(w, h)| u64::from(w) * u64::from(h) * 5);
        if loops != 1 && frame_bytes * self.dump.len() as u64 <= LOOP_CACHE_MAX_BYTES {
            self.cache = Some(Vec::with_capacity(self.dump.len()));
        }
        self
    }

    /// Frame `i` of the dump, from the cache once the first play filled it.
    fn load(&mut self, i: usize) -> EdgeResult<RgbdFrame> {
        if let Some(frame) = self.cache.as_ref().and_then(|c| c.get(i)) {
            return Ok(frame.clone());
        }
        let frame = self.dump.load(i)?;
        if let Some(cache) = self.cache.as_mut().filter(|c| c.len() == i) {
            cache.push(frame.clone());
        }
        Ok(frame)
    }

    pub fn dump(&self) -> &TumDump {
        &self.dump
    }
}

impl RgbdSource for DumpSource {
    fn describe(&self) -> String {
        format!("dump {}", self.dump.dir().display())
    }

    fn intrinsics(&self) -> Option<Intrinsics> {
        self.dump.intrinsics().cloned()
    }

    fn frame_size(&self) -> Option<(u32, u32)> {
        self.size
    }

    fn remaining(&self) -> Option<usize> {
        if self.loops == 0 {
            return None;
        }
        let plays_left = self.loops.saturating_sub(self.played).saturating_sub(1) as usize;
        Some(self.dump.len() - self.next + plays_left * self.dump.len())
    }

    fn is_live(&self) -> bool {
        self.pace == Pace::Recorded
    }

    fn next_frame(&mut self) -> EdgeResult<Option<RgbdFrame>> {
        if self.next >= self.dump.len() {
            self.played = self.played.saturating_add(1);
            if self.dump.is_empty() || (self.loops != 0 && self.played >= self.loops) {
                return Ok(None);
            }
            self.next = 0;
        }
        let mut frame = self.load(self.next)?;
        self.next += 1;
        let shift = self.period_ns.saturating_mul(u64::from(self.played));
        frame.rgb_stamp_ns = frame.rgb_stamp_ns.saturating_add(shift);
        frame.depth_stamp_ns = frame.depth_stamp_ns.saturating_add(shift);
        if self.pace == Pace::Recorded {
            let (start, first_ns) = *self
                .clock
                .get_or_insert((Instant::now(), frame.rgb_stamp_ns));
            let recorded = frame.rgb_stamp_ns.saturating_sub(first_ns) as f64 / self.rate;
            let due = start + Duration::from_secs_f64(recorded * 1e-9);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        Ok(Some(frame))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/tum_fr1_rpy_5")
    }

    fn open() -> DumpSource {
        DumpSource::open(
            &fixture(),
            semlink_rgbd::tum::DEFAULT_MAX_DIFF_NS,
            Pace::Fast,
        )
        .expect("fixture")
    }

    #[test]
    fn a_looped_dump_repeats_its_frames_with_rising_stamps() {
        let mut once = open();
        let mut first = Vec::new();
        while let Some(f) = once.next_frame().expect("frame") {
            first.push(f);
        }
        assert_eq!(first.len(), 5);

        let mut looped = open().looped(3, 1.0);
        assert_eq!(looped.remaining(), Some(15));
        let mut frames = Vec::new();
        while let Some(f) = looped.next_frame().expect("frame") {
            frames.push(f);
            assert_eq!(looped.remaining(), Some(15 - frames.len()));
        }
        assert_eq!(frames.len(), 15);
        assert!(looped.next_frame().expect("end").is_none());
        assert!(frames
            .windows(2)
            .all(|w| w[1].rgb_stamp_ns > w[0].rgb_stamp_ns));
        let period = frames[5].rgb_stamp_ns - frames[0].rgb_stamp_ns;
        for (i, f) in frames.iter().enumerate() {
            let original = &first[i % 5];
            let shift = period * (i / 5) as u64;
            assert_eq!(f.rgb_stamp_ns, original.rgb_stamp_ns + shift);
            assert_eq!(f.depth_stamp_ns, original.depth_stamp_ns + shift);
            assert!(
                f.rgb == original.rgb && f.depth == original.depth,
                "frame {i}"
            );
        }
        // The period is the dump's span plus one frame interval.
        let span = first[4].rgb_stamp_ns - first[0].rgb_stamp_ns;
        assert_eq!(period, span + span / 4);
    }

    #[test]
    fn an_endless_loop_has_no_known_end() {
        let mut endless = open().looped(0, 1.0);
        assert_eq!(endless.remaining(), None);
        for _ in 0..12 {
            assert!(endless.next_frame().expect("frame").is_some());
        }
    }

    #[test]
    fn rate_speeds_up_a_recorded_replay() {
        let mut fast = DumpSource::open(
            &fixture(),
            semlink_rgbd::tum::DEFAULT_MAX_DIFF_NS,
            Pace::Recorded,
        )
        .expect("fixture")
        .looped(2, 4.0);
        let started = Instant::now();
        let mut stamps = Vec::new();
        while let Some(f) = fast.next_frame().expect("frame") {
            stamps.push(f.rgb_stamp_ns);
        }
        let elapsed = started.elapsed().as_secs_f64();
        assert_eq!(stamps.len(), 10);
        let recorded = (stamps[9] - stamps[0]) as f64 * 1e-9;
        // Paced to a quarter of the recorded time (~0.3 s); the upper bound leaves
        // room for reading the frames on a busy machine.
        assert!(
            elapsed >= recorded / 4.0 * 0.95 && elapsed < recorded * 0.9,
            "{elapsed:.3} s for {recorded:.3} s recorded at 4x"
        );
    }
}
