//! A live run's localization, segmentation and mapping threads (`serve --localize`,
//! `serve --map`), behind the run's worker. Tracking sees every frame the worker
//! stores (the worker waits for it); segmentation takes frames from a newest-wins slot,
//! so when it falls behind the frame waiting is replaced by the newer one (counted as
//! skipped) and neither tracking nor the acks wait for it. The mapping thread fuses
//! each segmented frame at its pose, publishes the map to the run's feed, and when the
//! run ends writes the map files beside the run's dump (temp file + rename).

use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::sync::{Arc, Condvar, Mutex, PoisonError};

use super::localize::{self, LocalizerEvent, LocalizerInput};
use super::map_feed::{MapFeed, Publisher};
use super::mapping::{
    run_mapping, spawn_segmentation_from, MapObserver, MappedFrame, PoseSource, SegmentInput,
};
use super::run_view::{ClassView, LiveMap, RunView};
use super::trajectory_writer;
use semlink_nn::segment::Segmenter;

use crate::fuse::{Mapper, MapperConfig};
use crate::localize::trajectory::StampedPose;
use crate::localize::TrackerConfig;
use crate::map::{InsertConfig, Palette, RenderConfig, SemanticMapConfig, SemanticOctree, UpAxis};
use crate::segment::SegmenterChoice;
use crate::{CloudError, CloudResult};

/// How `serve --map` maps each run.
#[derive(Debug, Clone)]
pub struct MapSettings {
    pub segmenter: SegmenterChoice,
    pub resolution_m: f64,
    pub max_depth_m: f64,
    pub policy: MapPolicy,
}

/// What happens to a frame when segmentation is still busy with the one before.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum MapPolicy {
    /// The newest frame replaces the one waiting (counted as skipped): the map stays
    /// current and nothing upstream waits. For a live view.
    #[default]
    Newest,
    /// Every frame is segmented and fused: the run's worker (and so the acks) waits
    /// for segmentation. For a complete map of a recorded or slow stream.
    EveryFrame,
}

/// Frames the localizer may hold before the worker waits (and with it the acks).
pub const LOCALIZER_QUEUE: usize = 8;

/// One waiting item; a newer one replaces it.
pub struct LatestSlot<T> {
    state: Mutex<(Option<T>, bool)>,
    ready: Condvar,
}

impl<T> Default for LatestSlot<T> {
    fn default() -> Self {
        Self {
            state: Mutex::new((None, false)),
            ready: Condvar::new(),
        }
    }
}

impl<T> LatestSlot<T> {
    /// Waits until the slot is empty (or closed), then puts `item`.
    pub fn put_when_empty(&self, item: T) {
        let mut s = self.state.lock().unwrap_or_else(PoisonError::into_inner);
        while s.0.is_some() && !s.1 {
            s = self.ready.wait(s).unwrap_or_else(PoisonError::into_inner);
        }
        s.0 = Some(item);
        self.ready.notify_all();
    }

    /// Puts `item`; returns the one it replaced.
    pub fn put(&self, item: T) -> Option<T> {
        let mut s = self.state.lock().unwrap_or_else(PoisonError::into_inner);
        let old = s.0.replace(item);
        self.ready.notify_one();
        old
    }

    /// No more items: `take` returns `None` once the slot is empty.
    pub fn close(&self) {
        self.state.lock().unwrap_or_else(PoisonError::into_inner).1 = true;
        self.ready.notify_all();
    }

    pub fn is_full(&self) -> bool {
        self.state
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .0
            .is_some()
    }

    /// Waits for an item; `None` when closed and empty.
    pub fn take(&self) -> Option<T> {
        let mut s = self.state.lock().unwrap_or_else(PoisonError::into_inner);
        loop {
            if let Some(item) = s.0.take() {
                // A producer may be waiting for the slot to empty.
                self.ready.notify_all();
                return Some(item);
            }
            if s.1 {
                return None;
            }
            s = self.ready.wait(s).unwrap_or_else(PoisonError::into_inner);
        }
    }
}

/// Where the worker sends each stored frame.
pub struct LiveInputs {
    pub localizer: SyncSender<LocalizerInput>,
    pub segmentation: Option<Arc<LatestSlot<SegmentInput>>>,
    pub policy: MapPolicy,
}

/// The inputs close the slot when dropped, so that segmentation and mapping end.
impl Drop for LiveInputs {
    fn drop(&mut self) {
        if let Some(slot) = &self.segmentation {
            slot.close();
        }
    }
}

