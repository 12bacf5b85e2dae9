//! The cloud's run pipelines: one worker per edge run (robot id + run id), fed by
//! the ingest streams through a bounded channel. A worker is a plain sequence
//! of stages — dedup → [`FrameDecoder`] → [`FrameAligner`] → [`DumpRecorder`] —
//! and answers each frame with an ack; with localization on, each aligned
//! frame also goes to the run's localization stage (bounded: a slow tracker
//! slows the acks rather than skip frames), whose poses land in the run's
//! `trajectory.txt`; with mapping on, to segmentation and the run's live map too
//! ([`live_map`]). Each run has a [`RunView`] the HTTP API reads. Shutdown: the
//! worker ends when every sender is dropped, flushing the aligner. Workers and
//! stages are tasks on the pools every run shares ([`stage_pool`]): the number of
//! threads does not grow with the runs.

pub mod error_plot;
pub mod live_map;
pub mod localize;
pub mod map_eval;
pub mod map_feed;
pub mod mapping;
pub mod offline;
pub mod offline_map;
pub mod priority;
pub mod registration;
pub mod replay;
pub mod run_view;
pub mod skip_queue;
pub mod stage_pool;
pub mod stages;
pub mod trajectory_writer;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use semlink_proto::pb;
use tokio::sync::mpsc;

use crate::align::FrameAligner;
use crate::decode::{FrameDecoder, SessionFormat};
use crate::limits::{max_frame_bytes, Limits};
use crate::localize::tracker::Seed;
use crate::metrics::Metrics;
use crate::record::DumpRecorder;
use crate::segment::SegmentationPool;
use crate::session::SessionStats;
use crate::{CloudError, CloudResult};
use live_map::MapSettings;
use run_view::RunView;
use stages::StageInput;

/// Finished runs whose view (and live map) stays in memory for the API; older ones
/// are forgotten (their files stay on disk).
pub const FINISHED_RUNS_KEPT: usize = 16;

/// A resumed run's newest tracked frames tried, newest first, to continue its world
/// frame from (one with too little texture for a keyframe is passed over).
const SEED_CANDIDATES: usize = 5;

pub struct Job {
    pub frame: pb::Frame,
    pub format: Arc<SessionFormat>,
    pub stats: Arc<SessionStats>,
    pub reply: mpsc::Sender<pb::FrameAck>,
}

#[derive(Clone)]
pub struct RunHandle {
    pub jobs: mpsc::Sender<Job>,
    /// Highest sequence this run's worker has accepted.
    pub last_sequence: Arc<AtomicU64>,
    pub dump_dir: PathBuf,
}

pub struct Pipelines {
    out: PathBuf,
    max_diff_ns: u64,
    metrics: Arc<Metrics>,
    localize: bool,
    map: Option<(MapSettings, Arc<SegmentationPool>)>,
    limits: Limits,
    runs: Mutex<HashMap<(String, u64), RunEntry>>,
    /// Every run's view, live and recently finished, in start order.
    views: Mutex<Vec<Arc<RunView>>>,
}

/// A run's worker, how many sessions feed it, and since when none has.
struct RunEntry {
    handle: RunHandle,
    sessions: usize,
    idle_since: Option<Instant>,
}

impl Pipelines {
    pub fn new(out: PathBuf, max_diff_ns: u64, metrics: Arc<Metrics>, localize: bool) -> Self {
        Self {
            out,
            max_diff_ns,
            metrics,
            localize,
            map: None,
            limits: Limits::default(),
            runs: Mutex::new(HashMap::new()),
            views: Mutex::new(Vec::new()),
        }
    }

    /// Every run also segmented and fused into a live map (implies localization), by
    /// the segmentation threads they share. They load the model here, so that `serve`
    /// fails at start, not at the first robot's first frame.
    pub fn with_map(mut self, map: Option<MapSettings>) -> CloudResult<Self> {
        self.localize |= map.is_some();
        self.map = match map {
            Some(settings) => {
                let pool = SegmentationPool::start(&settings.segmenter, settings.seg_threads)
                    .map_err(|e| {
                        CloudError::Internal(format!(
                            "--map: cannot load the segmentation model: {e}"
                        ))
                    })?;
                Some((settings, Arc::new(pool)))
            }
            None => None,
        };
        Ok(self)
    }

