//! `semlink-cloud track`: a recorded dump through a colour codec (as the
//! cloud would receive it) and the localization thread, offline.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use super::error_plot::PlotEvents;
use super::localize::LocalizerEvent;
use super::registration::{open_dump, DumpCamera, RegistrationReport};
use super::replay::{frame_bar, percentile, spawn_decoder};
pub use super::replay::{ColourPath, FrameSelection, TrackCodec};
use super::stages::{self, PoseSink, Poses};
use crate::localize::evaluate::{evaluate, per_frame_errors, TrajectoryError, DEFAULT_MAX_DIFF_NS};
use crate::localize::tracker::{LostFrame, TrackState, TrackerConfig};
use crate::localize::trajectory::{write_tum, StampedPose};
use crate::{CloudError, CloudResult};

#[derive(Debug, Serialize)]
pub struct TrackReport {
    pub dump: String,
    pub codec: TrackCodec,
    /// The colour camera the frames were registered from, if any (see
    /// `--colour-registration`).
    pub colour_registration: Option<RegistrationReport>,
    /// Every `stride`-th frame of the dump was tracked.
    pub stride: usize,
    pub frames: usize,
    pub tracked: usize,
    pub depth_only: usize,
    pub relocalized: usize,
    pub lost_frames: usize,
    pub lost: Vec<LostFrame>,
    pub keyframes: usize,
    /// Map points at the end.
    pub map_points: usize,
    pub loops_closed: usize,
    pub track_ms_median: f64,
    pub track_ms_p95: f64,
    /// Against the dump's groundtruth.txt, when it has one.
    pub error: Option<TrajectoryError>,
    /// The per-frame error plot and its CSV, when asked for and there is ground truth.
    pub plot: Option<String>,
    #[serde(skip)]
    pub trajectory: Vec<StampedPose>,
}

/// What `track` does beside tracking: where the trajectory and the error plot go.
pub struct TrackOutputs {
    pub trajectory: PathBuf,
    /// Error against ground truth over time (PNG, with a CSV beside it).
    pub plot: Option<PathBuf>,
    pub progress: bool,
}

pub fn track_dump(
    dir: &Path,
    camera: &DumpCamera,
    codec: TrackCodec,
    colour: ColourPath,
    selection: FrameSelection,
    outputs: &TrackOutputs,
    cfg: TrackerConfig,
) -> CloudResult<TrackReport> {
    let (dump, colour_registration) = open_dump(dir, camera)?;
    let intrinsics = dump.intrinsics().cloned().ok_or_else(|| {
        CloudError::Internal(format!("{}: no camera.txt / intrinsics", dir.display()))
    })?;
    let indices = selection.indices(dump.len());
    let n = indices.len();
    let out = outputs.trajectory.as_path();
    let progress = outputs.progress;
    let groundtruth: Option<Vec<StampedPose>> = dump
        .groundtruth()
        .map(|gt| gt.iter().map(StampedPose::from).collect());
    let collector = TrackCollector {
        bar: frame_bar(progress, n, "tracked"),
        ..TrackCollector::default()
    };
    let poses = Poses::Tracked {
        tracker: cfg,
        queue: 4,
    };
    let (input, stages) = stages::start(poses, None, collector)?;
    // Decode on that thread while the tracker works on the previous frame.
    let feeder = spawn_decoder(dump, colour, indices, move |frame| {
        input.feed(frame, &intrinsics, Instant::now()).is_ok()
    })?;
    let unreadable = feeder
        .join()
        .map_err(|_| CloudError::Internal("the decode thread panicked".into()))??;
    let TrackCollector {
        mut times,
        states,
        events,
        finished,
        bar,
    } = stages.join()?.sink;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let Some(LocalizerEvent::Finished {
        trajectory,
        keyframes,
        mut lost,
        loops_closed,
        map_points,
    }) = finished
    else {
        return Err(CloudError::Internal(
            "the localization thread ended early".into(),
        ));
    };
    lost.extend(unreadable);
    lost.sort_by_key(|l| l.stamp_ns);
    write_tum(
        out,
        &trajectory,
        &format!("semlink-cloud track {} --codec {codec:?}", dir.display()),
    )?;
    times.sort_by(f64::total_cmp);
    let count = |s: TrackState| states.iter().filter(|&&x| x == s).count();
    let error = groundtruth
        .as_ref()
        .map(|gt| evaluate(gt, &trajectory, DEFAULT_MAX_DIFF_NS));
    let plot = match (&outputs.plot, &groundtruth) {
        (Some(path), Some(gt)) => {
            let errors = per_frame_errors(gt, &trajectory, DEFAULT_MAX_DIFF_NS);
            let title = format!("{} ({codec:?}, stride {})", dir.display(), selection.stride);
            super::error_plot::write(path, &title, &errors, &events)?;
            Some(path.display().to_string())
        }
        _ => None,
    };
    Ok(TrackReport {
        dump: dir.display().to_string(),
        codec,
        colour_registration,
        stride: selection.stride.max(1),
        frames: n,
        tracked: trajectory.len(),
        depth_only: count(TrackState::TrackedDepthOnly),
        relocalized: count(TrackState::Relocalized),
        lost_frames: lost.len(),
        lost,
        keyframes: keyframes.len(),
        map_points,
        loops_closed,
        track_ms_median: percentile(&times, 0.5),
        track_ms_p95: percentile(&times, 0.95),
        error,
        plot,
        trajectory,
    })
}

