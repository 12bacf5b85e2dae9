//! The stages a run's frames go through once decoded and aligned, composed in this one
//! place for every feed: `serve` (the run's worker feeds it after dedup → decode → align
//! → record), `track` and `map` (a dump through a colour codec feeds it).
//!
//! - **Localization** (with loop closing and local BA as tasks of their own) sees
//!   every frame: [`StageInput::feed`] waits when it is behind.
//! - With a map, **segmentation** takes frames from a [`SkipQueue`]: the newest
//!   keyframe waiting first, then the newest frame (`SkipPolicy::KeyframesFirst`), or
//!   every frame, the feeder waiting (`SkipPolicy::EveryFrame`); on a thread of the
//!   run's own (offline), or on the live service's threads every run shares
//!   ([`Segmentation::Pool`]).
//! - **Mapping** fuses each labelled scan at its pose and follows loop closures.
//! - A **poses** task hands the localizer's events to the feeder's [`PoseSink`] (a
//!   report, the live view, the trajectory file), tells the skip queue which frames are
//!   keyframes, and forwards the events to mapping over an unbounded channel, so that a
//!   slow map never holds up tracking.
//!
//! Localization, poses and mapping are tasks on the pools every run shares
//! ([`super::stage_pool`]), not threads of the run's own.

use std::sync::Arc;
use std::time::Instant;

use tokio::sync::mpsc::{self, Sender};
use tokio::task::JoinHandle;

use semlink_nn::segment::Segmenter;
use semlink_proto::Intrinsics;
use semlink_rgbd::RgbdFrame;

use super::localize::{self, LocalizerEvent, LocalizerInput};
use super::mapping::{run_mapping, MapObserver, MappingRun, PoseSource, SharedMapper};
use super::skip_queue::SkipQueue;
use super::stage_pool;
use crate::localize::tracker::Seed;
use crate::localize::trajectory::StampedPose;
use crate::localize::TrackerConfig;
use crate::segment::{spawn_segmentation_from, SegmentInput, SegmentationPool};
use crate::{CloudError, CloudResult};

/// What segmentation does when it is behind (`serve --map-policy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum SkipPolicy {
    /// Segmentation takes the newest keyframe waiting, else the newest frame; the
    /// frames passed over are skipped (counted): the map stays current, keyframes are
    /// kept over other frames, and nothing upstream waits. For a live view.
    #[default]
    #[value(name = "newest", alias = "keyframes-first")]
    KeyframesFirst,
    /// Every frame is segmented and fused: the feeder (for the live service, the run's
    /// worker and so the acks) waits for segmentation. For a complete map of a
    /// recorded or slow stream.
    EveryFrame,
}

/// Where poses come from.
pub enum Poses {
    /// The tracker, with these settings; `queue`: frames it may hold before the feeder waits.
    Tracked {
        tracker: TrackerConfig,
        queue: usize,
    },
    /// Given by stamp (ground truth): nothing is tracked.
    Given(Vec<StampedPose>),
}

/// Who segments a run's frames.
pub enum Segmentation {
    /// A thread of the run's own, with this segmenter (an offline command: one run).
    Own(Box<dyn Segmenter>),
    /// The live service's threads, shared by every run.
    Pool(Arc<SegmentationPool>),
}

/// Segmentation and mapping, when the run builds a map.
pub struct MapStage {
    pub segmentation: Segmentation,
    pub mapper: SharedMapper,
    pub queue: Arc<SkipQueue<SegmentInput>>,
    pub policy: SkipPolicy,
    pub max_depth_m: f64,
    pub resolution_m: f64,
    /// Sees the map after each frame (the live feed) and at the end (the map files).
    pub observer: Box<dyn MapObserver>,
    /// Frames segmentation passed over, as they are.
    pub on_skip: Box<dyn Fn(usize) + Send + Sync>,
    /// Below tracking's priority (the live service, where robots share the cores).
    pub background: bool,
    /// Keep every frame's record for the caller (offline: a dump is finite).
    pub keep_frames: bool,
}

/// Sees every event of the localizer, on the poses task, in order.
pub trait PoseSink: Send + 'static {
    fn event(&mut self, event: &LocalizerEvent);
}

/// A feeder that needs no poses (the offline map reads its trajectory from mapping).
pub struct NoPoses;
impl PoseSink for NoPoses {
    fn event(&mut self, _event: &LocalizerEvent) {}
}

