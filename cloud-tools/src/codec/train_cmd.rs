//! `semlink-cloud train`: trains a codec (ours, the no-attention ablation, VQ-VAE or
//! Deep-JSCC) on colour images — by default the 7-Scenes frames and the photos, never the
//! TUM test sequence — and writes a model directory: weights, the edge half as ONNX
//! (VQ models), and the manifest with the architecture, training data and held-out PSNR.

use std::path::PathBuf;

use semlink_nn::codec::distill::Teacher;
use semlink_nn::codec::images::{image_files, ImageSet};
use semlink_nn::codec::train::{evaluate, train, CodecTrainConfig};
use semlink_nn::codec::{CodecConfig, CodecKind, CodecNet};
use serde::Serialize;

use super::export::edge_onnx;
use semlink_cloud::codec::model_dir::{save_weights, write_manifest, ENCODER_FILE, WEIGHTS_FILE};
use semlink_cloud::{CloudError, CloudResult};

#[derive(Debug, Clone, clap::Args)]
pub struct TrainCodecArgs {
    /// Directories of training images (searched recursively for JPEG/PNG).
    #[arg(long, num_args = 1.., default_values = ["../shared/data/7scenes_redkitchen_even/rgb", "../shared/data/photos"])]
    pub data: Vec<PathBuf>,
    /// Every N-th image is held out for the validation PSNR.
    #[arg(long, default_value_t = 25)]
    pub holdout_every: usize,
    /// Working directory: curves.csv, loss.png, psnr.png, checkpoints.
    #[arg(long)]
    pub out: PathBuf,
    /// Where the finished model goes.
    #[arg(long)]
    pub model_out: PathBuf,
    #[arg(long, value_enum, default_value = "semantic")]
    pub kind: CodecKind,
    /// The ablation: ours without the SNR attention modules.
    #[arg(long)]
    pub no_attention: bool,
    /// K: codebook vectors.
    #[arg(long, default_value_t = 256)]
    pub codebook_size: i64,
    /// D: embedding size.
    #[arg(long, default_value_t = 64)]
    pub code_dim: i64,
    /// 16 or 8.
    #[arg(long, default_value_t = 16)]
    pub downsample: i64,
    /// Channels after conv1, conv2, the first residual block.
    #[arg(long, value_delimiter = ',', default_values_t = [16, 32, 64])]
    pub widths: Vec<i64>,
    /// The edge encoder's widths when narrower than the decoder's (`--widths`).
    #[arg(long, value_delimiter = ',')]
    pub encoder_widths: Option<Vec<i64>>,
    /// conv1's kernel, 3 or 5 (3: a cheaper edge encoder); 4: a 4x4 stride-4
    /// patch stem with a 1x1 conv2, the cheapest edge encoder.
    #[arg(long, default_value_t = 5)]
    pub stem_kernel: i64,
    /// Real channel symbols per code position (analog path).
    #[arg(long, default_value_t = 8)]
    pub channel_symbols: i64,
    #[arg(long, default_value_t = 3000)]
    pub iterations: usize,
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    #[arg(long, default_value_t = 128)]
    pub crop: i64,
    #[arg(long, default_value_t = 2e-3)]
    pub learning_rate: f64,
    /// Continue from the checkpoint in --out.
    #[arg(long)]
    pub resume: bool,
    /// Fine-tune: start from this codec model directory (its architecture; the
    /// architecture flags are then ignored), e.g. on the runs `serve` recorded:
    /// `--init models/codec/<id> --data OUT/<robot>/run-*`.
    #[arg(long, conflicts_with = "resume")]
    pub init: Option<PathBuf>,
    /// A smaller edge encoder for this model directory's codec: its architecture
    /// with `--encoder-widths` and `--stem-kernel` (the other architecture flags
    /// are ignored), every variable the two share starts from this model, and the
    /// encoder first learns this model's embeddings for `--distill-iterations`.
    #[arg(long, conflicts_with = "init")]
    pub distill_from: Option<PathBuf>,
    #[arg(long, default_value_t = 2000, requires = "distill_from")]
    pub distill_iterations: usize,
    /// libtorch threads (1 is faster than 2 on these machines).
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
pub struct TrainCodecReport {
    pub model_id: String,
    pub model_dir: String,
    pub train_images: usize,
    pub val_images: usize,
    pub iterations: usize,
    pub seconds: f64,
    /// Held-out PSNR at 0, 10 and 20 dB SNR on the family's paths.
    pub val_psnr_db: serde_json::Value,
    pub codebook_usage: Option<f64>,
    /// With `--init`: the model started from, and its PSNR on the same held-out frames.
    pub init_model_id: Option<String>,
    pub init_val_psnr_db: Option<serde_json::Value>,
}

/// Held-out PSNR at 0, 10 and 20 dB SNR on each of the family's paths, and codebook use.
fn held_out(
    net: &CodecNet,
    model: &CodecConfig,
    val: &ImageSet,
) -> CloudResult<(serde_json::Value, Option<f64>)> {
    let mut val_psnr = serde_json::Map::new();
    let mut usage = None;
    for &path in CodecNet::paths(model) {
        let mut by_snr = serde_json::Map::new();
        for snr in [0.0, 10.0, 20.0] {
            let (p, u) = evaluate(net, val, snr, path)?;
            usage = usage.or(u);
            by_snr.insert(format!("{snr}"), serde_json::json!(p));
        }
        val_psnr.insert(format!("{path:?}").to_lowercase(), by_snr.into());
    }
    Ok((val_psnr.into(), usage))
}

/// The test sequence must never be trained on.
const TEST_SET: &str = "tum_fr1_rpy_head";

pub fn train_codec(args: &TrainCodecArgs, progress: bool) -> CloudResult<TrainCodecReport> {
    let internal = CloudError::Internal;
    for d in &args.data {
        let canon = d.canonicalize().unwrap_or_else(|_| d.clone());
        if [d, &canon]
            .iter()
            .any(|p| p.to_string_lossy().contains(TEST_SET))
        {
            return Err(internal(format!(
                "{}: {TEST_SET} is the test set; it is never trained on",
                d.display()
            )));
        }
    }
    let [w1, w2, w3] = args.widths[..] else {
        return Err(internal("--widths takes three numbers".into()));
    };
    let init = args
        .init
        .as_deref()
        .map(semlink_cloud::codec::model_dir::CodecModel::load)
        .transpose()?;
    let teacher = args
        .distill_from
        .as_deref()
        .map(semlink_cloud::codec::model_dir::CodecModel::load)
        .transpose()?;
    let encoder_widths = match args.encoder_widths.as_deref() {
        None => None,
        Some(&[a, b, c]) => Some([a, b, c]),
        Some(_) => return Err(internal("--encoder-widths takes three numbers".into())),
    };
    let model = match (&init, &teacher) {
        (Some(m), _) => m.details.config,
        (None, Some(t)) => CodecConfig {
            encoder_widths,
            stem_kernel: args.stem_kernel,
            ..t.details.config
        },
        (None, None) => CodecConfig {
            kind: args.kind,
            widths: [w1, w2, w3],
            encoder_widths,
            code_dim: args.code_dim,
            codebook_size: args.codebook_size,
            downsample: args.downsample,
            channel_symbols: args.channel_symbols,
            attention: !args.no_attention,
            stem_kernel: args.stem_kernel,
        },
    };
    model.validate().map_err(internal)?;
    if args.batch == 0 || args.iterations == 0 || args.holdout_every < 2 || args.crop < 32 {
        return Err(internal(
            "--batch and --iterations must be > 0, --holdout-every >= 2, --crop >= 32".into(),
        ));
    }
    tch::set_num_threads(args.threads.max(1));
    for dir in [&args.out, &args.model_out] {
        std::fs::create_dir_all(dir)
            .map_err(|e| internal(format!("creating {}: {e}", dir.display())))?;
    }
    let mut files = Vec::new();
    for d in &args.data {
        files.extend(image_files(d)?);
    }
    let (val_files, train_files): (Vec<_>, Vec<_>) = files
        .into_iter()
        .enumerate()
        .partition(|(i, _)| i % args.holdout_every == 0);
    let strip = |v: Vec<(usize, PathBuf)>| v.into_iter().map(|(_, f)| f).collect::<Vec<_>>();
    let (train_files, val_files) = (strip(train_files), strip(val_files));
    let bar = |what: &str| crate::segment::train_cmd::training_bar(progress, 0, what);
    let loading = bar("images loaded");
    let train_set = ImageSet::load(&train_files, args.crop as u32, &loading)?;
    let val_set = ImageSet::load(&val_files, 32, &loading)?;
    loading.finish_and_clear();
    let before = match &init {
        Some(m) => Some(held_out(&m.net, &model, &val_set)?.0),
        None => None,
    };
    let cfg = CodecTrainConfig {
        model,
        iterations: args.iterations,
        batch: args.batch,
        crop: args.crop,
        learning_rate: args.learning_rate,
        eval_every: (args.iterations / 12).max(1),
        init_weights: init.as_ref().map(|m| m.dir.join(&m.details.weights_file)),
        teacher: teacher.as_ref().map(|m| Teacher {
            model: m.details.config,
            weights: m.dir.join(&m.details.weights_file),
            iterations: args.distill_iterations.min(args.iterations),
        }),
        ..CodecTrainConfig::default()
    };
    let started = std::time::Instant::now();
    let training = bar("iterations");
    let (vs, net, curve) = train(
        &train_set,
        &val_set,
        &cfg,
        &args.out,
        args.resume,
        &training,
    )?;
    training.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();

    let (val_psnr, usage) = held_out(&net, &model, &val_set)?;
    let architecture = match (model.kind, model.attention) {
        (CodecKind::Semantic, true) => "semvq",
        (CodecKind::Semantic, false) => "semvq-noatt",
        (CodecKind::VqVae, _) => "vqvae",
        (CodecKind::DeepJscc, _) => "deepjscc",
    };
    save_weights(&args.model_out, &vs)?;
    // VQ models' edge half goes to the robot as ONNX; Deep-JSCC runs only in the
    // evaluation harness, its weights standing for the encoder file.
    let encoder_file = match &net {
        CodecNet::Vq(m) => {
            let onnx = edge_onnx(m)?;
            let path = args.model_out.join(ENCODER_FILE);
            std::fs::write(&path, onnx)
                .map_err(|e| internal(format!("{}: {e}", path.display())))?;
            ENCODER_FILE
        }
        CodecNet::DeepJscc(_) => WEIGHTS_FILE,
    };
    let mut extra = serde_json::Map::new();
    extra.insert(
        "training".into(),
        serde_json::json!({
            "data": args.data.iter().map(|d| d.display().to_string()).collect::<Vec<_>>(),
            "images": train_set.len(),
            "held_out_images": val_set.len(),
            "iterations": cfg.iterations,
            "batch": cfg.batch,
            "crop": cfg.crop,
            "learning_rate": cfg.learning_rate,
            "snr_range_db": cfg.snr_range_db,
            "seconds": seconds,
            "final_loss": curve.last().map(|p| p.loss),
            "init_model": init.as_ref().map(|m| m.manifest.model_id.clone()),
            "distilled_from": teacher.as_ref().map(|m| m.manifest.model_id.clone()),
            "distill_iterations": cfg.teacher.as_ref().map(|t| t.iterations),
        }),
    );
    extra.insert(
        "held_out".into(),
        serde_json::json!({
            "psnr_db": val_psnr.clone(),
            "codebook_usage": usage,
            "init_model_psnr_db": before.clone(),
        }),
    );
    let manifest = write_manifest(&args.model_out, model, encoder_file, architecture, extra)?;
    Ok(TrainCodecReport {
        model_id: manifest.model_id,
        model_dir: args.model_out.display().to_string(),
        train_images: train_set.len(),
        val_images: val_set.len(),
        iterations: cfg.iterations,
        seconds,
        val_psnr_db: val_psnr,
        codebook_usage: usage,
        init_model_id: init.as_ref().map(|m| m.manifest.model_id.clone()),
        init_val_psnr_db: before,
    })
}
