//! Rate–task curves for `eval`: what each codec's operating points do to the
//! cloud's tasks, beside their bytes and PSNR — the tracker's ATE on the test
//! dump (`track`'s pipeline) and, given labelled dumps, segmentation mIoU
//! (`eval-seg`'s), both on the frames as the cloud decodes them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::eval_cmd::{internal, RdPoint};
use crate::segment::eval_cmd::{eval_seg, EvalSegArgs};
use semlink_cloud::localize::tracker::TrackerConfig;
use semlink_cloud::pipeline::offline::{track_dump, TrackOutputs};
use semlink_cloud::pipeline::registration::DumpCamera;
use semlink_cloud::pipeline::replay::{
    ColourPath, FrameSelection, H264Args, LearnedArgs, TrackCodec,
};
use semlink_cloud::segment::SegmenterChoice;
use semlink_cloud::CloudResult;

#[derive(Debug, Clone, Serialize)]
pub struct TaskPoint {
    pub label: String,
    /// From the rate–distortion run at this operating point (`None` for raw).
    pub bytes_per_frame: Option<f64>,
    pub psnr_db: Option<f64>,
    /// `track` on the test dump, when it has ground truth.
    pub ate_rmse_m: Option<f64>,
    /// `eval-seg` on `--task-seg-dump`, when given.
    pub miou: Option<f64>,
}

/// One operating point: the codec and its setting, and its label in `rd`.
pub struct OperatingPoint {
    pub method: &'static str,
    pub label: String,
    pub codec: TrackCodec,
    pub jpeg_quality: u8,
    pub learned: LearnedArgs,
    pub h264: H264Args,
}

impl OperatingPoint {
    pub fn raw() -> Self {
        Self::of("raw", "raw".into(), TrackCodec::Raw)
    }

    pub fn jpeg(quality: u8) -> Self {
        Self {
            jpeg_quality: quality,
            ..Self::of("jpeg", format!("q{quality}"), TrackCodec::Jpeg)
        }
    }

    pub fn h264(qp: u8, keyframe_interval: u32) -> Self {
        Self {
            h264: H264Args {
                h264_qp: qp,
                keyframe_interval,
            },
            ..Self::of("h264", format!("qp{qp}"), TrackCodec::H264)
        }
    }

    /// A learned model, under the label `rd` gives it.
    pub fn learned(label: String, dir: &Path) -> Self {
        Self {
            learned: LearnedArgs {
                codec_model: Some(dir.to_path_buf()),
                ..LearnedArgs::default()
            },
            ..Self::of("ours", label, TrackCodec::Learned)
        }
    }

    /// A learned model with rate-aware code choice, under its `rd` label.
    pub fn learned_rate_aware(label: String, dir: &Path, tolerance: f32) -> Self {
        let mut p = Self::learned(label, dir);
        p.method = super::eval_cmd::RATE_AWARE;
        p.learned.rate_tolerance = tolerance;
        p
    }

    fn of(method: &'static str, label: String, codec: TrackCodec) -> Self {
        Self {
            method,
            label,
            codec,
            jpeg_quality: 90,
            learned: LearnedArgs::default(),
            h264: H264Args::default(),
        }
    }

    fn colour(&self) -> CloudResult<ColourPath> {
        ColourPath::new(self.codec, self.jpeg_quality, &self.learned, &self.h264)
    }
}

/// What the task curves run on.
pub struct TaskInputs<'a> {
    /// The test dump, tracked (ATE needs its groundtruth.txt).
    pub dump: &'a Path,
    /// Labelled dumps for mIoU; none: no mIoU.
    pub seg_dumps: &'a [PathBuf],
    pub segmenter: &'a SegmenterChoice,
    /// Each point's trajectory goes here as `<method>-<label>.txt`.
    pub out: &'a Path,
}

/// Tracks the dump (and segments the labelled ones) through every point; `tick` after each.
pub fn task_curves(
    inputs: &TaskInputs<'_>,
    points: &[OperatingPoint],
    rd: &BTreeMap<String, Vec<RdPoint>>,
    mut tick: impl FnMut(),
) -> CloudResult<BTreeMap<String, Vec<TaskPoint>>> {
    std::fs::create_dir_all(inputs.out)
        .map_err(|e| internal(format!("{}: {e}", inputs.out.display())))?;
    let mut out: BTreeMap<String, Vec<TaskPoint>> = BTreeMap::new();
    for p in points {
        let outputs = TrackOutputs {
            trajectory: inputs.out.join(format!("{}-{}.txt", p.method, p.label)),
            plot: None,
            progress: false,
        };
        let report = track_dump(
            inputs.dump,
            &DumpCamera::default(),
            p.codec,
            p.colour()?,
            FrameSelection::first(None),
            &outputs,
            TrackerConfig::default(),
        )?;
        let miou = if inputs.seg_dumps.is_empty() {
            None
        } else {
            let args = EvalSegArgs {
                dump: inputs.seg_dumps.to_vec(),
                model: inputs.segmenter.clone(),
                codec: p.codec,
                jpeg_quality: p.jpeg_quality,
                learned: p.learned.clone(),
                h264: p.h264,
                json: true,
            };
            Some(eval_seg(&args, false)?.report.miou)
        };
        let at = rd
            .get(p.method)
            .and_then(|v| v.iter().find(|r| r.label == p.label));
        out.entry(p.method.into()).or_default().push(TaskPoint {
            label: p.label.clone(),
            bytes_per_frame: at.map(|r| r.bytes_per_frame),
            psnr_db: at.map(|r| r.psnr_db),
            ate_rmse_m: report.error.map(|e| e.ate_rmse_m),
            miou,
        });
        tick();
    }
    Ok(out)
}
