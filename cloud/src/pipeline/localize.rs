//! The tracker on its own thread, as ORB-SLAM runs tracking: aligned frames
//! come in over a bounded channel (the decoder blocks when tracking falls
//! behind, so no frame is skipped unseen), poses go out over another, and
//! after a loop closure the moved keyframe poses go out too, for the mapper.
//! Local BA (ORB-SLAM's local mapping) and loop closing run on threads of
//! their own beside it.

use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError};
use std::thread::JoinHandle;

use semlink_proto::Intrinsics;
use semlink_rgbd::RgbdFrame;

use crate::localize::tracker::{
    local_ba, BaJob, BaResult, LoopCloser, LoopInput, LoopResult, LostFrame, TrackOutput, Tracker,
    TrackerConfig,
};
use crate::localize::trajectory::StampedPose;

pub struct LocalizerInput {
    pub frame: RgbdFrame,
    pub intrinsics: Intrinsics,
    /// A frame tracked before, at this pose (a run resumed from disk): the tracker
    /// starts its world frame there if it has not started yet ([`Tracker::seed`]).
    /// No event answers it: its pose is on disk already.
    pub seed: Option<nalgebra::Isometry3<f64>>,
}

#[derive(Clone)]
pub enum LocalizerEvent {
    /// One per input frame, in order: its pose, or why it is lost.
    Pose(TrackOutput),
    /// Keyframe poses after a loop closure (camera to world).
    KeyframesMoved(Vec<StampedPose>),
    /// The input ended: the final (optimized) trajectory.
    Finished {
        trajectory: Vec<StampedPose>,
        keyframes: Vec<StampedPose>,
        lost: Vec<LostFrame>,
        loops_closed: usize,
    },
}

pub struct Localizer {
    pub input: SyncSender<LocalizerInput>,
    pub events: Receiver<LocalizerEvent>,
    pub thread: JoinHandle<()>,
}