    /// At most this many runs (in all, per robot) have a worker at once.
    pub fn with_limits(mut self, limits: Limits) -> Self {
        self.limits = limits;
        self
    }

    /// The views of live and recently finished runs, in start order.
    pub fn views(&self) -> Vec<Arc<RunView>> {
        self.views.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    pub fn view(&self, robot_id: &str, run_id: u64) -> Option<Arc<RunView>> {
        self.views()
            .into_iter()
            .rev()
            .find(|v| v.robot_id == robot_id && v.run_id == run_id)
    }

    /// Frames waiting per stage over the live runs, into `/metrics`.
    pub fn update_queue_metrics(&self) {
        let (mut tracking, mut segmentation) = (0, 0);
        for v in self.views().iter().filter(|v| !v.is_finished()) {
            let q = v.queue_depths();
            tracking += q.tracking;
            segmentation += q.segmentation;
        }
        self.metrics.stage_queue("tracking", tracking);
        self.metrics.stage_queue("segmentation", segmentation);
    }

    fn remember(&self, view: &Arc<RunView>) {
        let mut views = self.views.lock().unwrap_or_else(|e| e.into_inner());
        views.push(Arc::clone(view));
        let finished = views.iter().filter(|v| v.is_finished()).count();
        let mut forget = finished.saturating_sub(FINISHED_RUNS_KEPT);
        views.retain(|v| {
            let drop = forget > 0 && v.is_finished();
            forget -= usize::from(drop);
            !drop
        });
    }

    /// The worker of this edge run, started on first use; a reconnecting
    /// edge finds the same worker and its dedup state. Pair with [`Self::detach`].
    pub fn run(&self, robot_id: &str, run_id: u64) -> CloudResult<RunHandle> {
        let mut runs = self.runs.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(entry) = runs.get_mut(&(robot_id.to_string(), run_id)) {
            if !entry.handle.jobs.is_closed() {
                entry.sessions += 1;
                entry.idle_since = None;
                return Ok(entry.handle.clone());
            }
        }
        runs.retain(|_, e| !e.handle.jobs.is_closed());
        let of_robot = runs.keys().filter(|(r, _)| r == robot_id).count();
        if runs.len() >= self.limits.max_runs {
            return Err(CloudError::ResourceExhausted(format!(
                "{} runs are open, the limit (--max-runs) is {}",
                runs.len(),
                self.limits.max_runs
            )));
        }
        if of_robot >= self.limits.max_runs_per_robot {
            return Err(CloudError::ResourceExhausted(format!(
                "robot `{robot_id}` has {of_robot} runs open, the limit (--max-runs-per-robot) is {}",
                self.limits.max_runs_per_robot
            )));
        }
        let (tx, rx) = mpsc::channel(16);
        let recorder = DumpRecorder::new(&self.out, robot_id, run_id);
        // A run already on disk continues where its last stored frame left off.
        let held = recorder.held_sequence()?;
        if held > 0 {
            tracing::info!(robot = %robot_id, run = run_id, last_sequence = held, "resuming a run from disk");
        }
        let last_sequence = Arc::new(AtomicU64::new(held));
        let handle = RunHandle {
            jobs: tx,
            last_sequence: Arc::clone(&last_sequence),
            dump_dir: recorder.dir().to_path_buf(),
        };
        let (live, segmentation) = match &self.map {
            Some((settings, pool)) => {
                let live = live_map::live_map(settings, pool.classes(), recorder.dir())?;
                (Some(live), Some((settings, Arc::clone(pool))))
            }
            None => (None, None),
        };
        let view = Arc::new(RunView::new(
            (robot_id, run_id),
            handle.dump_dir.clone(),
            (self.localize, live),
            Arc::clone(&self.metrics),
        ));
        let live = if self.localize {
            Some(live_map::spawn(Arc::clone(&view), segmentation)?)
        } else {
            None
        };
        self.remember(&view);
        let worker = RunWorker {
            decoder: None,
            aligner: FrameAligner::new(self.max_diff_ns),
            recorder,
            live,
            view,
            last_sequence,
            retry_from: None,
            metrics: Arc::clone(&self.metrics),
        };
        stage_pool::tracking().spawn(worker.run(rx));
        runs.insert(
            (robot_id.to_string(), run_id),
            RunEntry {
                handle: handle.clone(),
                sessions: 1,
                idle_since: None,
            },
        );
        Ok(handle)
    }

    /// A session of this run ended.
    pub fn detach(&self, robot_id: &str, run_id: u64) {
        let mut runs = self.runs.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(entry) = runs.get_mut(&(robot_id.to_string(), run_id)) {
            entry.sessions = entry.sessions.saturating_sub(1);
            if entry.sessions == 0 {
                entry.idle_since = Some(Instant::now());
            }
        }
    }

    /// Ends the workers of runs no session has fed for `idle`: their senders
    /// drop, the worker flushes and stops, and its localization stage writes
    /// the run's final trajectory. An edge reconnecting later starts afresh.
    pub fn reap(&self, idle: Duration) -> usize {
        let mut runs = self.runs.lock().unwrap_or_else(|e| e.into_inner());
        let before = runs.len();
        runs.retain(|(robot, run), entry| {
            let keep = entry.idle_since.is_none_or(|t| t.elapsed() < idle);
            if !keep {
                tracing::info!(%robot, run, "run idle: ending its worker");
            }
            keep
        });
        before - runs.len()
    }
}

struct RunWorker {
    decoder: Option<(Arc<SessionFormat>, FrameDecoder)>,
    aligner: FrameAligner,
    recorder: DumpRecorder,
    live: Option<StageInput>,
    view: Arc<RunView>,
    last_sequence: Arc<AtomicU64>,
    /// The lowest sequence answered RETRY and not stored since, and the session
    /// it was sent in. Later frames of that session (in flight before the edge
    /// heard) are answered RETRY too, so that nothing above a gap is stored and
    /// `last_sequence` keeps meaning "all up to here is held". The edge re-sends
    /// lowest first, so a later session that starts above it no longer has the
    /// frame (its live queue dropped it): the gap is then accepted.
    retry_from: Option<(u64, Arc<SessionStats>)>,
    metrics: Arc<Metrics>,
}

impl RunWorker {
    async fn run(mut self, mut jobs: mpsc::Receiver<Job>) {
        self.track_stored_frames().await;
        while let Some(job) = jobs.recv().await {
            let ack = self.process(&job).await;
            // A closed reply channel means the session ended; its edge will re-send.
            let _ = job.reply.send(ack).await;
        }
        let n = self.aligner.flush();
        self.metrics.unpaired.inc_by(n);
        // Closing the inputs ends localization, then segmentation and mapping.
        drop(self.live.take());
        self.view.finish();
    }

