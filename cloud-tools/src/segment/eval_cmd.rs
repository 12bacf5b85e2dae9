//! `semlink-cloud eval-seg`: a segmenter's per-class IoU and mIoU on labelled dumps, on the
//! frames as the cloud decodes them.

use std::path::PathBuf;

use semlink_nn::segment::dataset::{label_index, load_label};
use semlink_nn::segment::{ConfusionMatrix, SegmentationReport};
use semlink_rgbd::tum::TumDump;

use semlink_cloud::pipeline::replay::{
    frame_bar, percentile, ColourPath, H264Args, LearnedArgs, TrackCodec,
};
use semlink_cloud::segment::SegmenterChoice;
use semlink_cloud::{CloudError, CloudResult};

#[derive(Debug, Clone, clap::Args)]
pub struct EvalSegArgs {
    /// Labelled dumps (with label.txt), held out from training.
    #[arg(long, required = true, num_args = 1..)]
    pub dump: Vec<PathBuf>,
    #[command(flatten)]
    pub model: SegmenterChoice,
    #[arg(long, value_enum, default_value = "raw")]
    pub codec: TrackCodec,
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
    #[command(flatten)]
    pub learned: LearnedArgs,
    #[command(flatten)]
    pub h264: H264Args,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, serde::Serialize)]
pub struct EvalSegReport {
    pub frames: usize,
    pub segment_ms_median: f64,
    #[serde(flatten)]
    pub report: SegmentationReport,
}

pub fn eval_seg(args: &EvalSegArgs, progress: bool) -> CloudResult<EvalSegReport> {
    let segmenter = args.model.load()?;
    let mut confusion = ConfusionMatrix::new(segmenter.classes().len());
    let mut times = Vec::new();
    for dir in &args.dump {
        let dump = TumDump::open(dir)?;
        let labels = label_index(dir)?;
        let scale = dump.intrinsics().map_or(5000.0, |k| k.depth_scale as f32);
        let mut colour = ColourPath::new(args.codec, args.jpeg_quality, &args.learned, &args.h264)?;
        let bar = frame_bar(progress, dump.len(), "segmented");
        for i in 0..dump.len() {
            let mut frame = dump.load(i)?;
            colour.apply(&mut frame)?;
            let file = labels.get(&frame.rgb_stamp_ns).ok_or_else(|| {
                CloudError::Internal(format!("{}: no label for frame {i}", dir.display()))
            })?;
            let truth = load_label(&dir.join(file), frame.width(), frame.height())?;
            let started = std::time::Instant::now();
            let map = segmenter.segment(
                &frame.rgb,
                Some((&frame.depth, scale)),
                frame.width(),
                frame.height(),
            )?;
            times.push(started.elapsed().as_secs_f64() * 1e3);
            confusion.add(truth.as_raw(), &map.labels());
            if let Some(b) = &bar {
                b.inc(1);
            }
        }
        if let Some(b) = bar {
            b.finish_and_clear();
        }
    }
    times.sort_by(f64::total_cmp);
    Ok(EvalSegReport {
        frames: times.len(),
        segment_ms_median: percentile(&times, 0.5),
        report: confusion.report(segmenter.classes()),
    })
}
