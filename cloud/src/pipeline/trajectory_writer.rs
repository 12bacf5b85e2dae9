//! Where a live run's poses go: `trajectory.txt` beside the run's dump, appended as
//! each frame is tracked (so a crash keeps what was tracked), and rewritten with the
//! optimized poses when the run's localizer finishes (temp file + rename). A run
//! resumed from disk keeps the poses written before (`earlier`) and appends. Written
//! on the run's poses thread: a line per frame is no work for a thread of its own.

use std::fs::File;
use std::io::Write;
use std::path::PathBuf;

use super::localize::LocalizerEvent;
use crate::localize::trajectory::{format_line, write_tum, StampedPose};

pub struct TrajectoryFile {
    dir: PathBuf,
    earlier: Vec<StampedPose>,
    file: Option<File>,
    /// The file could not be written: said once, not at every frame.
    failed: bool,
}

impl TrajectoryFile {
    pub fn new(dir: PathBuf, earlier: Vec<StampedPose>) -> Self {
        Self {
            dir,
            earlier,
            file: None,
            failed: false,
        }
    }

    fn path(&self) -> PathBuf {
        self.dir.join("trajectory.txt")
    }

    fn open(&mut self) -> std::io::Result<&mut File> {
        let f = match self.file.take() {
            Some(f) => f,
            None => {
                std::fs::create_dir_all(&self.dir)?;
                let path = self.path();
                if path.is_file() {
                    std::fs::OpenOptions::new().append(true).open(&path)?
                } else {
                    let mut f = File::create(&path)?;
                    f.write_all(b"# semlink-cloud live trajectory (camera to world)\n# timestamp tx ty tz qx qy qz qw\n")?;
                    f
                }
            }
        };
        Ok(self.file.insert(f))
    }

    pub fn event(&mut self, event: &LocalizerEvent) {
        match event {
            LocalizerEvent::Pose(p) => {
                let Some(pose) = p.world_from_camera else {
                    tracing::warn!(
                        stamp_ns = p.stamp_ns,
                        why = p.why.as_deref().unwrap_or(""),
                        "frame lost"
                    );
                    return;
                };
                if self.failed {
                    return;
                }
                let line = format_line(&StampedPose {
                    stamp_ns: p.stamp_ns,
                    world_from_camera: pose,
                });
                let written = self
                    .open()
                    .and_then(|f| f.write_all(line.as_bytes()).and_then(|()| f.flush()));
                if let Err(e) = written {
                    tracing::error!(path = %self.path().display(), error = %e, "cannot write the trajectory");
                    self.failed = true;
                }
            }
            LocalizerEvent::KeyframesMoved(k) => {
                tracing::info!(keyframes = k.len(), "loop closed: keyframe poses updated");
            }
            LocalizerEvent::Finished {
                trajectory, lost, ..
            } => {
                drop(self.file.take());
                let path = self.path();
                let tmp = self.dir.join(".trajectory.txt.partial");
                let all: Vec<StampedPose> =
                    self.earlier.iter().chain(trajectory).copied().collect();
                let done = write_tum(&tmp, &all, "semlink-cloud trajectory after loop closure")
                    .map_err(|e| e.to_string())
                    .and_then(|()| std::fs::rename(&tmp, &path).map_err(|e| e.to_string()));
                match done {
                    Ok(()) => {
                        tracing::info!(path = %path.display(), poses = trajectory.len(), lost = lost.len(), "trajectory written")
                    }
                    Err(e) => {
                        tracing::error!(path = %path.display(), error = %e, "cannot write the trajectory")
                    }
                }
            }
        }
    }
}