/// The localization task has ended: nothing more is tracked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StagesEnded;

/// The feeder's end. Dropping it ends the stages, localization first.
pub struct StageInput {
    localizer: Option<Sender<LocalizerInput>>,
    segmentation: Option<SegmentationFeed>,
}

/// Where [`StageInput::feed`] puts frames for segmentation, and by which policy.
struct SegmentationFeed {
    queue: Arc<SkipQueue<SegmentInput>>,
    policy: SkipPolicy,
    on_skip: Arc<dyn Fn(usize) + Send + Sync>,
}

/// A frame segmentation takes only once nothing waits (`SkipPolicy::EveryFrame`).
struct WaitingPut<'a> {
    queue: &'a SkipQueue<SegmentInput>,
    stamp_ns: u64,
    input: SegmentInput,
}

/// A stage task (the run's worker) feeds with the `_async` calls; a feeder outside
/// the stage pools (an offline command's thread) with [`StageInput::feed`].
impl StageInput {
    /// [`Self::feed_async`] from a thread outside the stage pools (it waits there).
    pub fn feed(
        &self,
        frame: RgbdFrame,
        intrinsics: &Intrinsics,
        received: Instant,
    ) -> Result<(), StagesEnded> {
        stage_pool::tracking().block_on(self.feed_async(frame, intrinsics, received))
    }

    /// One aligned frame, received (decoded) at `received`, to every stage.
    pub async fn feed_async(
        &self,
        frame: RgbdFrame,
        intrinsics: &Intrinsics,
        received: Instant,
    ) -> Result<(), StagesEnded> {
        if let Some(w) = self.offer_segmentation(&frame, intrinsics, received) {
            w.queue.put_when_empty(w.stamp_ns, w.input).await;
        }
        self.track_only_async(frame, intrinsics).await
    }

    /// Puts the frame in segmentation's queue by the policy; what is left to wait for.
    fn offer_segmentation(
        &self,
        frame: &RgbdFrame,
        intrinsics: &Intrinsics,
        received: Instant,
    ) -> Option<WaitingPut<'_>> {
        let seg = self.segmentation.as_ref()?;
        let stamp_ns = frame.rgb_stamp_ns;
        let input = SegmentInput {
            frame: Arc::new(frame.clone()),
            intrinsics: intrinsics.clone(),
            received,
        };
        match seg.policy {
            SkipPolicy::KeyframesFirst => {
                let skipped = seg.queue.put(stamp_ns, input);
                if skipped > 0 {
                    (seg.on_skip)(skipped);
                }
                None
            }
            SkipPolicy::EveryFrame => Some(WaitingPut {
                queue: &seg.queue,
                stamp_ns,
                input,
            }),
        }
    }

    /// A frame for localization alone (one stored earlier, whose map is not rebuilt).
    pub async fn track_only_async(
        &self,
        frame: RgbdFrame,
        intrinsics: &Intrinsics,
    ) -> Result<(), StagesEnded> {
        self.to_localizer(localizer_input(frame, intrinsics, None))
            .await
    }

    /// A frame tracked before, at the seed's pose (a run resumed from disk): where
    /// tracking continues that run's world frame, if it has not started yet. From a
    /// stage task (the run's worker).
    pub async fn seed_async(
        &self,
        frame: RgbdFrame,
        intrinsics: &Intrinsics,
        seed: Seed,
    ) -> Result<(), StagesEnded> {
        self.to_localizer(localizer_input(frame, intrinsics, Some(seed)))
            .await
    }

    async fn to_localizer(&self, input: LocalizerInput) -> Result<(), StagesEnded> {
        match &self.localizer {
            Some(tx) => tx.send(input).await.map_err(|_| StagesEnded),
            None => Ok(()),
        }
    }
}

fn localizer_input(
    frame: RgbdFrame,
    intrinsics: &Intrinsics,
    seed: Option<Seed>,
) -> LocalizerInput {
    LocalizerInput {
        frame,
        intrinsics: intrinsics.clone(),
        seed,
    }
}

/// Closing the queue ends segmentation, and with it mapping, once what waits is done.
impl Drop for StageInput {
    fn drop(&mut self) {
        if let Some(seg) = &self.segmentation {
            seg.queue.close();
        }
    }
}