/// Starts the localization thread; it ends when `input` is dropped.
pub fn spawn(cfg: TrackerConfig, capacity: usize) -> std::io::Result<Localizer> {
    let (input, rx) = mpsc::sync_channel::<LocalizerInput>(capacity);
    let (tx, events) = mpsc::sync_channel::<LocalizerEvent>(capacity);
    let (job_tx, job_rx) = mpsc::channel::<LoopInput>();
    let (ba_tx, ba_rx) = mpsc::channel::<BaJob>();
    let (ba_done_tx, ba_done) = mpsc::channel::<Option<BaResult>>();
    // Only a tracker with local BA gets its thread (a run's threads count
    // against the service's limits).
    if cfg.local_ba {
        spawn_local_ba(ba_rx, ba_done_tx)?;
    }
    let (loop_tx, loop_rx) = mpsc::channel::<LoopResult>();
    // ORB-SLAM's split: loop closing beside tracking, so that a keyframe's
    // loop search and graph optimization do not hold up the next frame.
    let loop_cfg = cfg.clone();
    std::thread::Builder::new()
        .name("loop-closing".into())
        .spawn(move || {
            let mut closer = match LoopCloser::new(loop_cfg) {
                Ok(c) => c,
                Err(e) => {
                    tracing::error!(error = %e, "cannot start loop closing");
                    return;
                }
            };
            for job in job_rx {
                if let Some(result) = closer.process(job) {
                    if loop_tx.send(result).is_err() {
                        return;
                    }
                }
            }
        })?;
    let thread = std::thread::Builder::new()
        .name("localization".into())
        .spawn(move || {
            let mut tracker = match Tracker::new(cfg) {
                Ok(t) => t,
                Err(e) => {
                    tracing::error!(error = %e, "cannot start the tracker");
                    return;
                }
            };
            let publish_moved = |tracker: &mut Tracker, result: LoopResult| {
                tracker.apply_loop(result);
                tx.send(LocalizerEvent::KeyframesMoved(tracker.keyframe_poses()))
                    .is_ok()
            };
            // One BA job at a time, for the newest keyframe when the last one
            // is done; its result is taken before the first frame after it
            // arrives, never waited for (tracking does not block on local BA)
            // except at the end.
            let mut ba_outstanding = false;
            let take_ba = |tracker: &mut Tracker, outstanding: &mut bool, wait: bool| {
                if !*outstanding {
                    return;
                }
                let result = if wait {
                    ba_done.recv().map_err(|_| TryRecvError::Disconnected)
                } else {
                    ba_done.try_recv()
                };
                match result {
                    Ok(result) => {
                        *outstanding = false;
                        if let Some(result) = result {
                            tracker.apply_ba(result);
                        }
                    }
                    Err(TryRecvError::Empty) => {}
                    Err(TryRecvError::Disconnected) => *outstanding = false,
                }
            };
            for LocalizerInput {
                frame,
                intrinsics,
                seed,
            } in rx
            {
                if let Some(pose) = seed {
                    if tracker.seed(&frame, &intrinsics, pose) {
                        tracing::info!(
                            stamp_ns = frame.rgb_stamp_ns,
                            "tracking continues the stored run's world frame"
                        );
                        for job in tracker.take_loop_jobs() {
                            let _ = job_tx.send(job);
                        }
                    }
                    continue;
                }
                let mut moved = false;
                while let Ok(result) = loop_rx.try_recv() {
                    if !publish_moved(&mut tracker, result) {
                        return;
                    }
                    moved = true;
                }
                take_ba(&mut tracker, &mut ba_outstanding, false);
                let mut out = tracker.track(&frame, &intrinsics);
                if tracker.wants_ba() && !ba_outstanding {
                    if let Some(job) = tracker.take_ba_job() {
                        ba_outstanding = ba_tx.send(job).is_ok();
                    }
                }
                for job in tracker.take_loop_jobs() {
                    let _ = job_tx.send(job);
                }
                out.loop_closed = moved;
                if tx.send(LocalizerEvent::Pose(out)).is_err() {
                    return;
                }
            }
            // The input ended: let local BA and loop closing finish what they have.
            take_ba(&mut tracker, &mut ba_outstanding, true);
            drop(ba_tx);
            for job in tracker.take_loop_jobs() {
                let _ = job_tx.send(job);
            }
            drop(job_tx);
            for result in loop_rx.iter() {
                if !publish_moved(&mut tracker, result) {
                    return;
                }
            }
            let _ = tx.send(LocalizerEvent::Finished {
                trajectory: tracker.trajectory(),
                keyframes: tracker.keyframe_poses(),
                lost: tracker.lost_frames().to_vec(),
                loops_closed: tracker.loops_closed(),
            });
        })?;
    Ok(Localizer {
        input,
        events,
        thread,
    })
}

