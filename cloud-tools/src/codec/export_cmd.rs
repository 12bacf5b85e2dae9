//! `semlink-cloud export`: writes a trained VQ codec's edge half as `encoder.onnx` into
//! its model directory (the manifest then names it, with its SHA-256), and checks that
//! tract gives the same codeword indices as libtorch on real frames.

use std::path::PathBuf;

use semlink_encoder::runner::OnnxEncoder;
use semlink_nn::codec::{CodecKind, CodecNet};
use semlink_nn::segment::input::rgb_u8_tensor;
use semlink_rgbd::tum::TumDump;
use serde::Serialize;
use tch::{Kind, Tensor};

use super::export::edge_onnx;
use semlink_cloud::codec::model_dir::{write_manifest, CodecModel, ENCODER_FILE};
use semlink_cloud::{CloudError, CloudResult};

#[derive(Debug, Clone, clap::Args)]
pub struct ExportArgs {
    /// A codec model directory (from `semlink-cloud train`).
    #[arg(long)]
    pub model: PathBuf,
    /// Frames to compare tract's indices with libtorch's on (a TUM-layout dump).
    #[arg(long)]
    pub check_dump: Option<PathBuf>,
    #[arg(long, default_value_t = 10)]
    pub check_frames: usize,
    /// SNR the edge's attention is given for the check.
    #[arg(long, default_value_t = 10.0)]
    pub snr_db: f32,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct Parity {
    pub frames: usize,
    pub indices: usize,
    /// Share of code positions where tract and libtorch pick the same codeword.
    pub identical_share: f64,
}

#[derive(Debug, Serialize)]
pub struct ExportReport {
    pub model_id: String,
    pub encoder_file: String,
    pub encoder_bytes: u64,
    pub parity: Option<Parity>,
}

/// Indices from libtorch and from tract for the first `frames` frames of `dump`.
pub fn parity(
    model: &CodecModel,
    onnx: &[u8],
    dump: &std::path::Path,
    frames: usize,
    snr_db: f32,
) -> CloudResult<Parity> {
    let CodecNet::Vq(net) = &model.net else {
        return Err(CloudError::Internal(
            "only VQ codecs have an edge half".into(),
        ));
    };
    let dump = TumDump::open(dump).map_err(|e| CloudError::Internal(e.to_string()))?;
    let (mut same, mut total, mut n) = (0usize, 0usize, 0usize);
    let mut runner: Option<OnnxEncoder> = None;
    for i in 0..dump.len().min(frames) {
        let f = dump
            .load(i)
            .map_err(|e| CloudError::Internal(e.to_string()))?;
        let (w, h) = f.rgb.dimensions();
        if runner.as_ref().map(|r| r.input_size()) != Some((w as usize, h as usize)) {
            runner = Some(
                OnnxEncoder::from_bytes(onnx, w as usize, h as usize)
                    .map_err(|e| CloudError::Internal(format!("tract: {e}")))?,
            );
        }
        let Some(r) = &runner else { continue };
        let tract = r
            .indices(f.rgb.as_raw(), snr_db)
            .map_err(|e| CloudError::Internal(format!("tract: {e}")))?;
        let x = rgb_u8_tensor(&f.rgb).unsqueeze(0).to_kind(Kind::Float) / 255.0;
        let torch = tch::no_grad(|| net.encode(&x, &Tensor::from_slice(&[snr_db]), false));
        let torch = Vec::<i64>::try_from(torch.indices.flatten(0, -1))
            .map_err(|e| CloudError::Internal(e.to_string()))?;
        if torch.len() != tract.len() {
            return Err(CloudError::Internal(format!(
                "grid sizes differ: libtorch {} codes, tract {}",
                torch.len(),
                tract.len()
            )));
        }
        same += torch.iter().zip(&tract).filter(|(a, b)| a == b).count();
        total += torch.len();
        n += 1;
    }
    Ok(Parity {
        frames: n,
        indices: total,
        identical_share: same as f64 / total.max(1) as f64,
    })
}

pub fn export(args: &ExportArgs) -> CloudResult<ExportReport> {
    let model = CodecModel::load(&args.model)?;
    let CodecNet::Vq(net) = &model.net else {
        return Err(CloudError::Internal(format!(
            "{}: a {:?} model has no VQ edge half to export",
            args.model.display(),
            model.details.config.kind
        )));
    };
    if model.details.config.kind == CodecKind::DeepJscc {
        return Err(CloudError::Internal("Deep-JSCC is not exported".into()));
    }
    let onnx = edge_onnx(net)?;
    let path = args.model.join(ENCODER_FILE);
    std::fs::write(&path, &onnx)
        .map_err(|e| CloudError::Internal(format!("{}: {e}", path.display())))?;
    let parity = args
        .check_dump
        .as_ref()
        .map(|d| parity(&model, &onnx, d, args.check_frames, args.snr_db))
        .transpose()?;
    // Keep what the manifest said about training; the ids and hashes are new.
    let mut extra = model.manifest.details.clone();
    for k in [
        "architecture",
        "config",
        "weights_file",
        "weights_sha256",
        "weights_bytes",
    ] {
        extra.remove(k);
    }
    if let Some(p) = &parity {
        extra.insert("parity".into(), serde_json::to_value(p).unwrap_or_default());
    }
    let manifest = write_manifest(
        &args.model,
        model.details.config,
        ENCODER_FILE,
        &model.details.architecture,
        extra.into_iter().collect(),
    )?;
    Ok(ExportReport {
        model_id: manifest.model_id,
        encoder_file: path.display().to_string(),
        encoder_bytes: onnx.len() as u64,
        parity,
    })
}
