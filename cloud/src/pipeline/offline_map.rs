//! `semlink-cloud map`: a recorded dump through the three mapping threads (localization,
//! segmentation, mapping) offline, writing the map as `.ot`, PLY, PNG and a resumable file.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

use serde::Serialize;

use semlink_rgbd::tum::TumDump;

use super::mapping::{MappingResult, NoObserver};
use super::replay::{
    frame_bar, percentile, spawn_paced_decoder, ColourPath, H264Args, LearnedArgs, Pace, Speed,
    TrackCodec,
};
use super::skip_queue::{SkipQueue, DEFAULT_SKIP_QUEUE_FRAMES};
use super::stages::{self, MapStage, NoPoses, Poses, Segmentation, SkipPolicy};
use crate::fuse::{Mapper, MapperConfig};
use crate::localize::evaluate::{evaluate, TrajectoryError, DEFAULT_MAX_DIFF_NS};
use crate::localize::trajectory::{write_tum, StampedPose};
use crate::localize::TrackerConfig;
use crate::octree::{
    InsertConfig, Palette, RenderConfig, SemanticMapConfig, SemanticOctree, UpAxis,
};
use crate::segment::SegmenterChoice;
use crate::{CloudError, CloudResult};

use super::map_eval::{evaluate_labels, LabelEvaluation};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseChoice {
    /// The localization thread's poses (loop closure moves the map).
    Track,
    /// The dump's groundtruth.txt.
    Groundtruth,
}

