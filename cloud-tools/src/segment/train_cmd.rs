//! `semlink-cloud train-seg`: trains the segmentation net on labelled dumps (the
//! simulator's), evaluates it on held-out dumps and writes a model directory with its
//! manifest (classes, training data, mIoU, SHA-256).

use std::path::{Path, PathBuf};

use semlink_nn::segment::dataset::LabelledFrames;
use semlink_nn::segment::train::{evaluate, train, TrainConfig, TrainStart};
use semlink_nn::segment::{SegModelManifest, SegmentationReport};
use semlink_proto::manifest::sha256_hex;
use serde::Serialize;

use semlink_cloud::{CloudError, CloudResult};

#[derive(Debug, Clone, clap::Args)]
pub struct TrainSegArgs {
    /// Labelled dumps to train on (directories with label.txt, e.g. from `semlink-sim generate-set`).
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Held-out labelled dumps for mIoU (never trained on).
    #[arg(long, required = true, num_args = 1..)]
    pub val: Vec<PathBuf>,
    /// Working directory: curves.csv, loss.png, miou.png, checkpoints.
    #[arg(long)]
    pub out: PathBuf,
    /// Where the finished model goes (manifest.json + weights.safetensors).
    #[arg(long)]
    pub model_out: PathBuf,
    #[arg(long, default_value_t = 2000)]
    pub iterations: usize,
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    #[arg(long, default_value_t = 24)]
    pub width: i64,
    #[arg(long, default_value_t = 3e-3)]
    pub learning_rate: f64,
    /// Every N-th frame of each dump.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Continue from the checkpoint in --out.
    #[arg(long, conflicts_with = "init")]
    pub resume: bool,
    /// Fine-tune: start from this model directory's weights (e.g. models/seg); its
    /// width and classes must match.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// libtorch threads.
    #[arg(long, default_value_t = 2)]
    pub threads: i32,
    #[arg(long)]
    pub json: bool,
}

/// A progress bar with a running message (loss, PSNR), hidden when `show` is false.
pub fn training_bar(show: bool, len: u64, what: &str) -> indicatif::ProgressBar {
    let b = if show {
        indicatif::ProgressBar::new(len)
    } else {
        indicatif::ProgressBar::hidden()
    };
    b.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{bar:30}} {{pos}}/{{len}} {what} {{msg}} eta {{eta}}"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b
}

/// Frames are trained and evaluated at the model's input size.
const INPUT_WIDTH: u32 = 320;
const INPUT_HEIGHT: u32 = 240;
const WEIGHTS_FILE: &str = "weights.safetensors";

#[derive(Debug, Serialize)]
pub struct TrainSegReport {
    pub model_id: String,
    pub train_frames: usize,
    pub val_frames: usize,
    pub iterations: usize,
    pub seconds: f64,
    pub final_loss: f64,
    pub evaluation: SegmentationReport,
    pub model_dir: String,
}