/// The running stages; [`Self::join`] waits for them after the input is dropped.
pub struct Stages<S> {
    localization: Option<JoinHandle<()>>,
    poses: PosesTask<S>,
    segmentation: Option<std::thread::JoinHandle<()>>,
    mapping: Option<JoinHandle<CloudResult<MappingRun>>>,
}

enum PosesTask<S> {
    Running(JoinHandle<S>),
    /// Nothing is tracked: the sink sees no event.
    Idle(S),
}

/// What the stages leave: the sink back, and the mapping run when there was a map.
pub struct StagesResult<S> {
    pub sink: S,
    pub mapping: Option<MappingRun>,
}

/// The offline segmentation thread's frames: what the skip policy hands it. Dropped when
/// that thread ends, for any reason, it closes the queue, so that a feeder with
/// `SkipPolicy::EveryFrame` does not wait for a stage that has stopped (an error in
/// segmentation or mapping ends both).
struct QueueFrames {
    queue: Arc<SkipQueue<SegmentInput>>,
    on_skip: Arc<dyn Fn(usize) + Send + Sync>,
}

impl Iterator for QueueFrames {
    type Item = SegmentInput;

    fn next(&mut self) -> Option<SegmentInput> {
        let (input, skipped) = self.queue.take()?;
        if skipped > 0 {
            (self.on_skip)(skipped);
        }
        Some(input)
    }
}

impl Drop for QueueFrames {
    fn drop(&mut self) {
        self.queue.close();
    }
}

/// A thread that could not be started.
pub(crate) fn internal(e: std::io::Error) -> CloudError {
    CloudError::Internal(format!("cannot start a thread: {e}"))
}

/// Starts the stages; feed the returned input, drop it, then join.
pub fn start<S: PoseSink>(
    poses: Poses,
    map: Option<MapStage>,
    mut sink: S,
) -> CloudResult<(StageInput, Stages<S>)> {
    let keyframes = map.as_ref().map(|m| Arc::clone(&m.queue));
    let (localizer, localization, poses_task, pose_source) = match poses {
        Poses::Tracked { tracker, queue } => {
            let loc = localize::spawn(tracker, queue);
            let (to_mapping, from_tee) = mpsc::unbounded_channel::<LocalizerEvent>();
            let mut to_mapping = map.is_some().then_some(to_mapping);
            let mut events = loc.events;
            let tee = stage_pool::tracking().spawn(async move {
                while let Some(event) = events.recv().await {
                    if let (LocalizerEvent::Pose(p), Some(q)) = (&event, &keyframes) {
                        if p.keyframe.is_some() {
                            q.mark_keyframe(p.stamp_ns);
                        }
                    }
                    sink.event(&event);
                    if let Some(tx) = &to_mapping {
                        if tx.send(event).is_err() {
                            to_mapping = None;
                        }
                    }
                }
                sink
            });
            (
                Some(loc.input),
                Some(loc.task),
                PosesTask::Running(tee),
                PoseSource::Localizer(from_tee),
            )
        }
        Poses::Given(given) => (None, None, PosesTask::Idle(sink), PoseSource::Given(given)),
    };
    let (segmentation, mapping, feed) = match map {
        Some(m) => {
            let on_skip: Arc<dyn Fn(usize) + Send + Sync> = Arc::from(m.on_skip);
            let (scans, seg_thread) = match m.segmentation {
                Segmentation::Own(segmenter) => {
                    let frames = QueueFrames {
                        queue: Arc::clone(&m.queue),
                        on_skip: Arc::clone(&on_skip),
                    };
                    let (scans, thread) = spawn_segmentation_from(
                        segmenter,
                        m.max_depth_m,
                        m.resolution_m,
                        frames,
                        1,
                        m.background,
                    )
                    .map_err(internal)?;
                    (scans, Some(thread))
                }
                Segmentation::Pool(pool) => (
                    pool.join(
                        Arc::clone(&m.queue),
                        Arc::clone(&on_skip),
                        m.max_depth_m,
                        m.resolution_m,
                    ),
                    None,
                ),
            };
            let (mapper, mut observer, keep, background) =
                (m.mapper, m.observer, m.keep_frames, m.background);
            let pool = if background {
                stage_pool::background()
            } else {
                stage_pool::tracking()
            };
            let mapping = pool.spawn(async move {
                let run = run_mapping(&mapper, scans, pose_source, observer.as_mut(), keep).await;
                if let Err(e) = &run {
                    // The live service does not join: say it here.
                    tracing::error!(error = %e, "the mapping stage stopped");
                }
                run
            });
            let feed = SegmentationFeed {
                queue: m.queue,
                policy: m.policy,
                on_skip,
            };
            (seg_thread, Some(mapping), Some(feed))
        }
        None => (None, None, None),
    };
    Ok((
        StageInput {
            localizer,
            segmentation: feed,
        },
        Stages {
            localization,
            poses: poses_task,
            segmentation,
            mapping,
        },
    ))
}