/// ORB-SLAM's local mapping role: one window at a time, answered in order.
fn spawn_local_ba(
    jobs: mpsc::Receiver<BaJob>,
    done: mpsc::Sender<Option<BaResult>>,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("local-ba".into())
        .spawn(move || {
            for job in jobs {
                let started = std::time::Instant::now();
                let result = local_ba::solve(&job);
                tracing::debug!(
                    keyframes = job.keyframes.len(),
                    points = job.points.len(),
                    observations = job.observations.len(),
                    ms = started.elapsed().as_secs_f64() * 1e3,
                    solved = result.is_some(),
                    "local BA"
                );
                if done.send(result).is_err() {
                    return;
                }
            }
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_pose_per_frame_in_order_then_the_trajectory() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/fixtures/tum_fr1_rpy_5");
        let dump = semlink_rgbd::tum::TumDump::open(&dir).expect("fixture");
        let k = dump.intrinsics().expect("intrinsics").clone();
        let loc = spawn(TrackerConfig::default(), 2).expect("thread");
        let stamps: Vec<u64> = (0..dump.len())
            .map(|i| dump.load(i).expect("frame").rgb_stamp_ns)
            .collect();
        let feeder = std::thread::spawn(move || {
            for i in 0..dump.len() {
                let frame = dump.load(i).expect("frame");
                loc.input
                    .send(LocalizerInput {
                        frame,
                        intrinsics: k.clone(),
                        seed: None,
                    })
                    .expect("send");
            }
        });
        let mut poses = Vec::new();
        let mut finished = None;
        for ev in loc.events.iter() {
            match ev {
                LocalizerEvent::Pose(p) => poses.push(p),
                LocalizerEvent::KeyframesMoved(_) => {}
                LocalizerEvent::Finished { trajectory, .. } => finished = Some(trajectory),
            }
        }
        feeder.join().expect("feeder");
        let got: Vec<u64> = poses.iter().map(|p| p.stamp_ns).collect();
        assert_eq!(got, stamps);
        assert!(
            poses.iter().all(|p| p.world_from_camera.is_some()),
            "all tracked"
        );
        let trajectory = finished.expect("finished");
        assert_eq!(trajectory.len(), stamps.len());
        assert_eq!(
            trajectory[0].world_from_camera,
            nalgebra::Isometry3::identity()
        );
    }

    /// Poses of the localizer's events for `frames` of the fixture, the first one
    /// sent as a seed at `seed` when given.
    fn track(
        frames: std::ops::Range<usize>,
        seed: Option<nalgebra::Isometry3<f64>>,
    ) -> Vec<(u64, nalgebra::Isometry3<f64>)> {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/fixtures/tum_fr1_rpy_5");
        let dump = semlink_rgbd::tum::TumDump::open(&dir).expect("fixture");
        let k = dump.intrinsics().expect("intrinsics").clone();
        let loc = spawn(TrackerConfig::default(), 8).expect("thread");
        for (n, i) in frames.enumerate() {
            loc.input
                .send(LocalizerInput {
                    frame: dump.load(i).expect("frame"),
                    intrinsics: k.clone(),
                    seed: seed.filter(|_| n == 0),
                })
                .expect("send");
        }
        drop(loc.input);
        let mut poses = Vec::new();
        let mut trajectory = None;
        for ev in loc.events.iter() {
            match ev {
                LocalizerEvent::Pose(p) => {
                    poses.push((p.stamp_ns, p.world_from_camera.expect("tracked")))
                }
                LocalizerEvent::KeyframesMoved(_) => {}
                LocalizerEvent::Finished { trajectory: t, .. } => trajectory = Some(t),
            }
        }
        let trajectory = trajectory.expect("finished");
        assert_eq!(
            trajectory.len(),
            poses.len(),
            "the seed is not a frame of the trajectory"
        );
        poses
    }

    #[test]
    fn a_seeded_tracker_continues_the_seed_frames_world() {
        // Somewhere far from the identity: a resumed run's last pose.
        let seed = nalgebra::Isometry3::new(
            nalgebra::Vector3::new(1.2, -0.4, 2.0),
            nalgebra::Vector3::new(0.3, -0.5, 0.2),
        );
        let seeded = track(2..5, Some(seed));
        let fresh = track(2..5, None);
        // No event for the seed itself: frames 3 and 4 only.
        assert_eq!(seeded.len(), 2);
        assert_eq!(fresh.len(), 3);
        for ((stamp, pose), (fresh_stamp, fresh_pose)) in seeded.iter().zip(&fresh[1..]) {
            assert_eq!(stamp, fresh_stamp);
            // Fresh poses are relative to the seed frame (its world is frame 2).
            let d = pose.inverse() * (seed * fresh_pose);
            assert!(
                d.translation.vector.norm() < 0.01 && d.rotation.angle().to_degrees() < 0.5,
                "{stamp}: {:.4} m, {:.3} deg",
                d.translation.vector.norm(),
                d.rotation.angle().to_degrees()
            );
        }
    }
}
