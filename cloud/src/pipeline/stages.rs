//! The stages a run's frames go through once decoded and aligned, composed in this one
//! place for every feed: `serve` (the run's worker feeds it after dedup → decode → align
//! → record), `track` and `map` (a dump through a colour codec feeds it).
//!
//! - **Localization** (with loop closing and local BA on threads of their own) sees
//!   every frame: [`StageInput::feed`] waits when it is behind.
//! - With a map, **segmentation** takes frames from a [`SkipQueue`]: the newest
//!   keyframe waiting first, then the newest frame (`SkipPolicy::KeyframesFirst`), or
//!   every frame, the feeder waiting (`SkipPolicy::EveryFrame`); on a thread of the
//!   run's own (offline), or on the live service's threads every run shares
//!   ([`Segmentation::Pool`]).
//! - **Mapping** fuses each labelled scan at its pose and follows loop closures.
//! - A **poses** thread hands the localizer's events to the feeder's [`PoseSink`] (a
//!   report, the live view, the trajectory file), tells the skip queue which frames are
//!   keyframes, and forwards the events to mapping over an unbounded channel, so that a
//!   slow map never holds up tracking.

use std::sync::mpsc::{self, SyncSender};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

use nalgebra::Isometry3;
use semlink_nn::segment::Segmenter;
use semlink_proto::Intrinsics;
use semlink_rgbd::RgbdFrame;

use super::localize::{self, LocalizerEvent, LocalizerInput};
use super::mapping::{run_mapping, MapObserver, MappingRun, PoseSource, SharedMapper};
use super::skip_queue::SkipQueue;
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

/// Sees every event of the localizer, on the poses thread, in order.
pub trait PoseSink: Send + 'static {
    fn event(&mut self, event: &LocalizerEvent);
}

/// A feeder that needs no poses (the offline map reads its trajectory from mapping).
pub struct NoPoses;
impl PoseSink for NoPoses {
    fn event(&mut self, _event: &LocalizerEvent) {}
}

/// The localization thread has ended: nothing more is tracked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StagesEnded;

/// The feeder's end. Dropping it ends the stages, localization first.
pub struct StageInput {
    localizer: Option<SyncSender<LocalizerInput>>,
    segmentation: Option<SegmentationFeed>,
}

/// Where [`StageInput::feed`] puts frames for segmentation, and by which policy.
struct SegmentationFeed {
    queue: Arc<SkipQueue<SegmentInput>>,
    policy: SkipPolicy,
    on_skip: Arc<dyn Fn(usize) + Send + Sync>,
}

impl StageInput {
    /// One aligned frame, received (decoded) at `received`, to every stage.
    pub fn feed(
        &self,
        frame: RgbdFrame,
        intrinsics: &Intrinsics,
        received: Instant,
    ) -> Result<(), StagesEnded> {
        if let Some(seg) = &self.segmentation {
            let stamp = frame.rgb_stamp_ns;
            let input = SegmentInput {
                frame: Arc::new(frame.clone()),
                intrinsics: intrinsics.clone(),
                received,
            };
            match seg.policy {
                SkipPolicy::KeyframesFirst => {
                    let skipped = seg.queue.put(stamp, input);
                    if skipped > 0 {
                        (seg.on_skip)(skipped);
                    }
                }
                SkipPolicy::EveryFrame => seg.queue.put_when_empty(stamp, input),
            }
        }
        self.track_only(frame, intrinsics)
    }

    /// A frame for localization alone (one stored earlier, whose map is not rebuilt).
    pub fn track_only(&self, frame: RgbdFrame, intrinsics: &Intrinsics) -> Result<(), StagesEnded> {
        self.to_localizer(frame, intrinsics, None)
    }

    /// A frame tracked before, at `world_from_camera` (a run resumed from disk): where
    /// tracking continues that run's world frame, if it has not started yet.
    pub fn seed(
        &self,
        frame: RgbdFrame,
        intrinsics: &Intrinsics,
        world_from_camera: Isometry3<f64>,
    ) -> Result<(), StagesEnded> {
        self.to_localizer(frame, intrinsics, Some(world_from_camera))
    }

    fn to_localizer(
        &self,
        frame: RgbdFrame,
        intrinsics: &Intrinsics,
        seed: Option<Isometry3<f64>>,
    ) -> Result<(), StagesEnded> {
        match &self.localizer {
            Some(tx) => tx
                .send(LocalizerInput {
                    frame,
                    intrinsics: intrinsics.clone(),
                    seed,
                })
                .map_err(|_| StagesEnded),
            None => Ok(()),
        }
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
    poses: PosesThread<S>,
    segmentation: Option<JoinHandle<()>>,
    mapping: Option<JoinHandle<CloudResult<MappingRun>>>,
}

enum PosesThread<S> {
    Running(JoinHandle<S>),
    /// Nothing is tracked: the sink sees no event.
    Idle(S),
}

/// What the stages leave: the sink back, and the mapping run when there was a map.
pub struct StagesResult<S> {
    pub sink: S,
    pub mapping: Option<MappingRun>,
}

/// The segmentation thread's frames: what the skip policy hands it. Dropped when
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
    let (localizer, localization, poses_thread, pose_source) = match poses {
        Poses::Tracked { tracker, queue } => {
            let loc = localize::spawn(tracker, queue).map_err(internal)?;
            let (to_mapping, from_tee) = mpsc::channel::<LocalizerEvent>();
            let mut to_mapping = map.is_some().then_some(to_mapping);
            let events = loc.events;
            let tee = std::thread::Builder::new()
                .name("poses".into())
                .spawn(move || {
                    for event in events {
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
                })
                .map_err(internal)?;
            (
                Some(loc.input),
                Some(loc.thread),
                PosesThread::Running(tee),
                PoseSource::Localizer(from_tee),
            )
        }
        Poses::Given(given) => (
            None,
            None,
            PosesThread::Idle(sink),
            PoseSource::Given(given),
        ),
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
            let mapping = std::thread::Builder::new()
                .name("mapping".into())
                .spawn(move || {
                    if background {
                        super::priority::background_thread();
                    }
                    let run = run_mapping(&mapper, scans, pose_source, observer.as_mut(), keep);
                    if let Err(e) = &run {
                        // The live service does not join: say it here.
                        tracing::error!(error = %e, "the mapping stage stopped");
                    }
                    run
                })
                .map_err(internal)?;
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
            poses: poses_thread,
            segmentation,
            mapping,
        },
    ))
}

impl<S> Stages<S> {
    /// Waits for every stage (drop the input first).
    pub fn join(self) -> CloudResult<StagesResult<S>> {
        let panicked = |what: &str| CloudError::Internal(format!("the {what} thread panicked"));
        let mapping = match self.mapping {
            Some(t) => Some(t.join().map_err(|_| panicked("mapping"))??),
            None => None,
        };
        if let Some(t) = self.segmentation {
            t.join().map_err(|_| panicked("segmentation"))?;
        }
        if let Some(t) = self.localization {
            t.join().map_err(|_| panicked("localization"))?;
        }
        let sink = match self.poses {
            PosesThread::Running(t) => t.join().map_err(|_| panicked("poses"))?,
            PosesThread::Idle(sink) => sink,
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