/// The live map a run starts with (empty, with the segmenter's classes), and the
/// segmenter for [`spawn`].
pub fn live_map(settings: &MapSettings) -> CloudResult<(LiveMap, Box<dyn Segmenter>)> {
    let segmenter = settings.segmenter.load()?;
    let classes = segmenter.classes().clone();
    let mut map_cfg = SemanticMapConfig::new(settings.resolution_m, classes.len());
    map_cfg.palette = Some(Palette::new(classes.colors()));
    let cfg = MapperConfig {
        map: map_cfg,
        insert: InsertConfig {
            free_space: true,
            max_range_m: Some(settings.max_depth_m),
            threads: 1,
        },
        keep_scans: true,
    };
    let mapper = Arc::new(Mutex::new(Mapper::new(cfg)?));
    let classes = classes
        .iter()
        .enumerate()
        .map(|(id, c)| ClassView {
            id: id as u16,
            name: c.name.clone(),
            color: c.color,
        })
        .collect();
    Ok((
        LiveMap {
            mapper,
            frames: Arc::new(LatestSlot::default()),
            feed: Arc::new(MapFeed::default()),
            classes,
            resolution_m: settings.resolution_m,
        },
        segmenter,
    ))
}

/// Starts the run's localization (and with `map`, segmentation and mapping) threads.
pub fn spawn(
    view: Arc<RunView>,
    map: Option<(&MapSettings, Box<dyn Segmenter>)>,
) -> CloudResult<LiveInputs> {
    let internal = |e: std::io::Error| CloudError::Internal(format!("cannot start a thread: {e}"));
    let loc = localize::spawn(TrackerConfig::default(), LOCALIZER_QUEUE).map_err(internal)?;
    let (traj_tx, traj_rx) = mpsc::sync_channel(LOCALIZER_QUEUE);
    let earlier = earlier_poses(&view.dir);
    for p in &earlier {
        view.push_pose(*p);
    }
    trajectory_writer::spawn(view.dir.clone(), traj_rx, earlier.clone()).map_err(internal)?;
    let policy = map.as_ref().map_or(MapPolicy::default(), |(m, _)| m.policy);
    let (segmentation, poses) = match (map, &view.map) {
        (Some((settings, segmenter)), Some(live)) => {
            let slot = Arc::clone(&live.frames);
            let (pose_tx, pose_rx) = mpsc::channel();
            let frames = std::iter::from_fn({
                let slot = Arc::clone(&slot);
                move || slot.take()
            });
            let (scans, _seg) = spawn_segmentation_from(
                segmenter,
                settings.max_depth_m,
                settings.resolution_m,
                frames,
                1,
                true,
            )
            .map_err(internal)?;
            let mapper = Arc::clone(&live.mapper);
            let mut observer = LiveObserver {
                view: Arc::clone(&view),
                publisher: Publisher::new(Arc::clone(&live.feed)),
            };
            std::thread::Builder::new()
                .name("mapping".into())
                .spawn(move || {
                    super::priority::background_thread();
                    let poses = PoseSource::Localizer(pose_rx);
                    if let Err(e) = run_mapping(&mapper, scans, poses, &mut observer, false) {
                        tracing::error!(error = %e, "the run's mapping thread stopped");
                    }
                })
                .map_err(internal)?;
            (Some(slot), Some(pose_tx))
        }
        _ => (None, None),
    };
    spawn_tee(Arc::clone(&view), loc.events, traj_tx, poses, earlier).map_err(internal)?;
    Ok(LiveInputs {
        localizer: loc.input,
        segmentation,
        policy,
    })
}

/// A keyframe index and `keyframe_from_camera`: where a pose hangs from.
type Anchor = (usize, nalgebra::Isometry3<f64>);

