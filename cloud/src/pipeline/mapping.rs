//! The mapping stage (the paper's Section III-D), beside localization and segmentation
//! (`segment::stage`; all composed in `stages`): the mapper takes each frame's
//! labelled scan and its pose, both in frame order, and inserts it. A [`MapObserver`]
//! sees the map after each frame: the live service publishes it from there.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use tokio::sync::mpsc::{Receiver, UnboundedReceiver};

use super::localize::LocalizerEvent;
use crate::fuse::{FramePose, MapUpdate, Mapper};
use crate::localize::tracker::TrackOutput;
use crate::localize::trajectory::StampedPose;
use crate::segment::SegmentedFrame;
use crate::{CloudError, CloudResult};

/// Where the mapper's poses come from.
pub enum PoseSource {
    /// The localizer's events (one `Pose` per frame, in order).
    Localizer(UnboundedReceiver<LocalizerEvent>),
    /// Fixed poses by frame stamp (ground truth), e.g. before localization is trusted.
    Given(Vec<StampedPose>),
}

/// Per frame, what the mapping thread saw.
#[derive(Debug, Clone)]
pub struct MappedFrame {
    pub stamp_ns: u64,
    /// Frame received → its points in the map; `None` when it had no pose.
    pub update_ms: Option<f64>,
    pub segment_ms: f64,
    pub labelled_after_ms: f64,
    pub update: MapUpdate,
    pub labels: Vec<u8>,
    pub grid: (u32, u32),
    pub world_from_camera: Option<nalgebra::Isometry3<f64>>,
}

/// A finished offline map: the map, and what its mapping run gave besides.
pub struct MappingResult {
    pub mapper: Mapper,
    pub run: MappingRun,
}

/// What sees the map as it grows (the live service's feed and snapshots).
pub trait MapObserver: Send {
    /// After each frame (inserted, or left out for want of a pose).
    fn frame(&mut self, _mapper: &Mapper, _frame: &MappedFrame) {}
    /// After a loop closure moved keyframes (and the map with them).
    fn moved(&mut self, _mapper: &Mapper) {}
    /// No frame for a while: a chance to publish what is pending.
    fn idle(&mut self, _mapper: &Mapper) {}
    /// The input ended; the final trajectory when the localizer gave one.
    fn finished(&mut self, _mapper: &Mapper, _trajectory: Option<&[StampedPose]>) {}
}

/// The offline commands watch nothing: they read the result at the end.
pub struct NoObserver;
impl MapObserver for NoObserver {}

/// A map the mapping thread writes and others read (HTTP snapshots), one at a time.
pub type SharedMapper = Arc<Mutex<Mapper>>;

fn lock(mapper: &SharedMapper) -> std::sync::MutexGuard<'_, Mapper> {
    mapper.lock().unwrap_or_else(PoisonError::into_inner)
}

/// How often an idle mapping stage tells its observer.
const IDLE_TICK: Duration = Duration::from_millis(250);

/// What a mapping run gives besides the map.
pub struct MappingRun {
    /// Every frame, when kept (offline; the live service keeps none: runs are long).
    pub frames: Vec<MappedFrame>,
    pub trajectory: Option<Vec<StampedPose>>,
    pub loops_closed: usize,
}

