//! A live run's stages (`serve --localize`, `serve --map`) behind the run's worker: the
//! composition in `stages`, with what only the live service does around it. Tracking
//! sees every frame the worker stores (the worker waits for it); segmentation skips by
//! the skip queue's policy (keyframes first, then the newest frame), so neither
//! tracking nor the acks wait for it. Here: the run's live map and view, the trajectory
//! file, the feed the mapping stage publishes to, and the map files written beside the
//! run's dump when it ends (temp file + rename).

use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

use super::localize::LocalizerEvent;
use super::map_feed::{MapFeed, Publisher};
use super::mapping::{MapObserver, MappedFrame};
use super::run_view::{ClassView, LiveMap, RunView};
use super::skip_queue::{SkipQueue, DEFAULT_SKIP_QUEUE_FRAMES};
use super::stages::{self, MapStage, PoseSink, Poses, Segmentation, SkipPolicy, StageInput};
use super::trajectory_writer::TrajectoryFile;
use semlink_nn::classes::ClassList;

use crate::fuse::{Mapper, MapperConfig};
use crate::localize::trajectory::StampedPose;
use crate::localize::TrackerConfig;
use crate::octree::{
    InsertConfig, Palette, RenderConfig, SemanticMapConfig, SemanticOctree, UpAxis,
};
use crate::segment::{SegmentationPool, SegmenterChoice};
use crate::{CloudError, CloudResult};

/// How `serve --map` maps each run.
#[derive(Debug, Clone)]
pub struct MapSettings {
    pub segmenter: SegmenterChoice,
    /// Segmentation threads every run shares (`serve --seg-threads`).
    pub seg_threads: usize,
    pub resolution_m: f64,
    pub max_depth_m: f64,
    pub policy: SkipPolicy,
    /// How often the live map is saved beside the run's dump (`map.semlink`, temp file
    /// + rename), so a crash loses at most this much of it; `None`: only at the end.
    pub snapshot_every: Option<std::time::Duration>,
}

/// `serve --map-snapshot-s`'s default.
pub const DEFAULT_MAP_SNAPSHOT_S: u64 = 30;

/// Frames the localizer may hold before the worker waits (and with it the acks).
pub const LOCALIZER_QUEUE: usize = 8;

/// The live map a run starts with: empty, with the segmenters' classes, or for a run
/// resumed from disk (`dir`) its last snapshot.
pub fn live_map(settings: &MapSettings, classes: &ClassList, dir: &Path) -> CloudResult<LiveMap> {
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
    let mapper = match stored_map(dir, &cfg.map) {
        Some(tree) => Mapper::with_tree(cfg, tree),
        None => Mapper::new(cfg)?,
    };
    let mapper = Arc::new(Mutex::new(mapper));
    let classes = classes
        .iter()
        .enumerate()
        .map(|(id, c)| ClassView {
            id: id as u16,
            name: c.name.clone(),
            color: c.color,
        })
        .collect();
    Ok(LiveMap {
        mapper,
        frames: Arc::new(SkipQueue::new(DEFAULT_SKIP_QUEUE_FRAMES)),
        feed: Arc::new(MapFeed::default()),
        classes,
        resolution_m: settings.resolution_m,
    })
}

/// The map a resumed run saved (`map.semlink`), when it fits this service's map
/// (classes, resolution) and the run has the trajectory that tracking continues from
/// (see `RunWorker::track_stored_frames`); a map that does not fit is set aside
/// (`map.semlink.unused`), not overwritten.
fn stored_map(dir: &Path, cfg: &SemanticMapConfig) -> Option<SemanticOctree> {
    let path = dir.join("map.semlink");
    if !path.is_file() || !dir.join("trajectory.txt").is_file() {
        return None;
    }
    let why = match SemanticOctree::load(&path) {
        Ok(tree)
            if tree.n_classes() == cfg.n_classes
                && (tree.resolution_m() - cfg.resolution_m).abs() < 1e-9 =>
        {
            tracing::info!(path = %path.display(), "resuming the run's map from its snapshot");
            return Some(tree);
        }
        Ok(tree) => format!(
            "{} classes at {} m, this service maps {} at {} m",
            tree.n_classes(),
            tree.resolution_m(),
            cfg.n_classes,
            cfg.resolution_m
        ),
        Err(e) => e.to_string(),
    };
    let unused = dir.join("map.semlink.unused");
    tracing::warn!(path = %path.display(), %why, kept_as = %unused.display(), "the run's stored map is not continued");
    if let Err(e) = std::fs::rename(&path, &unused) {
        tracing::warn!(error = %e, "cannot set the stored map aside");
    }
    None
}