    /// A run resumed from disk. Tracking continues the run's world frame: it is
    /// seeded with the newest stored frame the trajectory holds, at its stored pose
    /// (so the trajectory and a reloaded map line up with what comes next). Then the
    /// stored frames after it that the trajectory does not hold yet (acknowledged,
    /// then the cloud stopped before tracking them) are tracked, in order, before any
    /// new frame.
    async fn track_stored_frames(&mut self) {
        let Some(live) = &self.live else { return };
        let dir = self.recorder.dir();
        if !dir.join("rgb.txt").is_file() {
            return;
        }
        let dump = match semlink_rgbd::tum::TumDump::open(dir) {
            Ok(d) => d,
            Err(e) => {
                tracing::warn!(dir = %dir.display(), error = %e, "stored frames unreadable: not tracked again");
                return;
            }
        };
        let Some(intrinsics) = dump.intrinsics().cloned() else {
            return;
        };
        let (_, earlier) = self.view.poses_since(0);
        let stamps = dump.associated_stamps();
        let index: std::collections::HashMap<u64, usize> = stamps
            .iter()
            .enumerate()
            .map(|(i, (rgb, _))| (*rgb, i))
            .collect();
        // Newest first: the tracker starts at the first that makes a keyframe and
        // ignores the rest.
        // Each with the pose before it: the camera's rate then, for a
        // rolling shutter's compensation of the seed frame.
        let seeds = earlier
            .iter()
            .enumerate()
            .rev()
            .filter_map(|(j, p)| {
                index.get(&p.stamp_ns).map(|&i| {
                    let seed = Seed {
                        world_from_camera: p.world_from_camera,
                        previous: j.checked_sub(1).map(|j| earlier[j]),
                    };
                    (i, seed)
                })
            })
            .take(SEED_CANDIDATES);
        for (i, seed) in seeds {
            let Ok(frame) = dump.load(i) else { continue };
            if live.seed_async(frame, &intrinsics, seed).await.is_err() {
                return;
            }
        }
        // Frames up to the newest tracked one were tracked (or lost) before.
        let tracked_until = earlier.last().map(|p| p.stamp_ns);
        let mut n = 0;
        for (i, (rgb, _)) in stamps.iter().enumerate() {
            if tracked_until.is_some_and(|t| *rgb <= t) {
                continue;
            }
            let Ok(frame) = dump.load(i) else { continue };
            if live.track_only_async(frame, &intrinsics).await.is_err() {
                return;
            }
            self.view.counts.received.fetch_add(1, Ordering::Relaxed);
            n += 1;
        }
        if n > 0 {
            tracing::info!(dir = %dir.display(), frames = n, "stored frames not yet tracked: tracking them first");
        }
    }

