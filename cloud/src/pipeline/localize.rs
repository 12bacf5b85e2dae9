//! The tracker as ORB-SLAM runs tracking, a task on the shared tracking pool
//! ([`super::stage_pool`]): aligned frames come in over a bounded channel (the
//! decoder waits when tracking falls behind, so no frame is skipped unseen), poses
//! go out over another, and after a loop closure the moved keyframe poses go out
//! too, for the mapper. Local BA (ORB-SLAM's local mapping) and loop closing are
//! tasks of their own on the background pool, below tracking's priority, so that
//! neither holds up the next frame.

use tokio::sync::mpsc::{self, error::TryRecvError, Receiver, Sender, UnboundedReceiver};
use tokio::task::JoinHandle;

use semlink_proto::Intrinsics;
use semlink_rgbd::RgbdFrame;

use super::stage_pool;
use crate::localize::tracker::{
    local_ba, BaJob, BaResult, LoopCloser, LoopInput, LoopResult, LostFrame, Seed, TrackOutput,
    Tracker, TrackerConfig,
};
use crate::localize::trajectory::StampedPose;

pub struct LocalizerInput {
    pub frame: RgbdFrame,
    pub intrinsics: Intrinsics,
    /// A frame tracked before, at this pose (a run resumed from disk): the tracker
    /// starts its world frame there if it has not started yet ([`Tracker::seed`]).
    /// No event answers it: its pose is on disk already.
    pub seed: Option<Seed>,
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
        /// Map points at the end.
        map_points: usize,
    },
}

pub struct Localizer {
    pub input: Sender<LocalizerInput>,
    pub events: Receiver<LocalizerEvent>,
    pub task: JoinHandle<()>,
}

/// Starts localization on the tracking pool; it ends when `input` is dropped.
pub fn spawn(cfg: TrackerConfig, capacity: usize) -> Localizer {
    let (input, rx) = mpsc::channel::<LocalizerInput>(capacity.max(1));
    let (tx, events) = mpsc::channel::<LocalizerEvent>(capacity.max(1));
    let (job_tx, job_rx) = mpsc::unbounded_channel::<LoopInput>();
    let (loop_tx, loop_rx) = mpsc::unbounded_channel::<LoopResult>();
    let pool = stage_pool::tracking();
    // Local BA and loop closing on the background pool: its threads are below
    // tracking's priority, so that where they share a core with tracking the
    // kernel preempts them for the next frame. On the tracking pool a keyframe's
    // loop search held its thread, and on one core held the next frame with it
    // (p95 75 ms on fr1/rpy, 32 ms without loop closing).
    let behind = stage_pool::background();
    let ba = cfg.local_ba.then(|| {
        let (ba_tx, ba_rx) = mpsc::unbounded_channel::<BaJob>();
        let (done_tx, done) = mpsc::unbounded_channel::<Option<BaResult>>();
        behind.spawn(local_ba_task(ba_rx, done_tx));
        LocalBa {
            jobs: Some(ba_tx),
            done,
            outstanding: false,
        }
    });
    behind.spawn(loop_closing_task(cfg.clone(), job_rx, loop_tx));
    let task = pool.spawn(tracking_task(
        cfg,
        rx,
        tx,
        LoopClosing {
            jobs: Some(job_tx),
            results: loop_rx,
        },
        ba,
    ));
    Localizer {
        input,
        events,
        task,
    }
}

/// The loop-closing task's ends, seen from tracking.
struct LoopClosing {
    jobs: Option<mpsc::UnboundedSender<LoopInput>>,
    results: UnboundedReceiver<LoopResult>,
}

impl LoopClosing {
    fn send(&self, tracker: &mut Tracker) {
        for job in tracker.take_loop_jobs() {
            if let Some(jobs) = &self.jobs {
                let _ = jobs.send(job);
            }
        }
    }
}

/// One BA job at a time, for the newest keyframe when the last one is done; its
/// result is taken before the first frame after it arrives, never waited for
/// (tracking does not block on local BA) except at the end.
struct LocalBa {
    jobs: Option<mpsc::UnboundedSender<BaJob>>,
    done: UnboundedReceiver<Option<BaResult>>,
    outstanding: bool,
}

impl LocalBa {
    fn offer(&mut self, tracker: &mut Tracker) {
        if !tracker.wants_ba() || self.outstanding {
            return;
        }
        if let (Some(jobs), Some(job)) = (&self.jobs, tracker.take_ba_job()) {
            self.outstanding = jobs.send(job).is_ok();
        }
    }

    fn take(&mut self, tracker: &mut Tracker) {
        if !self.outstanding {
            return;
        }
        match self.done.try_recv() {
            Ok(result) => self.apply(tracker, result),
            Err(TryRecvError::Empty) => {}
            Err(TryRecvError::Disconnected) => self.outstanding = false,
        }
    }