pub fn train_seg(args: &TrainSegArgs, progress: bool) -> CloudResult<TrainSegReport> {
    if args.batch == 0 || args.iterations == 0 || args.width < 8 || args.stride == 0 {
        return Err(CloudError::Internal(
            "--batch, --iterations, --stride must be > 0 and --width >= 8".into(),
        ));
    }
    tch::set_num_threads(args.threads.max(1));
    for dir in [&args.out, &args.model_out] {
        std::fs::create_dir_all(dir)
            .map_err(|e| CloudError::Internal(format!("creating {}: {e}", dir.display())))?;
    }
    let bar = |len: u64, what: &str| training_bar(progress, len, what);
    let loading = bar(0, "frames loaded");
    let train_set =
        LabelledFrames::load(&args.data, args.stride, INPUT_WIDTH, INPUT_HEIGHT, &loading)?;
    let val_set = LabelledFrames::load(&args.val, 1, INPUT_WIDTH, INPUT_HEIGHT, &loading)?;
    loading.finish_and_clear();
    if train_set.classes != val_set.classes {
        return Err(CloudError::Internal(
            "training and held-out dumps have different class lists".into(),
        ));
    }
    let cfg = TrainConfig {
        iterations: args.iterations,
        batch: args.batch,
        learning_rate: args.learning_rate,
        width: args.width,
        eval_every: (args.iterations / 10).max(1),
        ..TrainConfig::default()
    };
    let mut init_manifest = None;
    let init_weights = match &args.init {
        Some(dir) => {
            let m = SegModelManifest::read(dir)?;
            if m.config.width != args.width
                || m.classes
                    .iter()
                    .map(|c| &c.name)
                    .ne(train_set.classes.iter().map(|c| &c.name))
            {
                return Err(CloudError::Internal(format!(
                    "--init {}: its width {} / classes differ from --width {} and the data's classes",
                    dir.display(),
                    m.config.width,
                    args.width
                )));
            }
            let weights = m.verified_weights(dir)?;
            init_manifest = Some(m);
            Some(weights)
        }
        None => None,
    };
    let start_from = match (&init_weights, args.resume) {
        (Some(w), _) => TrainStart::From(w),
        (None, true) => TrainStart::Resume,
        (None, false) => TrainStart::Fresh,
    };
    let started = std::time::Instant::now();
    let training = bar(args.iterations as u64, "iterations");
    let (vs, net, curve) = train(&train_set, &val_set, &cfg, &args.out, start_from, &training)?;
    training.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    let evaluation = evaluate(&net, &val_set, cfg.batch)?.report(&train_set.classes);
    let weights = args.model_out.join(WEIGHTS_FILE);
    vs.save(&weights)
        .map_err(|e| CloudError::Internal(format!("saving {}: {e}", weights.display())))?;
    let bytes = std::fs::read(&weights)
        .map_err(|e| CloudError::Internal(format!("reading {}: {e}", weights.display())))?;
    let hash = sha256_hex(&bytes);
    let model_id = format!(
        "sctnet-w{}-{}c-{}",
        args.width,
        train_set.classes.len(),
        &hash[..8]
    );
    let final_loss = curve.last().map_or(f64::NAN, |p| p.loss);
    let manifest = SegModelManifest {
        model_id: model_id.clone(),
        architecture: "sctnet".into(),
        config: semlink_nn::segment::SctNetConfig {
            in_channels: 4,
            num_classes: train_set.classes.len() as i64,
            width: args.width,
        },
        input_width: INPUT_WIDTH,
        input_height: INPUT_HEIGHT,
        classes: train_set.classes.iter().cloned().collect(),
        weights_file: WEIGHTS_FILE.into(),
        weights_sha256: hash,
        weights_bytes: bytes.len() as u64,
        training: serde_json::json!({
            "data": paths(&args.data),
            "frames": train_set.len(),
            "iterations": cfg.iterations,
            "batch": cfg.batch,
            "crop": [cfg.crop_width, cfg.crop_height],
            "learning_rate": cfg.learning_rate,
            "seconds": seconds,
            "final_loss": final_loss,
            "fine_tuned_from": init_manifest.as_ref().map(|m| serde_json::json!({
                "model_id": m.model_id,
                "training": m.training,
                "evaluation": m.evaluation,
            })),
        }),
        evaluation: serde_json::json!({
            "data": paths(&args.val),
            "frames": val_set.len(),
            "miou": evaluation.miou,
            "pixel_accuracy": evaluation.pixel_accuracy,
            "iou_per_class": evaluation.iou_per_class,
        }),
    };
    manifest.write(&args.model_out)?;
    Ok(TrainSegReport {
        model_id,
        train_frames: train_set.len(),
        val_frames: val_set.len(),
        iterations: cfg.iterations,
        seconds,
        final_loss,
        evaluation,
        model_dir: args.model_out.display().to_string(),
    })
}

fn paths(p: &[PathBuf]) -> Vec<String> {
    // The parent keeps sets apart (train/seq-000 vs val/seq-000).
    p.iter()
        .map(|d| {
            let name = |q: Option<&Path>| {
                q.and_then(Path::file_name)
                    .map(|n| n.to_string_lossy().into_owned())
            };
            match (name(d.parent()), name(Some(d))) {
                (Some(a), Some(b)) => format!("{a}/{b}"),
                _ => d.display().to_string(),
            }
        })
        .collect()
}