/// The localizer's events to the trajectory file, the run's view and the mapper. The
/// mapper's channel is unbounded (poses are small) so that a slow map never holds up
/// the tracker. After a loop closure the view's trajectory follows the moved
/// keyframes (each pose hangs from its keyframe), as the map does.
fn spawn_tee(
    view: Arc<RunView>,
    events: Receiver<LocalizerEvent>,
    trajectory: SyncSender<LocalizerEvent>,
    mapper: Option<mpsc::Sender<LocalizerEvent>>,
    earlier: Vec<StampedPose>,
) -> std::io::Result<()> {
    std::thread::Builder::new()
        .name("poses".into())
        .spawn(move || {
            let mut trajectory = Some(trajectory);
            let mut mapper = mapper;
            // This worker's poses with the keyframe each hangs from.
            let mut anchored: Vec<(StampedPose, Option<Anchor>)> = Vec::new();
            for event in events {
                match &event {
                    LocalizerEvent::Pose(p) => {
                        view.track_ms.push(p.ms);
                        view.metrics.stage_time("track", p.ms * 1e-3);
                        match p.world_from_camera {
                            Some(w) => {
                                view.counts.tracked.fetch_add(1, Ordering::Relaxed);
                                let pose = StampedPose {
                                    stamp_ns: p.stamp_ns,
                                    world_from_camera: w,
                                };
                                view.push_pose(pose);
                                anchored.push((pose, p.anchor));
                            }
                            None => {
                                view.counts.lost.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                    LocalizerEvent::KeyframesMoved(keyframes) => {
                        for (pose, anchor) in &mut anchored {
                            let moved = anchor.and_then(|(k, keyframe_from_camera)| {
                                keyframes
                                    .get(k)
                                    .map(|kf| kf.world_from_camera * keyframe_from_camera)
                            });
                            if let Some(w) = moved {
                                pose.world_from_camera = w;
                            }
                        }
                        let all = earlier
                            .iter()
                            .copied()
                            .chain(anchored.iter().map(|(p, _)| *p));
                        view.replace_trajectory(all.collect());
                    }
                    LocalizerEvent::Finished { trajectory, .. } => {
                        let all = earlier.iter().chain(trajectory).copied().collect();
                        view.replace_trajectory(all);
                    }
                }
                if let Some(tx) = &mapper {
                    if tx.send(event.clone()).is_err() {
                        mapper = None;
                    }
                }
                if let Some(tx) = &trajectory {
                    if tx.send(event).is_err() {
                        trajectory = None;
                    }
                }
            }
        })?;
    Ok(())
}

/// Poses a run resumed from disk had tracked before (its `trajectory.txt`). The
/// new tracker starts a world frame of its own: the two parts are each consistent,
/// not with each other (no keyframe map is kept across workers yet).
fn earlier_poses(dir: &Path) -> Vec<StampedPose> {
    let path = dir.join("trajectory.txt");
    if !path.is_file() {
        return Vec::new();
    }
    match crate::localize::trajectory::read_tum(&path) {
        Ok(poses) => poses,
        Err(e) => {
            tracing::warn!(path = %path.display(), error = %e, "earlier trajectory unreadable: starting afresh");
            Vec::new()
        }
    }
}

/// The mapping thread's view of a live run: counts, lag, the feed, the final files.
struct LiveObserver {
    view: Arc<RunView>,
    publisher: Publisher,
}

impl LiveObserver {
    fn publish(&mut self, voxels: Option<usize>) {
        if let Some(n) = voxels {
            self.view.map_voxels.store(n as u64, Ordering::Relaxed);
        }
    }
}

impl MapObserver for LiveObserver {
    fn frame(&mut self, mapper: &Mapper, frame: &MappedFrame) {
        self.view.counts.segmented.fetch_add(1, Ordering::Relaxed);
        let metrics = &self.view.metrics;
        metrics.stage_time("segment", frame.segment_ms * 1e-3);
        match frame.update_ms {
            Some(lag) => self.view.mapped(lag),
            None => {
                self.view
                    .counts
                    .skipped_no_pose
                    .fetch_add(1, Ordering::Relaxed);
            }
        }
        let n = self.publisher.changed(mapper.tree());
        self.publish(n);
    }

    fn moved(&mut self, mapper: &Mapper) {
        let n = self.publisher.changed(mapper.tree());
        self.publish(n);
    }

    fn idle(&mut self, mapper: &Mapper) {
        let n = self.publisher.flush(mapper.tree());
        self.publish(n);
    }

    fn finished(&mut self, mapper: &Mapper, _trajectory: Option<&[StampedPose]>) {
        let n = self.publisher.flush(mapper.tree());
        self.publish(n);
        match write_map_files(mapper.tree(), &self.view.dir) {
            Ok(()) => tracing::info!(dir = %self.view.dir.display(), "run's map written"),
            Err(e) => tracing::error!(error = %e, "cannot write the run's map"),
        }
    }
}

/// The render of a live map: the localizer's world is the first camera's frame (y down).
pub fn live_render(map: &SemanticOctree) -> RenderConfig {
    RenderConfig {
        up: UpAxis::NegY,
        metres_per_pixel: Some(map.resolution_m() / 4.0),
        ..RenderConfig::default()
    }
}

/// map.ply, map.ot, map.png and map.semlink, each whole or not at all.
fn write_map_files(map: &SemanticOctree, dir: &Path) -> CloudResult<()> {
    let atomic = |name: &str, write: &dyn Fn(&Path) -> CloudResult<()>| -> CloudResult<()> {
        let tmp = dir.join(format!(".partial-{name}"));
        write(&tmp)?;
        std::fs::rename(&tmp, dir.join(name))
            .map_err(|e| CloudError::Internal(format!("{}: {e}", dir.join(name).display())))
    };
    atomic("map.ply", &|p| map.write_ply(p).map(|_| ()))?;
    atomic("map.ot", &|p| map.write_color_ot(p))?;
    atomic("map.png", &|p| {
        map.write_top_down_png(p, &live_render(map)).map(|_| ())
    })?;
    atomic("map.semlink", &|p| map.save(p))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_newest_item_wins_and_close_ends_the_taker() {
        let slot = Arc::new(LatestSlot::default());
        assert_eq!(slot.put(1), None);
        assert_eq!(slot.put(2), Some(1), "the older one is handed back");
        assert!(slot.is_full());
        assert_eq!(slot.take(), Some(2));
        let taker = {
            let slot = Arc::clone(&slot);
            std::thread::spawn(move || {
                let mut got = Vec::new();
                while let Some(v) = slot.take() {
                    got.push(v);
                }
                got
            })
        };
        std::thread::sleep(std::time::Duration::from_millis(20));
        slot.put(3);
        std::thread::sleep(std::time::Duration::from_millis(20));
        slot.close();
        assert_eq!(taker.join().unwrap(), vec![3]);
    }
}