    async fn process(&mut self, job: &Job) -> pb::FrameAck {
        let received = Instant::now();
        let sequence = job.frame.header.as_ref().map_or(0, |h| h.sequence);
        let mut ack = pb::FrameAck {
            sequence,
            status: pb::AckStatus::Ok as i32,
            detail: String::new(),
            decode_us: 0,
            keyframe_request: false,
        };
        // Bounded by the session's frame size: a message no codec could produce for
        // it is refused before it reaches a decoder.
        let bytes = prost::Message::encoded_len(&job.frame) as u64;
        let max = max_frame_bytes(job.format.width, job.format.height);
        if bytes > max {
            let (w, h) = (job.format.width, job.format.height);
            let why =
                format!("frame of {bytes} bytes: a {w}x{h} session's frames are at most {max}");
            return self.rejected(job, ack, why);
        }
        // Sequences start at 1: without this a frame with no header (or 0) would
        // read as a duplicate and be acknowledged, i.e. dropped silently.
        let malformed = match &job.frame.header {
            None => Some("frame has no header"),
            Some(_) if sequence == 0 => Some("frame sequence 0 (sequences start at 1)"),
            Some(_) => None,
        };
        if let Some(why) = malformed {
            return self.rejected(job, ack, why.into());
        }
        if sequence <= self.last_sequence.load(Ordering::Relaxed) {
            ack.status = pb::AckStatus::Duplicate as i32;
            job.stats.frames_duplicate.fetch_add(1, Ordering::Relaxed);
            self.metrics.frame("duplicate");
            return ack;
        }
        if let Some((first, session)) = &self.retry_from {
            if sequence > *first {
                if Arc::ptr_eq(session, &job.stats) {
                    let why = format!("frame {first} is not stored yet: send it first");
                    return self.retry(ack, why);
                }
                tracing::warn!(
                    missing = *first,
                    sequence,
                    "the edge did not send the frame again: accepting the gap"
                );
                self.retry_from = None;
            }
        }
        let result = self.decode_align_record(job, received).await;
        if let Some((_, decoder)) = &mut self.decoder {
            ack.keyframe_request = decoder.take_keyframe_request();
        }
        match result {
            Ok(decode_us) => {
                ack.decode_us = decode_us;
                self.view.counts.received.fetch_add(1, Ordering::Relaxed);
                if job.frame.header.as_ref().is_some_and(|h| h.late) {
                    self.view.counts.late.fetch_add(1, Ordering::Relaxed);
                }
                self.retry_from = None;
                self.last_sequence.store(sequence, Ordering::Relaxed);
                job.stats.frames_ok.fetch_add(1, Ordering::Relaxed);
                self.metrics.frame("ok");
            }
            Err(e) if e.is_retryable() => {
                tracing::error!(sequence, error = %e, "could not hold frame: asking the edge to re-send it");
                let first = self
                    .retry_from
                    .as_ref()
                    .map_or(sequence, |(f, _)| (*f).min(sequence));
                self.retry_from = Some((first, Arc::clone(&job.stats)));
                return self.retry(ack, e.to_string());
            }
            Err(e) => return self.rejected(job, ack, e.to_string()),
        }
        ack
    }