/// The mapping loop (a stage task): labelled scans in frame order, each with its pose,
/// into the map until the segmentation output ends.
pub async fn run_mapping(
    mapper: &SharedMapper,
    mut scans: Receiver<CloudResult<SegmentedFrame>>,
    mut poses: PoseSource,
    observer: &mut dyn MapObserver,
    keep_frames: bool,
) -> CloudResult<MappingRun> {
    let mut frames = Vec::new();
    let mut trajectory = None;
    let mut loops_closed = 0;
    let given: std::collections::HashMap<u64, StampedPose> = match &poses {
        PoseSource::Given(v) => v.iter().map(|p| (p.stamp_ns, *p)).collect(),
        PoseSource::Localizer(_) => Default::default(),
    };
    loop {
        let seg = match tokio::time::timeout(IDLE_TICK, scans.recv()).await {
            Ok(Some(seg)) => seg?,
            Err(_) => {
                observer.idle(&lock(mapper));
                continue;
            }
            Ok(None) => break,
        };
        let pose = match &mut poses {
            PoseSource::Given(_) => given.get(&seg.stamp_ns).map(|p| FramePose {
                world_from_camera: p.world_from_camera,
                anchor: None,
            }),
            PoseSource::Localizer(events) => {
                let mut state = LocalizerState {
                    mapper,
                    observer: &mut *observer,
                    trajectory: &mut trajectory,
                    loops_closed: &mut loops_closed,
                };
                next_pose(events, seg.stamp_ns, &mut state).await?
            }
        };
        let mut map = lock(mapper);
        let (update, update_ms) = match pose {
            Some(p) => {
                let u = map.insert(seg.scan, p)?;
                (u, Some(seg.received.elapsed().as_secs_f64() * 1e3))
            }
            None => (MapUpdate::default(), None),
        };
        let frame = MappedFrame {
            stamp_ns: seg.stamp_ns,
            update_ms,
            segment_ms: seg.segment_ms,
            labelled_after_ms: seg.labelled_after_ms,
            update,
            labels: seg.labels,
            grid: seg.grid,
            world_from_camera: pose.map(|p| p.world_from_camera),
        };
        observer.frame(&map, &frame);
        drop(map);
        if keep_frames {
            frames.push(frame);
        }
    }
    if let PoseSource::Localizer(events) = &mut poses {
        let mut state = LocalizerState {
            mapper,
            observer: &mut *observer,
            trajectory: &mut trajectory,
            loops_closed: &mut loops_closed,
        };
        drain(events, &mut state).await?;
    }
    observer.finished(&lock(mapper), trajectory.as_deref());
    Ok(MappingRun {
        frames,
        trajectory,
        loops_closed,
    })
}

/// What the mapper keeps of the localizer's events besides poses.
struct LocalizerState<'a> {
    mapper: &'a SharedMapper,
    observer: &'a mut dyn MapObserver,
    trajectory: &'a mut Option<Vec<StampedPose>>,
    loops_closed: &'a mut usize,
}

impl LocalizerState<'_> {
    /// Applies a keyframe move or the end; hands a pose back.
    fn apply(&mut self, ev: LocalizerEvent) -> CloudResult<Option<TrackOutput>> {
        match ev {
            LocalizerEvent::Pose(p) => return Ok(Some(p)),
            LocalizerEvent::KeyframesMoved(kf) => {
                let mut map = lock(self.mapper);
                map.keyframes_moved(&kf)?;
                self.observer.moved(&map);
            }
            LocalizerEvent::Finished {
                trajectory,
                loops_closed,
                ..
            } => {
                *self.trajectory = Some(trajectory);
                *self.loops_closed = loops_closed;
            }
        }
        Ok(None)
    }
}

/// Reads localizer events up to this frame's pose, applying keyframe moves on the way.
async fn next_pose(
    events: &mut UnboundedReceiver<LocalizerEvent>,
    stamp_ns: u64,
    state: &mut LocalizerState<'_>,
) -> CloudResult<Option<FramePose>> {
    loop {
        let ev = events
            .recv()
            .await
            .ok_or_else(|| CloudError::Internal("the localization stage ended early".into()))?;
        let finished = matches!(ev, LocalizerEvent::Finished { .. });
        match state.apply(ev)? {
            Some(p) if p.stamp_ns == stamp_ns => {
                return Ok(p.world_from_camera.map(|w| FramePose {
                    world_from_camera: w,
                    anchor: p.anchor,
                }));
            }
            // A frame left out of segmentation (segmentation was behind): not mapped.
            Some(_) => {}
            None if finished => return Ok(None),
            None => {}
        }
    }
}

/// The events after the last scan: keyframe moves and the final trajectory.
async fn drain(
    events: &mut UnboundedReceiver<LocalizerEvent>,
    state: &mut LocalizerState<'_>,
) -> CloudResult<()> {
    while let Some(ev) = events.recv().await {
        state.apply(ev)?;
    }
    Ok(())
}