/// `track`'s view of the localizer: times, states and events per frame, the end.
#[derive(Default)]
struct TrackCollector {
    times: Vec<f64>,
    states: Vec<TrackState>,
    events: PlotEvents,
    /// The localizer's `Finished` event.
    finished: Option<LocalizerEvent>,
    bar: Option<indicatif::ProgressBar>,
}

impl PoseSink for TrackCollector {
    fn event(&mut self, event: &LocalizerEvent) {
        match event {
            LocalizerEvent::Pose(p) => {
                self.times.push(p.ms);
                self.states.push(p.state);
                self.events.note(p);
                if let Some(b) = &self.bar {
                    b.inc(1);
                }
            }
            LocalizerEvent::KeyframesMoved(_) => {}
            LocalizerEvent::Finished { .. } => self.finished = Some(event.clone()),
        }
    }
}

impl TrackReport {
    pub fn table(&self) -> String {
        let mut s = format!(
            "{} ({:?}): {} frames, {} tracked ({} depth only, {} relocalized), {} lost, {} keyframes, {} map points, {} loops closed\n\
             tracking time per frame: median {:.1} ms, p95 {:.1} ms (one core)\n",
            self.dump,
            self.codec,
            self.frames,
            self.tracked,
            self.depth_only,
            self.relocalized,
            self.lost_frames,
            self.keyframes,
            self.map_points,
            self.loops_closed,
            self.track_ms_median,
            self.track_ms_p95
        );
        if let Some(r) = &self.colour_registration {
            s.push_str(&format!(
                "colour registered to depth: {} (colour camera fx {:.1} cx {:.1} cy {:.1}, offset {:.3} {:.3} m{})\n",
                if r.applied { r.source } else { "not applied, estimate did not pay" },
                r.colour_fx,
                r.colour_cx,
                r.colour_cy,
                r.colour_offset_m[0],
                r.colour_offset_m[1],
                r.alignment_gain.map(|g| format!(", edges {g:.2}x better")).unwrap_or_default()
            ));
        }
        for l in &self.lost {
            s.push_str(&format!(
                "  lost {}: {}\n",
                semlink_rgbd::stamp::format_seconds(l.stamp_ns),
                l.why
            ));
        }
        if let Some(e) = &self.error {
            s.push_str(&e.table());
        }
        s
    }
}
