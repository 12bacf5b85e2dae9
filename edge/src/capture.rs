//! RGB-D sources. A source yields associated frames; recorded ones can be paced
//! at their recorded rate (to behave like a live camera) or read flat out.

use std::path::Path;
use std::time::{Duration, Instant};

use semlink_proto::Intrinsics;
use semlink_rgbd::tum::{TumDump, TumDumpWriter};
use semlink_rgbd::RgbdFrame;

use crate::EdgeResult;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Pace {
    /// Replay at the recorded frame rate, as a live camera would deliver.
    Recorded,
    /// As fast as the pipeline takes frames.
    Fast,
}

pub trait RgbdSource: Send {
    fn describe(&self) -> String;

    fn intrinsics(&self) -> Option<Intrinsics>;

    /// Frames still to come, when known.
    fn remaining(&self) -> Option<usize>;

    /// A live source cannot wait for a slow link: its frames are dropped instead.
    fn is_live(&self) -> bool;

    /// `Ok(None)` at the end of the source.
    fn next_frame(&mut self) -> EdgeResult<Option<RgbdFrame>>;
}

/// A recorded TUM-layout dump.
pub struct DumpSource {
    dump: TumDump,
    next: usize,
    pace: Pace,
    clock: Option<(Instant, u64)>,
}

impl DumpSource {
    pub fn open(dir: &Path, max_diff_ns: u64, pace: Pace) -> EdgeResult<Self> {
        Ok(Self {
            dump: TumDump::open_with_max_diff(dir, max_diff_ns)?,
            next: 0,
            pace,
            clock: None,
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

/// Records any source to a TUM-layout dump (lossless PNGs). Returns the frame count.
pub fn record(source: &mut dyn RgbdSource, out: &Path) -> EdgeResult<usize> {
    let k = source.intrinsics();
    let mut writer = TumDumpWriter::create(
        out,
        k.as_ref(),
        &format!("semlink-edge record: {}", source.describe()),
    )?;
    while let Some(frame) = source.next_frame()? {
        writer.write(&frame)?;
    }
    Ok(writer.frames_written())
}
