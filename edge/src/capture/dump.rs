//! A recorded TUM-layout dump as a source.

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
}

impl DumpSource {
    pub fn open(dir: &Path, max_diff_ns: u64, pace: Pace) -> EdgeResult<Self> {
        let dump = TumDump::open_with_max_diff(dir, max_diff_ns)?;
        let size = if dump.is_empty() {
            None
        } else {
            let first = dump.load(0)?;
            Some((first.width(), first.height()))
        };
        Ok(Self {
            dump,
            next: 0,
            pace,
            clock: None,
            size,
        })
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
        Some(self.dump.len() - self.next)
    }

    fn is_live(&self) -> bool {
        self.pace == Pace::Recorded
    }

    fn next_frame(&mut self) -> EdgeResult<Option<RgbdFrame>> {
        if self.next >= self.dump.len() {
            return Ok(None);
        }
        let frame = self.dump.load(self.next)?;
        self.next += 1;
        if self.pace == Pace::Recorded {
            let (start, first_ns) = *self
                .clock
                .get_or_insert((Instant::now(), frame.rgb_stamp_ns));
            let due = start + Duration::from_nanos(frame.rgb_stamp_ns.saturating_sub(first_ns));
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        Ok(Some(frame))
    }
}