#[derive(Debug, Clone, clap::Args)]
pub struct MapArgs {
    #[arg(long)]
    pub dump: PathBuf,
    /// Output directory: map.ot, map.ply, map.png, map.semlink, trajectory.txt, report.json.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "jpeg")]
    pub codec: TrackCodec,
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
    #[command(flatten)]
    pub learned: LearnedArgs,
    #[command(flatten)]
    pub h264: H264Args,
    /// `recorded`: frames arrive at the recorded rate, as from a live robot, so the update
    /// time is what a robot sees; `fast`: as fast as the threads go (queueing included).
    #[arg(long, value_enum, default_value = "recorded")]
    pub pace: Pace,
    /// Replay speed with `--pace recorded` (0.5: half the recorded frame rate).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    #[arg(long, value_enum, default_value = "track")]
    pub poses: PoseChoice,
    #[command(flatten)]
    pub model: SegmenterChoice,
    #[arg(long, default_value_t = 0.05)]
    pub resolution_m: f64,
    /// Depth readings farther than this are not mapped.
    #[arg(long, default_value_t = 4.0)]
    pub max_depth_m: f64,
    /// Skip ray casting of free space (faster; the map then only ever gains occupancy).
    #[arg(long)]
    pub no_free_space: bool,
    /// Continue a map saved by an earlier run (map.semlink).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Only the first N frames.
    #[arg(long)]
    pub frames: Option<usize>,
    /// World axis pointing up, for the top-down render: the localizer's world is the first
    /// camera's frame (y down), the simulator's and TUM's ground truth have z up.
    #[arg(long, value_enum)]
    pub up: Option<UpArg>,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum UpArg {
    Z,
    NegY,
}

#[derive(Debug, Serialize)]
pub struct MapReport {
    pub dump: String,
    pub frames: usize,
    pub mapped_frames: usize,
    /// Frames tracked but left out of the map because segmentation was behind
    /// (`--pace recorded` only).
    pub frames_not_segmented: usize,
    pub pace: Pace,
    pub speed: f64,
    /// Frame received (decoded) → its points in the map.
    pub update_ms_median: f64,
    pub update_ms_p95: f64,
    pub segment_ms_median: f64,
    /// Frame received → labelled scan ready (the rest of the update waits for its pose).
    pub labelled_ms_median: f64,
    pub insert_ms_median: f64,
    pub points_inserted: usize,
    /// Cells updated as free by ray casting, over all frames.
    pub free_cell_updates: usize,
    pub leaves: usize,
    pub occupied_leaves: usize,
    pub memory_bytes: usize,
    pub rebuilds_after_loop_closure: usize,
    /// Frames those corrections re-inserted (from the last checkpoint before the
    /// first moved frame), and what rebuilding the whole map each time would have.
    pub reinserted_frames: usize,
    pub full_rebuild_frames: usize,
    /// Time spent in those corrections, all together.
    pub correction_ms_total: f64,
    pub loops_closed: usize,
    pub trajectory_error: Option<TrajectoryError>,
    /// When the dump carries labels (the simulator's): segmentation and map accuracy.
    pub labels: Option<LabelEvaluation>,
    pub files: Vec<String>,
}

pub fn map_dump(args: &MapArgs, progress: bool) -> CloudResult<MapReport> {
    if !(0.01..=100.0).contains(&args.speed) {
        return Err(CloudError::Internal(
            "--speed must be within 0.01..100".into(),
        ));
    }
    if !(0.005..=1.0).contains(&args.resolution_m) {
        return Err(CloudError::Internal(
            "--resolution-m must be within 0.005..1".into(),
        ));
    }
    let dump = TumDump::open(&args.dump)?;
    let intrinsics = dump.intrinsics().cloned().ok_or_else(|| {
        CloudError::Internal(format!(
            "{}: no camera.txt / intrinsics",
            args.dump.display()
        ))
    })?;
    let groundtruth: Option<Vec<StampedPose>> = dump
        .groundtruth()
        .map(|gt| gt.iter().map(StampedPose::from).collect());
    let n = args.frames.unwrap_or(dump.len()).min(dump.len());
    let segmenter = args.model.load()?;
    let classes = segmenter.classes().clone();
    let mut map_cfg = SemanticMapConfig::new(args.resolution_m, classes.len());
    map_cfg.palette = Some(Palette::new(classes.colors()));
    let insert = InsertConfig {
        free_space: !args.no_free_space,
        max_range_m: Some(args.max_depth_m),
        threads: 1,
    };
    let cfg = MapperConfig {
        map: map_cfg,
        insert,
        keep_scans: args.poses == PoseChoice::Track,
    };
    let mapper = match &args.resume {
        Some(path) => {
            let tree = SemanticOctree::load(path)?;
            if tree.n_classes() != classes.len() {
                return Err(CloudError::Internal(format!(
                    "{} holds {} classes, the segmenter gives {}",
                    path.display(),
                    tree.n_classes(),
                    classes.len()
                )));
            }
            Mapper::with_tree(cfg, tree)
        }
        None => Mapper::new(cfg)?,
    };
    std::fs::create_dir_all(&args.out)
        .map_err(|e| CloudError::Internal(format!("creating {}: {e}", args.out.display())))?;

    let poses = match args.poses {
        PoseChoice::Track => Poses::Tracked {
            tracker: TrackerConfig::default(),
            queue: 4,
        },
        PoseChoice::Groundtruth => {
            let gt = groundtruth.clone().ok_or_else(|| {
                CloudError::Internal(format!(
                    "{}: no groundtruth.txt for --poses groundtruth",
                    args.dump.display()
                ))
            })?;
            Poses::Given(associate_poses(&dump, &gt))
        }
    };
    let not_segmented = Arc::new(AtomicUsize::new(0));
    let shared = Arc::new(Mutex::new(mapper));
    let map = MapStage {
        segmentation: Segmentation::Own(segmenter),
        mapper: Arc::clone(&shared),
        queue: Arc::new(SkipQueue::new(DEFAULT_SKIP_QUEUE_FRAMES)),
        // As frames come from a robot: every frame is tracked, but when segmentation
        // is behind, frames are skipped by the live service's policy rather than
        // queued (bounded latency). As fast as the threads go: every frame.
        policy: match args.pace {
            Pace::Recorded => SkipPolicy::KeyframesFirst,
            Pace::Fast => SkipPolicy::EveryFrame,
        },
        max_depth_m: args.max_depth_m,
        resolution_m: args.resolution_m,
        observer: Box::new(NoObserver),
        on_skip: Box::new({
            let skipped = Arc::clone(&not_segmented);
            move |n| {
                skipped.fetch_add(n, Ordering::Relaxed);
            }
        }),
        background: false,
        keep_frames: true,
    };
    let (input, stages) = stages::start(poses, Some(map), NoPoses)?;
    let bar = frame_bar(progress, n, "decoded");
    let bar_feed = bar.clone();
    let intrinsics_feed = intrinsics.clone();
    let colour = ColourPath::new(args.codec, args.jpeg_quality, &args.learned, &args.h264)?;
    let decoder = spawn_paced_decoder(
        dump,
        colour,
        (0..n).collect(),
        (args.pace, Speed(args.speed)),
        move |frame| {
            if let Some(b) = &bar_feed {
                b.inc(1);
            }
            input.feed(frame, &intrinsics_feed, Instant::now()).is_ok()
        },
    )?;
    let unreadable = decoder
        .join()
        .map_err(|_| CloudError::Internal("the decode thread panicked".into()))??;
    let run = stages
        .join()?
        .mapping
        .ok_or_else(|| CloudError::Internal("the map stage did not run".into()))?;
    let mapper = Arc::try_unwrap(shared)
        .map_err(|_| CloudError::Internal("the map is still shared".into()))?
        .into_inner()
        .unwrap_or_else(PoisonError::into_inner);
    let result = MappingResult { mapper, run };
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if !unreadable.is_empty() {
        tracing::warn!(frames = unreadable.len(), "unreadable frames skipped");
    }
    let skipped = not_segmented.load(Ordering::Relaxed);
    finish(
        args,
        result,
        groundtruth.as_deref(),
        &intrinsics,
        &classes,
        (n, skipped),
    )
}

/// Ground-truth pose per associated frame: the nearest within 20 ms (TUM's is 100 Hz).
fn associate_poses(dump: &TumDump, gt: &[StampedPose]) -> Vec<StampedPose> {
    dump.associated_stamps()
        .iter()
        .filter_map(|&(rgb, _)| {
            let i = gt.partition_point(|p| p.stamp_ns < rgb);
            [i.checked_sub(1), Some(i)]
                .into_iter()
                .flatten()
                .filter_map(|j| gt.get(j))
                .min_by_key(|p| p.stamp_ns.abs_diff(rgb))
                .filter(|p| p.stamp_ns.abs_diff(rgb) <= DEFAULT_MAX_DIFF_NS)
                .map(|p| StampedPose {
                    stamp_ns: rgb,
                    world_from_camera: p.world_from_camera,
                })
        })
        .collect()
}

fn finish(
    args: &MapArgs,
    result: MappingResult,
    groundtruth: Option<&[StampedPose]>,
    intrinsics: &semlink_proto::Intrinsics,
    classes: &semlink_nn::classes::ClassList,
    (n, not_segmented): (usize, usize),
) -> CloudResult<MapReport> {
    let map = result.mapper.tree();
    let out = &args.out;
    let mut files = Vec::new();
    let mut file = |name: &str| -> PathBuf {
        files.push(name.to_string());
        out.join(name)
    };
    map.write_color_ot(&file("map.ot"))?;
    map.write_ply(&file("map.ply"))?;
    let up = match (args.up, args.poses) {
        (Some(UpArg::Z), _) | (None, PoseChoice::Groundtruth) => UpAxis::Z,
        (Some(UpArg::NegY), _) | (None, PoseChoice::Track) => UpAxis::NegY,
    };
    let render = RenderConfig {
        up,
        // Four pixels per voxel: a room is a picture, not a thumbnail.
        metres_per_pixel: Some(map.resolution_m() / 4.0),
        ..RenderConfig::default()
    };
    map.write_top_down_png(&file("map.png"), &render)?;
    map.save(&file("map.semlink"))?;
    let trajectory: Vec<StampedPose> = match &result.run.trajectory {
        Some(t) => t.clone(),
        None => result
            .run
            .frames
            .iter()
            .filter_map(|f| {
                f.world_from_camera.map(|w| StampedPose {
                    stamp_ns: f.stamp_ns,
                    world_from_camera: w,
                })
            })
            .collect(),
    };
    write_tum(
        &file("trajectory.txt"),
        &trajectory,
        &format!("semlink-cloud map {}", args.dump.display()),
    )?;
    let trajectory_error = match (args.poses, groundtruth) {
        (PoseChoice::Track, Some(gt)) => Some(evaluate(gt, &trajectory, DEFAULT_MAX_DIFF_NS)),
        _ => None,
    };
    let labels = if args
        .dump
        .join(semlink_nn::segment::dataset::LABEL_INDEX)
        .exists()
    {
        Some(evaluate_labels(
            &args.dump,
            &result,
            intrinsics,
            groundtruth,
            classes,
            args.max_depth_m,
        )?)
    } else {
        None
    };
    let mut update: Vec<f64> = result
        .run
        .frames
        .iter()
        .filter_map(|f| f.update_ms)
        .collect();
    let mut segment: Vec<f64> = result.run.frames.iter().map(|f| f.segment_ms).collect();
    let mut labelled: Vec<f64> = result
        .run
        .frames
        .iter()
        .map(|f| f.labelled_after_ms)
        .collect();
    let mut insert: Vec<f64> = result
        .run
        .frames
        .iter()
        .filter(|f| f.update_ms.is_some())
        .map(|f| f.update.stats.total_s() * 1e3)
        .collect();
    for v in [&mut update, &mut segment, &mut labelled, &mut insert] {
        v.sort_by(f64::total_cmp);
    }
    let report = MapReport {
        dump: args.dump.display().to_string(),
        frames: n,
        mapped_frames: update.len(),
        frames_not_segmented: not_segmented,
        pace: args.pace,
        speed: args.speed,
        update_ms_median: percentile(&update, 0.5),
        update_ms_p95: percentile(&update, 0.95),
        segment_ms_median: percentile(&segment, 0.5),
        labelled_ms_median: percentile(&labelled, 0.5),
        insert_ms_median: percentile(&insert, 0.5),
        points_inserted: result.run.frames.iter().map(|f| f.update.points).sum(),
        free_cell_updates: result
            .run
            .frames
            .iter()
            .map(|f| f.update.stats.free_cells)
            .sum(),
        leaves: map.leaves().count(),
        occupied_leaves: map.occupied_leaves().count(),
        memory_bytes: map.memory_bytes(),
        rebuilds_after_loop_closure: result.mapper.rebuilds(),
        reinserted_frames: result.mapper.reinserted_frames(),
        full_rebuild_frames: result.mapper.full_rebuild_frames(),
        correction_ms_total: result.mapper.correction_seconds() * 1e3,
        loops_closed: result.run.loops_closed,
        trajectory_error,
        labels,
        files,
    };
    let path = out.join("report.json");
    let text =
        serde_json::to_string_pretty(&report).map_err(|e| CloudError::Internal(e.to_string()))?;
    std::fs::write(&path, text)
        .map_err(|e| CloudError::Internal(format!("writing {}: {e}", path.display())))?;
    Ok(report)
}

impl MapReport {
    pub fn table(&self) -> String {
        let mut s = format!(
            "{}: {} frames, {} mapped ({} left out: segmentation behind), {} points in {} leaves ({} occupied), {:.1} MB\n\
             mapping update (frame received → in the map): median {:.1} ms, p95 {:.1} ms\n\
             segmentation median {:.1} ms, octree insertion median {:.1} ms\n\
             loops closed {}, map corrections {} ({} frames re-fused, {} by full rebuilds; {:.0} ms)\n",
            self.dump,
            self.frames,
            self.mapped_frames,
            self.frames_not_segmented,
            self.points_inserted,
            self.leaves,
            self.occupied_leaves,
            self.memory_bytes as f64 / 1e6,
            self.update_ms_median,
            self.update_ms_p95,
            self.segment_ms_median,
            self.insert_ms_median,
            self.loops_closed,
            self.rebuilds_after_loop_closure,
            self.reinserted_frames,
            self.full_rebuild_frames,
            self.correction_ms_total,
        );
        if let Some(e) = &self.trajectory_error {
            s.push_str(&e.table());
        }
        if let Some(l) = &self.labels {
            s.push_str(&l.table());
        }
        s.push_str(&format!("written: {}\n", self.files.join(", ")));
        s
    }
}
