//! Writes what a robot sent as a TUM-layout dump, one directory per edge run,
//! so the pipeline can be checked frame by frame against its source.
//!
//! Durable: a frame is acknowledged only after its colour and depth PNGs, their
//! list lines and its sequence number in `sequences.txt` are fsynced (and the
//! directories holding them). A worker that starts for a run already on disk (a
//! run resumed after an idle end, or after a cloud restart) appends to it and takes
//! its last stored sequence from `sequences.txt`, so the edge skips what is held.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use semlink_proto::Intrinsics;
use semlink_rgbd::tum::TumDumpWriter;
use semlink_rgbd::RgbdFrame;

use crate::{CloudError, CloudResult};

/// The run's stored sequence numbers, one per line, in order.
pub const SEQUENCES_FILE: &str = "sequences.txt";

pub struct DumpRecorder {
    dir: PathBuf,
    writer: Option<TumDumpWriter>,
    sequences: Option<File>,
}

fn io(path: &Path, e: std::io::Error) -> CloudError {
    CloudError::Internal(format!("{}: {e}", path.display()))
}

impl DumpRecorder {
    /// `out/<robot_id>/run-<run_id>`; nothing is created before the first frame.
    pub fn new(out: &Path, robot_id: &str, run_id: u64) -> Self {
        Self {
            dir: out.join(robot_id).join(format!("run-{run_id}")),
            writer: None,
            sequences: None,
        }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The last sequence stored in this run's directory (0: none). A line cut
    /// short by a crash is ignored: its frame was never acknowledged.
    pub fn held_sequence(&self) -> CloudResult<u64> {
        let path = self.dir.join(SEQUENCES_FILE);
        match std::fs::read_to_string(&path) {
            Ok(text) => Ok(text
                .split_inclusive('\n')
                .filter(|l| l.ends_with('\n'))
                .filter_map(|l| l.trim().parse::<u64>().ok())
                .max()
                .unwrap_or(0)),
            // No run stored here (a path that is not a directory fails later, when
            // writing, as a retryable error).
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::NotFound | std::io::ErrorKind::NotADirectory
                ) =>
            {
                Ok(0)
            }
            Err(e) => Err(io(&path, e)),
        }
    }

    pub fn process(&mut self, frame: &RgbdFrame, intrinsics: &Intrinsics) -> CloudResult<()> {
        if self.writer.is_none() {
            let resumed =
                self.dir.join("rgb.txt").is_file() && self.dir.join("depth.txt").is_file();
            let w = if resumed {
                TumDumpWriter::append(&self.dir)?
            } else {
                TumDumpWriter::create(&self.dir, Some(intrinsics), "semlink-cloud received")?
            };
            tracing::info!(dir = %self.dir.display(), resumed, frames = w.frames_written(), "recording received frames");
            self.writer = Some(w.durable(true));
        }
        match self.writer.as_mut() {
            Some(w) => Ok(w.write(frame)?),
            None => Err(CloudError::Internal("recorder not open".into())),
        }
    }

    /// Marks `sequence` as stored (after its frames were written), on disk.
    pub fn commit(&mut self, sequence: u64) -> CloudResult<()> {
        let path = self.dir.join(SEQUENCES_FILE);
        if self.sequences.is_none() {
            std::fs::create_dir_all(&self.dir).map_err(|e| io(&self.dir, e))?;
            let f = OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map_err(|e| io(&path, e))?;
            self.sequences = Some(f);
        }
        let Some(f) = self.sequences.as_mut() else {
            return Err(CloudError::Internal("sequence log not open".into()));
        };
        f.write_all(format!("{sequence}\n").as_bytes())
            .and_then(|()| f.sync_data())
            .map_err(|e| io(&path, e))
    }
}
