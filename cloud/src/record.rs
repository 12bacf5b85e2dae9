//! Writes what a robot sent as a TUM-layout dump, one directory per edge run,
//! so the pipeline can be checked frame by frame against its source.

use std::path::{Path, PathBuf};

use semlink_proto::Intrinsics;
use semlink_rgbd::tum::TumDumpWriter;
use semlink_rgbd::RgbdFrame;

use crate::{CloudError, CloudResult};

pub struct DumpRecorder {
    dir: PathBuf,
    writer: Option<TumDumpWriter>,
}

impl DumpRecorder {
    /// `out/<robot_id>/run-<run_id>`; nothing is created before the first frame.
    pub fn new(out: &Path, robot_id: &str, run_id: u64) -> Self {
        Self {
            dir: out.join(robot_id).join(format!("run-{run_id}")),
            writer: None,
        }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn process(&mut self, frame: &RgbdFrame, intrinsics: &Intrinsics) -> CloudResult<()> {
        if self.writer.is_none() {
            let w = TumDumpWriter::create(&self.dir, Some(intrinsics), "semlink-cloud received")?;
            tracing::info!(dir = %self.dir.display(), "recording received frames");
            self.writer = Some(w);
        }
        match self.writer.as_mut() {
            Some(w) => Ok(w.write(frame)?),
            None => Err(CloudError::Internal("recorder not open".into())),
        }
    }
}
