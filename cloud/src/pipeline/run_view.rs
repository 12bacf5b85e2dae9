//! What the HTTP API shows of a run while it streams and after: per-stage counts,
//! mapping lag, the trajectory so far, the live map (shared with its mapping thread)
//! and its feed. The run's threads write it; readers take consistent copies.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::SystemTime;

use serde::Serialize;

use super::map_feed::MapFeed;
use super::mapping::SharedMapper;
use super::replay::percentile;
use super::skip_queue::SkipQueue;
use crate::localize::trajectory::StampedPose;
use crate::metrics::Metrics;
use crate::segment::SegmentInput;

/// Mapping lags and tracking times kept for the percentiles: the last this many frames.
pub const LAG_WINDOW: usize = 1024;

/// The last [`LAG_WINDOW`] values of a per-frame time, for its percentiles.
#[derive(Default)]
pub struct Recent(Mutex<VecDeque<f64>>);

impl Recent {
    pub fn push(&self, v: f64) {
        let mut q = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        if q.len() == LAG_WINDOW {
            q.pop_front();
        }
        q.push_back(v);
    }

    /// Median and 95th percentile (nearest rank); `None` before the first value.
    pub fn p50_p95(&self) -> (Option<f64>, Option<f64>) {
        let mut v: Vec<f64> = self
            .0
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .iter()
            .copied()
            .collect();
        if v.is_empty() {
            return (None, None);
        }
        v.sort_by(f64::total_cmp);
        (Some(percentile(&v, 0.5)), Some(percentile(&v, 0.95)))
    }
}

#[derive(Debug, Default)]
pub struct StageCounts {
    /// Frames stored (acknowledged OK).
    pub received: AtomicU64,
    pub tracked: AtomicU64,
    pub lost: AtomicU64,
    pub keyframes: AtomicU64,
    pub segmented: AtomicU64,
    /// Frames whose points are in the map.
    pub fused: AtomicU64,
    /// Stored frames the edge sent late, from its spool.
    pub late: AtomicU64,
    /// Left out of segmentation while it was busy (keyframes first, then the newest).
    pub skipped_segmentation: AtomicU64,
    /// Segmented but not fused: the tracker had no pose for it.
    pub skipped_no_pose: AtomicU64,
}

/// A class of the run's segmenter, for the viewer's legend.
#[derive(Debug, Clone, Serialize)]
pub struct ClassView {
    pub id: u16,
    pub name: String,
    pub color: [u8; 3],
}

/// The live map of a run with `serve --map`.
pub struct LiveMap {
    pub mapper: SharedMapper,
    /// Frames waiting for segmentation.
    pub frames: Arc<SkipQueue<SegmentInput>>,
    pub feed: Arc<MapFeed>,
    pub classes: Vec<ClassView>,
    pub resolution_m: f64,
}

pub struct RunView {
    pub robot_id: String,
    pub run_id: u64,
    pub dir: PathBuf,
    pub started: SystemTime,
    finished: AtomicBool,
    pub counts: StageCounts,
    lags_ms: Recent,
    /// Tracking time per frame (the tracker's own measure).
    pub track_ms: Recent,
    trajectory: Mutex<Trajectory>,
    pub map: Option<LiveMap>,
    /// Whether the run is tracked (`--localize`, `--map`).
    pub localized: bool,
    pub metrics: Arc<Metrics>,
    /// Occupied voxels at the last publish.
    pub map_voxels: AtomicU64,
}

#[derive(Default)]
struct Trajectory {
    /// Bumped when the poses are replaced (the optimized trajectory at the end).
    version: u64,
    poses: Vec<StampedPose>,
}

#[derive(Debug, Serialize)]
pub struct RunSummary {
    pub robot_id: String,
    pub run_id: u64,
    pub state: &'static str,
    pub frames: u64,
    pub poses: usize,
    pub map_voxels: u64,
    pub started_unix_s: f64,
}

#[derive(Debug, Serialize)]
pub struct RunStatus {
    #[serde(flatten)]
    pub summary: RunSummary,
    pub frames_received: u64,
    pub frames_tracked: u64,
    pub frames_lost: u64,
    pub frames_segmented: u64,
    pub frames_fused: u64,
    pub frames_late: u64,
    /// Frames the tracker made keyframes.
    pub keyframes: u64,
    pub skipped: SkippedCounts,
    pub queue_depths: QueueDepths,
    pub mapping_lag_ms_p50: Option<f64>,
    pub mapping_lag_ms_p95: Option<f64>,
    pub tracking_ms_p50: Option<f64>,
    pub tracking_ms_p95: Option<f64>,
    pub map: Option<MapInfo>,
}

#[derive(Debug, Serialize)]
pub struct SkippedCounts {
    pub tracking: u64,
    pub segmentation: u64,
    /// Keyframes among `segmentation` (the skip policy takes keyframes first).
    pub segmentation_keyframes: u64,
    pub fusion_no_pose: u64,
}