    /// Final: the frame is malformed; sending it again gives the same answer.
    fn rejected(&self, job: &Job, mut ack: pb::FrameAck, why: String) -> pb::FrameAck {
        tracing::warn!(sequence = ack.sequence, %why, "rejecting frame");
        ack.status = pb::AckStatus::Rejected as i32;
        ack.detail = why;
        job.stats.frames_rejected.fetch_add(1, Ordering::Relaxed);
        self.metrics.frame("rejected");
        ack
    }

    /// Not stored now: the edge keeps the frame and sends it again.
    fn retry(&self, mut ack: pb::FrameAck, why: String) -> pb::FrameAck {
        ack.status = pb::AckStatus::Retry as i32;
        ack.detail = why;
        self.metrics.frame("retry");
        ack
    }

    async fn decode_align_record(&mut self, job: &Job, received: Instant) -> CloudResult<u32> {
        let decoder = match &mut self.decoder {
            // A reconnecting edge's next session keeps the run's decoder, and
            // with it an H.264 stream's reference chain.
            Some((format, decoder)) if format.same_as(&job.format) => decoder,
            slot => {
                &mut slot
                    .insert((
                        Arc::clone(&job.format),
                        FrameDecoder::new((*job.format).clone())?,
                    ))
                    .1
            }
        };
        let decoded = decoder.process(&job.frame)?;
        let sequence = job.frame.header.as_ref().map_or(0, |h| h.sequence);
        self.metrics
            .decode_seconds
            .observe(f64::from(decoded.decode_us) * 1e-6);
        self.metrics.add_bytes("color", decoded.color_bytes as u64);
        self.metrics.add_bytes("depth", decoded.depth_bytes as u64);
        job.stats
            .color_bytes
            .fetch_add(decoded.color_bytes as u64, Ordering::Relaxed);
        job.stats
            .depth_bytes
            .fetch_add(decoded.depth_bytes as u64, Ordering::Relaxed);
        let before = job
            .stats
            .edge_dropped_total
            .swap(decoded.edge_dropped_total, Ordering::Relaxed);
        self.metrics
            .edge_dropped
            .inc_by(decoded.edge_dropped_total.saturating_sub(before));
        let unpaired_before = self.aligner.unpaired();
        for pair in self.aligner.process(decoded.rgb, decoded.depth) {
            self.recorder.process(&pair, &decoded.intrinsics)?;
            if let Some(live) = &self.live {
                if live
                    .feed_async(pair, &decoded.intrinsics, received)
                    .await
                    .is_err()
                {
                    tracing::error!(
                        "the localization stage has ended; frames are no longer tracked"
                    );
                    self.live = None;
                }
            }
        }
        self.metrics
            .unpaired
            .inc_by(self.aligner.unpaired() - unpaired_before);
        // Last: only a sequence whose frames are on disk is marked held.
        self.recorder.commit(sequence)?;
        Ok(decoded.decode_us)
    }
}