/// Starts the run's stages (`stages`): localization, and with `map` segmentation and
/// mapping; the worker feeds the returned input. The threads end when it is dropped.
pub fn spawn(
    view: Arc<RunView>,
    map: Option<(&MapSettings, Arc<SegmentationPool>)>,
) -> CloudResult<StageInput> {
    let earlier = earlier_poses(&view.dir);
    for p in &earlier {
        view.push_pose(*p);
    }
    let trajectory = TrajectoryFile::new(view.dir.clone(), earlier.clone());
    let map = match (map, &view.map) {
        (Some((settings, pool)), Some(live)) => Some(MapStage {
            segmentation: Segmentation::Pool(pool),
            mapper: Arc::clone(&live.mapper),
            queue: Arc::clone(&live.frames),
            policy: settings.policy,
            max_depth_m: settings.max_depth_m,
            resolution_m: settings.resolution_m,
            observer: Box::new(LiveObserver {
                view: Arc::clone(&view),
                publisher: Publisher::new(Arc::clone(&live.feed)),
                snapshot_every: settings.snapshot_every,
                last_snapshot: std::time::Instant::now(),
            }),
            on_skip: Box::new({
                let view = Arc::clone(&view);
                move |n| view.skipped_segmentation(n)
            }),
            background: true,
            keep_frames: false,
        }),
        _ => None,
    };
    let poses = Poses::Tracked {
        tracker: TrackerConfig::default(),
        queue: LOCALIZER_QUEUE,
    };
    let sink = LivePoses {
        view,
        trajectory,
        anchored: Vec::new(),
        earlier,
    };
    // The worker does not wait for the threads: they end when its input drops.
    let (input, _threads) = stages::start(poses, map, sink)?;
    Ok(input)
}

/// A keyframe index and `keyframe_from_camera`: where a pose hangs from.
type Anchor = (usize, nalgebra::Isometry3<f64>);

/// The localizer's events to the trajectory file and the run's view. After a loop
/// closure the view's trajectory follows the moved keyframes (each pose hangs from its
/// keyframe), as the map does.
struct LivePoses {
    view: Arc<RunView>,
    trajectory: TrajectoryFile,
    /// This worker's poses with the keyframe each hangs from.
    anchored: Vec<(StampedPose, Option<Anchor>)>,
    earlier: Vec<StampedPose>,
}

impl PoseSink for LivePoses {
    fn event(&mut self, event: &LocalizerEvent) {
        let view = &self.view;
        match event {
            LocalizerEvent::Pose(p) => {
                if p.keyframe.is_some() {
                    view.counts.keyframes.fetch_add(1, Ordering::Relaxed);
                }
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
                        self.anchored.push((pose, p.anchor));
                    }
                    None => {
                        view.counts.lost.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            LocalizerEvent::KeyframesMoved(keyframes) => {
                for (pose, anchor) in &mut self.anchored {
                    let moved = anchor.and_then(|(k, keyframe_from_camera)| {
                        keyframes
                            .get(k)
                            .map(|kf| kf.world_from_camera * keyframe_from_camera)
                    });
                    if let Some(w) = moved {
                        pose.world_from_camera = w;
                    }
                }
                let all = self
                    .earlier
                    .iter()
                    .copied()
                    .chain(self.anchored.iter().map(|(p, _)| *p));
                view.replace_trajectory(all.collect());
            }
            LocalizerEvent::Finished { trajectory, .. } => {
                let all = self.earlier.iter().chain(trajectory).copied().collect();
                view.replace_trajectory(all);
            }
        }
        self.trajectory.event(event);
    }
}

/// Poses a run resumed from disk had tracked before (its `trajectory.txt`). The new
/// tracker continues their world frame from the newest of them (`Tracker::seed`). A
/// loop closure after the resume moves the new poses only: the earlier ones' keyframes
/// are not kept across workers.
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
    snapshot_every: Option<std::time::Duration>,
    last_snapshot: std::time::Instant,
}

impl LiveObserver {
    /// `map.semlink` when a snapshot is due (the mapping thread, between frames).
    fn maybe_snapshot(&mut self, map: &SemanticOctree) {
        let Some(every) = self.snapshot_every else {
            return;
        };
        if self.last_snapshot.elapsed() < every {
            return;
        }
        self.last_snapshot = std::time::Instant::now();
        match write_atomically(&self.view.dir, "map.semlink", &|p| map.save(p)) {
            Ok(()) => tracing::debug!(dir = %self.view.dir.display(), "map snapshot written"),
            Err(e) => tracing::warn!(error = %e, "cannot write the map snapshot"),
        }
    }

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
        self.maybe_snapshot(mapper.tree());
    }

    fn moved(&mut self, mapper: &Mapper) {
        let n = self.publisher.changed(mapper.tree());
        self.publish(n);
    }

    fn idle(&mut self, mapper: &Mapper) {
        let n = self.publisher.flush(mapper.tree());
        self.publish(n);
        self.maybe_snapshot(mapper.tree());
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

/// `dir/name` whole or not at all: written to a temp file beside it, then renamed.
fn write_atomically(
    dir: &Path,
    name: &str,
    write: &dyn Fn(&Path) -> CloudResult<()>,
) -> CloudResult<()> {
    let tmp = dir.join(format!(".partial-{name}"));
    write(&tmp)?;
    std::fs::rename(&tmp, dir.join(name))
        .map_err(|e| CloudError::Internal(format!("{}: {e}", dir.join(name).display())))
}

/// map.ply, map.ot, map.png and map.semlink, each whole or not at all.
fn write_map_files(map: &SemanticOctree, dir: &Path) -> CloudResult<()> {
    let atomic =
        |name: &str, write: &dyn Fn(&Path) -> CloudResult<()>| write_atomically(dir, name, write);
    atomic("map.ply", &|p| map.write_ply(p).map(|_| ()))?;
    atomic("map.ot", &|p| map.write_color_ot(p))?;
    atomic("map.png", &|p| {
        map.write_top_down_png(p, &live_render(map)).map(|_| ())
    })?;
    atomic("map.semlink", &|p| map.save(p))
}