#[derive(Debug, Serialize)]
pub struct QueueDepths {
    /// Stored but not yet tracked (waiting for, or in, the tracker).
    pub tracking: u64,
    pub segmentation: u64,
}

#[derive(Debug, Serialize)]
pub struct MapInfo {
    pub resolution_m: f64,
    pub version: u64,
    pub classes: Vec<ClassView>,
}

impl RunView {
    pub fn new(
        (robot_id, run_id): (&str, u64),
        dir: PathBuf,
        (localized, map): (bool, Option<LiveMap>),
        metrics: Arc<Metrics>,
    ) -> Self {
        Self {
            robot_id: robot_id.to_string(),
            run_id,
            dir,
            started: SystemTime::now(),
            finished: AtomicBool::new(false),
            counts: StageCounts::default(),
            lags_ms: Recent::default(),
            track_ms: Recent::default(),
            trajectory: Mutex::new(Trajectory::default()),
            map,
            localized,
            metrics,
            map_voxels: AtomicU64::new(0),
        }
    }

    pub fn is_finished(&self) -> bool {
        self.finished.load(Ordering::Relaxed)
    }

    pub fn finish(&self) {
        self.finished.store(true, Ordering::Relaxed);
    }

    /// Frames segmentation passed over.
    pub fn skipped_segmentation(&self, frames: usize) {
        if frames > 0 {
            let n = frames as u64;
            self.counts
                .skipped_segmentation
                .fetch_add(n, Ordering::Relaxed);
            self.metrics.stage_skip("segmentation", n);
        }
    }

    pub fn mapped(&self, lag_ms: f64) {
        self.counts.fused.fetch_add(1, Ordering::Relaxed);
        self.lags_ms.push(lag_ms);
        self.metrics.stage_time("map_lag", lag_ms * 1e-3);
    }

    pub fn push_pose(&self, pose: StampedPose) {
        self.trajectory
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .poses
            .push(pose);
    }

    /// The optimized trajectory replaces the live one (a loop closure moved it).
    pub fn replace_trajectory(&self, poses: Vec<StampedPose>) {
        let mut t = self
            .trajectory
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        t.version += 1;
        t.poses = poses;
    }

    /// The poses from index `from` on, and the trajectory's version.
    pub fn poses_since(&self, from: usize) -> (u64, Vec<StampedPose>) {
        let t = self
            .trajectory
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        (t.version, t.poses.get(from..).unwrap_or(&[]).to_vec())
    }

    pub fn queue_depths(&self) -> QueueDepths {
        let c = &self.counts;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let tracked = get(&c.tracked) + get(&c.lost);
        QueueDepths {
            tracking: if self.localized {
                get(&c.received).saturating_sub(tracked)
            } else {
                0
            },
            segmentation: self.map.as_ref().map_or(0, |m| m.frames.len() as u64),
        }
    }

    pub fn summary(&self) -> RunSummary {
        let poses = self
            .trajectory
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .poses
            .len();
        RunSummary {
            robot_id: self.robot_id.clone(),
            run_id: self.run_id,
            state: if self.is_finished() {
                "finished"
            } else {
                "live"
            },
            frames: self.counts.received.load(Ordering::Relaxed),
            poses,
            map_voxels: self.map_voxels.load(Ordering::Relaxed),
            started_unix_s: self
                .started
                .duration_since(SystemTime::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
        }
    }

    pub fn status(&self) -> RunStatus {
        let c = &self.counts;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let (p50, p95) = self.lags_ms.p50_p95();
        let (track_p50, track_p95) = self.track_ms.p50_p95();
        RunStatus {
            summary: self.summary(),
            frames_received: get(&c.received),
            frames_tracked: get(&c.tracked),
            frames_lost: get(&c.lost),
            frames_segmented: get(&c.segmented),
            frames_fused: get(&c.fused),
            frames_late: get(&c.late),
            keyframes: get(&c.keyframes),
            skipped: SkippedCounts {
                // The tracker sees every stored frame: the worker waits for it.
                tracking: 0,
                segmentation: get(&c.skipped_segmentation),
                segmentation_keyframes: self
                    .map
                    .as_ref()
                    .map_or(0, |m| m.frames.skipped_keyframes()),
                fusion_no_pose: get(&c.skipped_no_pose),
            },
            queue_depths: self.queue_depths(),
            mapping_lag_ms_p50: p50,
            mapping_lag_ms_p95: p95,
            tracking_ms_p50: track_p50,
            tracking_ms_p95: track_p95,
            map: self.map.as_ref().map(|m| MapInfo {
                resolution_m: m.resolution_m,
                version: m.feed.version(),
                classes: m.classes.clone(),
            }),
        }
    }
}