impl<S> Stages<S> {
    /// Waits for every stage (drop the input first).
    /// From a thread outside the stage pools (the offline commands).
    pub fn join(self) -> CloudResult<StagesResult<S>> {
        let mapping = match self.mapping {
            Some(t) => Some(stage_pool::wait(t, "mapping")??),
            None => None,
        };
        if let Some(t) = self.segmentation {
            t.join()
                .map_err(|_| CloudError::Internal("the segmentation thread panicked".into()))?;
        }
        if let Some(t) = self.localization {
            stage_pool::wait(t, "localization")?;
        }
        let sink = match self.poses {
            PosesTask::Running(t) => stage_pool::wait(t, "poses")?,
            PosesTask::Idle(sink) => sink,
        };
        Ok(StagesResult { sink, mapping })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fuse::{Mapper, MapperConfig};
    use crate::octree::{InsertConfig, SemanticMapConfig};
    use semlink_nn::classes::{ClassList, SemanticClass};
    use std::sync::Mutex;

    /// A segmenter that fails every frame.
    struct Broken(ClassList);

    impl Segmenter for Broken {
        fn classes(&self) -> &ClassList {
            &self.0
        }

        fn segment(
            &self,
            _rgb: &image::RgbImage,
            _depth: Option<(&semlink_rgbd::DepthImage, f32)>,
            _w: u32,
            _h: u32,
        ) -> semlink_nn::NnResult<semlink_nn::segment::LabelMap> {
            Err(semlink_nn::NnError::invalid(
                std::path::Path::new("broken"),
                "no",
            ))
        }
    }

    #[test]
    fn a_failed_map_stage_never_holds_up_the_feeder_and_tracking_goes_on() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../tests/fixtures/tum_fr1_rpy_5");
        let dump = semlink_rgbd::tum::TumDump::open(&dir).expect("fixture");
        let k = dump.intrinsics().expect("intrinsics").clone();
        let classes = ClassList::new(vec![SemanticClass {
            name: "thing".into(),
            color: [1, 2, 3],
        }])
        .expect("classes");
        let mapper = Mapper::new(MapperConfig {
            map: SemanticMapConfig::new(0.05, 1),
            insert: InsertConfig::default(),
            keep_scans: true,
        })
        .expect("mapper");
        let map = MapStage {
            segmentation: Segmentation::Own(Box::new(Broken(classes))),
            mapper: Arc::new(Mutex::new(mapper)),
            queue: Arc::new(SkipQueue::new(2)),
            // The feeder waits for segmentation: it must not wait for a dead one.
            policy: SkipPolicy::EveryFrame,
            max_depth_m: 4.0,
            resolution_m: 0.05,
            observer: Box::new(super::super::mapping::NoObserver),
            on_skip: Box::new(|_| {}),
            background: false,
            keep_frames: true,
        };
        struct Count(usize);
        impl PoseSink for Count {
            fn event(&mut self, event: &LocalizerEvent) {
                self.0 += usize::from(matches!(event, LocalizerEvent::Pose(_)));
            }
        }
        let poses = Poses::Tracked {
            tracker: TrackerConfig::default(),
            queue: 2,
        };
        let (input, stages) = start(poses, Some(map), Count(0)).expect("start");
        for _ in 0..3 {
            for i in 0..dump.len() {
                let frame = dump.load(i).expect("frame");
                input
                    .feed(frame, &k, Instant::now())
                    .expect("tracking runs");
            }
        }
        drop(input);
        let done = stages.join();
        assert!(
            matches!(done, Err(CloudError::Internal(ref why)) if why.contains("segmentation")),
            "the mapping stage's error comes back"
        );
    }
}