    async fn finish(&mut self, tracker: &mut Tracker) {
        if self.outstanding {
            match self.done.recv().await {
                Some(result) => self.apply(tracker, result),
                None => self.outstanding = false,
            }
        }
        self.jobs = None;
    }

    fn apply(&mut self, tracker: &mut Tracker, result: Option<BaResult>) {
        self.outstanding = false;
        if let Some(result) = result {
            tracker.apply_ba(result);
        }
    }
}

async fn tracking_task(
    cfg: TrackerConfig,
    mut rx: Receiver<LocalizerInput>,
    tx: Sender<LocalizerEvent>,
    mut loops: LoopClosing,
    mut ba: Option<LocalBa>,
) {
    let mut tracker = match Tracker::new(cfg) {
        Ok(t) => t,
        Err(e) => {
            tracing::error!(error = %e, "cannot start the tracker");
            return;
        }
    };
    let moved_event = |tracker: &mut Tracker, result: LoopResult| {
        tracker.apply_loop(result);
        LocalizerEvent::KeyframesMoved(tracker.keyframe_poses())
    };
    while let Some(LocalizerInput {
        frame,
        intrinsics,
        seed,
    }) = rx.recv().await
    {
        if let Some(seed) = seed {
            if tracker.seed(&frame, &intrinsics, seed) {
                tracing::info!(
                    stamp_ns = frame.rgb_stamp_ns,
                    "tracking continues the stored run's world frame"
                );
                loops.send(&mut tracker);
            }
            continue;
        }
        let mut moved = false;
        while let Ok(result) = loops.results.try_recv() {
            if tx.send(moved_event(&mut tracker, result)).await.is_err() {
                return;
            }
            moved = true;
        }
        if let Some(ba) = &mut ba {
            ba.take(&mut tracker);
        }
        let mut out = tracker.track(&frame, &intrinsics);
        if let Some(ba) = &mut ba {
            ba.offer(&mut tracker);
        }
        loops.send(&mut tracker);
        out.loop_closed = moved;
        if tx.send(LocalizerEvent::Pose(out)).await.is_err() {
            return;
        }
    }
    // The input ended: let local BA and loop closing finish what they have.
    if let Some(ba) = &mut ba {
        ba.finish(&mut tracker).await;
    }
    loops.send(&mut tracker);
    loops.jobs = None;
    while let Some(result) = loops.results.recv().await {
        if tx.send(moved_event(&mut tracker, result)).await.is_err() {
            return;
        }
    }
    let _ = tx
        .send(LocalizerEvent::Finished {
            trajectory: tracker.trajectory(),
            keyframes: tracker.keyframe_poses(),
            lost: tracker.lost_frames().to_vec(),
            loops_closed: tracker.loops_closed(),
            map_points: tracker.map_point_count(),
        })
        .await;
}

/// ORB-SLAM's split: loop closing beside tracking, so that a keyframe's loop search
/// and graph optimization do not hold up the next frame.
async fn loop_closing_task(
    cfg: TrackerConfig,
    mut jobs: UnboundedReceiver<LoopInput>,
    results: mpsc::UnboundedSender<LoopResult>,
) {
    let mut closer = LoopCloser::new(cfg);
    while let Some(job) = jobs.recv().await {
        if let Some(result) = closer.process(job) {
            if results.send(result).is_err() {
                return;
            }
        }
    }
}

/// ORB-SLAM's local mapping role: one window at a time, answered in order.
async fn local_ba_task(
    mut jobs: UnboundedReceiver<BaJob>,
    done: mpsc::UnboundedSender<Option<BaResult>>,
) {
    while let Some(job) = jobs.recv().await {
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
        let loc = spawn(TrackerConfig::default(), 2);
        let stamps: Vec<u64> = (0..dump.len())
            .map(|i| dump.load(i).expect("frame").rgb_stamp_ns)
            .collect();
        let (input, mut events) = (loc.input, loc.events);
        let feeder = std::thread::spawn(move || {
            for i in 0..dump.len() {
                let frame = dump.load(i).expect("frame");
                input
                    .blocking_send(LocalizerInput {
                        frame,
                        intrinsics: k.clone(),
                        seed: None,
                    })
                    .expect("send");
            }
        });
        let mut poses = Vec::new();
        let mut finished = None;
        while let Some(ev) = events.blocking_recv() {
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
        let mut loc = spawn(TrackerConfig::default(), 8);
        for (n, i) in frames.enumerate() {
            loc.input
                .blocking_send(LocalizerInput {
                    frame: dump.load(i).expect("frame"),
                    intrinsics: k.clone(),
                    seed: seed.filter(|_| n == 0).map(|world_from_camera| Seed {
                        world_from_camera,
                        previous: None,
                    }),
                })
                .expect("send");
        }
        drop(loc.input);
        let mut poses = Vec::new();
        let mut trajectory = None;
        while let Some(ev) = loc.events.blocking_recv() {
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
