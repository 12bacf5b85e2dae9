//! Where a live run's poses go: `trajectory.txt` beside the run's dump,
//! appended as each frame is tracked (so a crash keeps what was tracked), and
//! rewritten with the optimized poses when the run's localizer finishes. A run
//! resumed from disk keeps the poses written before (`earlier`) and appends.

use std::io::Write;
use std::path::PathBuf;
use std::sync::mpsc::Receiver;

use super::localize::LocalizerEvent;
use crate::localize::trajectory::{format_line, write_tum, StampedPose};

pub fn spawn(
    dir: PathBuf,
    events: Receiver<LocalizerEvent>,
    earlier: Vec<StampedPose>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("trajectory".into())
        .spawn(move || {
            let path = dir.join("trajectory.txt");
            let mut file = None;
            for event in events {
                match event {
                    LocalizerEvent::Pose(p) => {
                        let Some(pose) = p.world_from_camera else {
                            tracing::warn!(stamp_ns = p.stamp_ns, why = p.why.as_deref().unwrap_or(""), "frame lost");
                            continue;
                        };
                        if file.is_none() {
                            let opened = std::fs::create_dir_all(&dir).and_then(|()| {
                                if path.is_file() {
                                    return std::fs::OpenOptions::new().append(true).open(&path);
                                }
                                let mut f = std::fs::File::create(&path)?;
                                f.write_all(b"# semlink-cloud live trajectory (camera to world)\n# timestamp tx ty tz qx qy qz qw\n")?;
                                Ok(f)
                            });
                            match opened {
                                Ok(f) => file = Some(f),
                                Err(e) => {
                                    tracing::error!(path = %path.display(), error = %e, "cannot write the trajectory");
                                    return;
                                }
                            }
                        }
                        let line = format_line(&StampedPose {
                            stamp_ns: p.stamp_ns,
                            world_from_camera: pose,
                        });
                        if let Some(f) = file.as_mut() {
                            if let Err(e) = f.write_all(line.as_bytes()).and_then(|()| f.flush()) {
                                tracing::error!(path = %path.display(), error = %e, "cannot write the trajectory");
                            }
                        }
                    }
                    LocalizerEvent::KeyframesMoved(k) => {
                        tracing::info!(keyframes = k.len(), "loop closed: keyframe poses updated");
                    }
                    LocalizerEvent::Finished {
                        trajectory, lost, ..
                    } => {
                        drop(file.take());
                        let tmp = dir.join(".trajectory.txt.partial");
                        let all: Vec<StampedPose> = earlier.iter().chain(&trajectory).copied().collect();
                        let done = write_tum(&tmp, &all, "semlink-cloud trajectory after loop closure")
                            .map_err(|e| e.to_string())
                            .and_then(|()| std::fs::rename(&tmp, &path).map_err(|e| e.to_string()));
                        match done {
                            Ok(()) => tracing::info!(path = %path.display(), poses = trajectory.len(), lost = lost.len(), "trajectory written"),
                            Err(e) => tracing::error!(path = %path.display(), error = %e, "cannot write the trajectory"),
                        }
                    }
                }
            }
        })
}
