//! `semlink-cloud eval`: the learned codec against its baselines on a test dump (TUM
//! fr1/rpy, never trained on), in one harness: quality vs channel SNR, rate–distortion,
//! and time per frame vs image size (edge encode, cloud decode, transmit).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use image::RgbImage;
use rand::SeedableRng;
use semlink_nn::codec::channel::{bpsk_ber, flip_bits};
use semlink_nn::codec::model::Path as ChannelPath;
use semlink_nn::codec::quality::{ms_ssim, psnr};
use semlink_nn::codec::{CodecKind, CodecNet};
use semlink_nn::segment::input::rgb_u8_tensor;
use semlink_rgbd::color::{decode_jpeg, ColorCodec, JpegCodec};
use semlink_rgbd::tum::TumDump;
use tch::{Kind, Tensor};

pub use super::eval_report::{EvalReport, PointRatio, RdPoint, Timing};
use semlink_cloud::codec::model_dir::{CodecModel, ENCODER_FILE};
use semlink_cloud::{CloudError, CloudResult};

pub use super::eval_args::EvalArgs;

pub(super) fn internal(e: impl std::fmt::Display) -> CloudError {
    CloudError::Internal(e.to_string())
}

/// A model and the names it goes by in the tables.
pub(super) struct Method {
    pub(super) name: String,
    pub(super) dir: PathBuf,
    pub(super) model: CodecModel,
    pub(super) onnx: Option<Vec<u8>>,
}

fn method_name(model: &CodecModel, main: bool) -> String {
    let c = &model.details.config;
    let base = match (c.kind, c.attention) {
        (CodecKind::Semantic, true) => "ours",
        (CodecKind::Semantic, false) => "ours-no-attention",
        (CodecKind::VqVae, _) => "vq-vae",
        (CodecKind::DeepJscc, _) => "deep-jscc",
    };
    // A distilled narrower encoder is never the family's name-giver.
    let fast = if c.encoder_widths.is_some() {
        "-fast"
    } else {
        ""
    };
    if main && fast.is_empty() {
        base.to_string()
    } else {
        format!("{base}{fast}-d{}-k{}", c.downsample, c.codebook_size)
    }
}

fn default_models() -> CloudResult<Vec<PathBuf>> {
    let root = Path::new("models/codec");
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .map_err(|e| internal(format!("{}: {e} (pass --models)", root.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("manifest.json").is_file())
        .collect();
    dirs.sort();
    Ok(dirs)
}

pub(super) fn to_tensor(rgb: &RgbImage) -> Tensor {
    rgb_u8_tensor(rgb).unsqueeze(0).to_kind(Kind::Float) / 255.0
}

pub(super) fn from_tensor(t: &Tensor) -> Tensor {
    (t.clamp(0.0, 1.0) * 255.0).round() / 255.0
}

/// What one method gives on one frame at one SNR: the reconstruction.
fn reconstruct(m: &Method, x: &Tensor, snr: f64, path: ChannelPath, seed: i64) -> Tensor {
    tch::manual_seed(seed);
    let snr_t = Tensor::from_slice(&[snr as f32]);
    let r = tch::no_grad(|| m.model.net.reconstruct(x, &snr_t, path, false));
    from_tensor(&r.image)
}

/// JPEG over the noisy digital channel: bit errors in the file; a file that no longer
/// decodes (or decodes to another size) gives a mid-grey frame, as a receiver would show.
fn jpeg_over_channel(
    rgb: &RgbImage,
    quality: u8,
    snr: f64,
    seed: u64,
) -> CloudResult<(Tensor, usize)> {
    let mut codec = JpegCodec::new(quality).map_err(internal)?;
    let mut data = codec.encode(rgb).map_err(internal)?.data;
    let bytes = data.len();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    flip_bits(&mut data, bpsk_ber(snr), &mut rng);
    let img = match decode_jpeg(&data) {
        Ok(img) if img.dimensions() == rgb.dimensions() => to_tensor(&img),
        _ => Tensor::full(
            [1, 3, rgb.height() as i64, rgb.width() as i64],
            0.5,
            (Kind::Float, tch::Device::Cpu),
        ),
    };
    Ok((img, bytes))
}

pub(super) fn parse_size(s: &str) -> CloudResult<(u32, u32)> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| internal(format!("size {s:?}: expected WxH")))?;
    let p = |v: &str| {
        v.parse::<u32>()
            .ok()
            .filter(|&n| (16..=4096).contains(&n))
            .ok_or_else(|| internal(format!("size {s:?}: expected WxH, 16..4096")))
    };
    Ok((p(w)?, p(h)?))
}

/// A codec's bytes at `psnr`, interpolating log(bytes) between its two nearest points.
fn bytes_at_psnr(points: &[RdPoint], psnr_db: f64) -> Option<f64> {
    let mut pts: Vec<&RdPoint> = points.iter().collect();
    pts.sort_by(|a, b| a.psnr_db.total_cmp(&b.psnr_db));
    pts.windows(2).find_map(|w| {
        let (a, b) = (w[0], w[1]);
        (a.psnr_db <= psnr_db && psnr_db <= b.psnr_db).then(|| {
            let t = (psnr_db - a.psnr_db) / (b.psnr_db - a.psnr_db).max(1e-9);
            (a.bytes_per_frame.ln() * (1.0 - t) + b.bytes_per_frame.ln() * t).exp()
        })
    })
}

/// The `rd` key of the rate-aware points (`rate_aware` in the JSON has the detail).
pub const RATE_AWARE: &str = "ours-rate-aware";

pub fn eval(args: &EvalArgs, progress: bool) -> CloudResult<EvalReport> {
    tch::set_num_threads(1);
    let dirs = if args.models.is_empty() {
        default_models()?
    } else {
        args.models.clone()
    };
    if dirs.is_empty() {
        return Err(internal(
            "no codec models (train one with `semlink-cloud train`)",
        ));
    }
    let mut methods = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for d in &dirs {
        let model = CodecModel::load(d)?;
        let c = model.details.config;
        // The first model of each family (16x, K 256 first when sorted) names the family.
        let base = method_name(&model, true);
        let main = c.downsample == 16 && c.encoder_widths.is_none() && seen.insert(base);
        let onnx = match c.kind {
            CodecKind::DeepJscc => None,
            _ => Some(std::fs::read(d.join(ENCODER_FILE)).map_err(internal)?),
        };
        methods.push(Method {
            name: method_name(&model, main),
            dir: d.clone(),
            model,
            onnx,
        });
    }
    let dump = TumDump::open(&args.dump).map_err(internal)?;
    if dump.is_empty() {
        return Err(internal(format!("{}: no frames", args.dump.display())));
    }
    let step = (dump.len() / args.frames.max(1)).max(1);
    let frames: Vec<RgbImage> = (0..dump.len())
        .step_by(step)
        .take(args.frames.max(1))
        .map(|i| dump.load(i).map(|f| f.rgb).map_err(internal))
        .collect::<CloudResult<_>>()?;
    // H.264 is inter-coded: it gets the dump's first frames in a row.
    let stream: Vec<RgbImage> = (0..dump.len().min(args.h264_frames.max(1)))
        .map(|i| dump.load(i).map(|f| f.rgb).map_err(internal))
        .collect::<CloudResult<_>>()?;
    let (fw, fh) = frames[0].dimensions();
    let pixels = (fw * fh) as f64;
    let bar = semlink_cloud::pipeline::replay::frame_bar(progress, 0, "evaluations")
        .unwrap_or_else(indicatif::ProgressBar::hidden);

    // 1. Quality vs channel SNR.
    let mut psnr_vs_snr: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
    let mut ssim_vs_snr: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
    let mut curves: Vec<(String, ChannelPath, Option<&Method>)> = Vec::new();
    // The families' heads, and any distilled fast encoder (same decoder, its own curve).
    let on_curves =
        |m: &&Method| !m.name.contains("-d") || m.model.details.config.encoder_widths.is_some();
    for m in methods.iter().filter(on_curves) {
        for &p in CodecNet::paths(&m.model.details.config) {
            let label = match (m.model.details.config.kind, p) {
                (CodecKind::Semantic, ChannelPath::Digital) => format!("{}-digital", m.name),
                _ => m.name.clone(),
            };
            curves.push((label, p, Some(m)));
        }
    }
    curves.push(("jpeg".into(), ChannelPath::Digital, None));
    bar.set_length(
        ((curves.len() * frames.len() + 1) * args.snrs.len()
            + args.h264_qps.len()
            + methods.len() * args.rate_tolerances.len()) as u64,
    );
    for (label, path, m) in &curves {
        for &snr in &args.snrs {
            let (mut p, mut s) = (0.0, 0.0);
            for (i, rgb) in frames.iter().enumerate() {
                let x = to_tensor(rgb);
                let seed = 1000 + i as u64;
                let y = match m {
                    Some(m) => reconstruct(m, &x, snr, *path, seed as i64),
                    None => jpeg_over_channel(rgb, args.jpeg_channel_quality, snr, seed)?.0,
                };
                p += psnr(&y, &x);
                s += ms_ssim(&y, &x);
                bar.inc(1);
            }
            let n = frames.len() as f64;
            psnr_vs_snr
                .entry(label.clone())
                .or_default()
                .insert(format!("{snr}"), p / n);
            ssim_vs_snr
                .entry(label.clone())
                .or_default()
                .insert(format!("{snr}"), s / n);
        }
    }
    for (i, &snr) in args.snrs.iter().enumerate() {
        let q = super::eval_h264::run_sequence(
            &stream,
            args.h264(args.h264_channel_qp),
            snr,
            2000 + i as u64,
            true,
        )?;
        let key = format!("{snr}");
        psnr_vs_snr
            .entry("h264".into())
            .or_default()
            .insert(key.clone(), q.psnr_db);
        ssim_vs_snr
            .entry("h264".into())
            .or_default()
            .insert(key, q.ms_ssim);
        bar.inc(1);
    }

    // 2. Rate–distortion without channel noise.
    let mut rd: BTreeMap<String, Vec<RdPoint>> = BTreeMap::new();
    let mut usage = BTreeMap::new();
    let mut codeword_bytes = BTreeMap::new();
    let mut rate_aware: BTreeMap<String, Vec<_>> = BTreeMap::new();
    for m in &methods {
        let c = m.model.details.config;
        let CodecNet::Vq(net) = &m.model.net else {
            continue;
        };
        if c.kind != CodecKind::Semantic {
            continue;
        }
        let (mut p, mut s) = (0.0, 0.0);
        let mut all = Vec::new();
        let bits = c.index_bits() as u8;
        for (i, rgb) in frames.iter().enumerate() {
            let x = to_tensor(rgb);
            let y = reconstruct(m, &x, 20.0, ChannelPath::Clean, i as i64);
            p += psnr(&y, &x);
            s += ms_ssim(&y, &x);
            let g = super::eval_codewords::grid(net, bits, rgb, 20.0)?;
            let idx: Vec<i64> = g.indices.iter().map(|&v| i64::from(v)).collect();
            all.push(Tensor::from_slice(&idx));
        }
        let n = frames.len() as f64;
        usage.insert(m.name.clone(), net.vq.usage(&Tensor::cat(&all, 0)));
        // The wire's bytes: the grids of the stream, entropy-coded as the edge sends them.
        let coding = super::eval_codewords::measure(net, bits, &stream, args.keyframe_interval)?;
        codeword_bytes.insert(m.name.clone(), coding);
        let bytes = coding.stream_bytes_per_frame;
        rd.entry("ours".into()).or_default().push(RdPoint {
            label: m.name.clone(),
            bytes_per_frame: bytes,
            bpp: bytes * 8.0 / pixels,
            psnr_db: p / n,
            ms_ssim: s / n,
        });
        for &t in &args.rate_tolerances {
            let point =
                super::eval_codewords::rate_aware(net, bits, &stream, args.keyframe_interval, t)?;
            bar.inc(1);
            rd.entry(RATE_AWARE.into()).or_default().push(RdPoint {
                label: format!("{}-t{t}", m.name),
                bytes_per_frame: point.bytes_per_frame,
                bpp: point.bytes_per_frame * 8.0 / pixels,
                psnr_db: point.psnr_db,
                ms_ssim: point.ms_ssim,
            });
            rate_aware.entry(m.name.clone()).or_default().push(point);
        }
    }
    for &q in &args.jpeg_qualities {
        let (mut p, mut s, mut bytes) = (0.0, 0.0, 0.0);
        for rgb in &frames {
            let (y, b) = jpeg_over_channel(rgb, q, f64::INFINITY, 0)?;
            let x = to_tensor(rgb);
            p += psnr(&y, &x);
            s += ms_ssim(&y, &x);
            bytes += b as f64;
        }
        let n = frames.len() as f64;
        rd.entry("jpeg".into()).or_default().push(RdPoint {
            label: format!("q{q}"),
            bytes_per_frame: bytes / n,
            bpp: bytes * 8.0 / n / pixels,
            psnr_db: p / n,
            ms_ssim: s / n,
        });
    }
    let h264_points =
        super::eval_h264::rd_points(&stream, &args.h264_qps, args.keyframe_interval, || {
            bar.inc(1)
        })?;
    let smallest_h264 = h264_points
        .iter()
        .min_by(|a, b| a.bytes_per_frame.total_cmp(&b.bytes_per_frame));
    let h264_per_point = rd
        .get("ours")
        .map(|v| {
            v.iter()
                .chain(rd.get(RATE_AWARE).into_iter().flatten())
                .map(|p| super::eval_report::H264Ratio {
                    label: p.label.clone(),
                    psnr_db: p.psnr_db,
                    bytes_per_frame: p.bytes_per_frame,
                    ratio: bytes_at_psnr(&h264_points, p.psnr_db).map(|b| b / p.bytes_per_frame),
                    smallest_h264_ratio: smallest_h264
                        .map(|s| s.bytes_per_frame / p.bytes_per_frame),
                    smallest_h264_psnr_db: smallest_h264.map(|s| s.psnr_db),
                })
                .collect()
        })
        .unwrap_or_default();
    rd.insert("h264".into(), h264_points);
    let best = rd
        .get("ours")
        .and_then(|v| v.iter().max_by(|a, b| a.psnr_db.total_cmp(&b.psnr_db)))
        .cloned();
    let jpeg_at = best
        .as_ref()
        .and_then(|b| bytes_at_psnr(rd.get("jpeg").map_or(&[][..], |v| v), b.psnr_db));
    let ratio = best
        .as_ref()
        .zip(jpeg_at)
        .map(|(b, j)| j / b.bytes_per_frame);
    let jpeg_points = rd.get("jpeg").cloned().unwrap_or_default();
    let smallest_jpeg = jpeg_points
        .iter()
        .map(|p| p.bytes_per_frame)
        .fold(f64::INFINITY, f64::min);
    let per_point = rd
        .get("ours")
        .map(|v| {
            v.iter()
                .map(|p| PointRatio {
                    label: p.label.clone(),
                    psnr_db: p.psnr_db,
                    bytes_per_frame: p.bytes_per_frame,
                    ratio: bytes_at_psnr(&jpeg_points, p.psnr_db).map(|j| j / p.bytes_per_frame),
                    smallest_jpeg_ratio: smallest_jpeg / p.bytes_per_frame,
                })
                .collect()
        })
        .unwrap_or_default();

    // 3. What the codecs do to the tasks.
    let task = if args.no_task {
        BTreeMap::new()
    } else {
        use super::eval_task::{task_curves, OperatingPoint, TaskInputs};
        let mut points = vec![OperatingPoint::raw()];
        points.extend(
            args.task_jpeg_qualities
                .iter()
                .map(|&q| OperatingPoint::jpeg(q)),
        );
        points.extend(
            args.task_h264_qps
                .iter()
                .map(|&qp| OperatingPoint::h264(qp, args.keyframe_interval)),
        );
        let ours = rd.get("ours").cloned().unwrap_or_default();
        points.extend(
            methods
                .iter()
                .filter(|m| ours.iter().any(|p| p.label == m.name))
                .map(|m| OperatingPoint::learned(m.name.clone(), &m.dir)),
        );
        // The rate-aware points of the task's model families (the 8x, the 16x).
        for m in methods
            .iter()
            .filter(|m| ours.iter().any(|p| p.label == m.name))
        {
            if m.model.details.config.encoder_widths.is_some() || !m.model.details.config.attention
            {
                continue;
            }
            for &t in &args.task_rate_tolerances {
                points.push(OperatingPoint::learned_rate_aware(
                    format!("{}-t{t}", m.name),
                    &m.dir,
                    t,
                ));
            }
        }
        bar.inc_length(points.len() as u64);
        bar.set_message("rate-task: tracking each operating point");
        let inputs = TaskInputs {
            dump: &args.dump,
            seg_dumps: &args.task_seg_dump,
            segmenter: &args.segmenter,
            out: &args.out.join("task"),
        };
        task_curves(&inputs, &points, &rd, || bar.inc(1))?
    };

    // 4. Time vs image size.
    let timing = super::eval_timing::time_vs_size(args, &methods, &frames[0], &stream)?;
    bar.finish_and_clear();
    let encode_ms_640x480 = timing
        .iter()
        .filter_map(|(k, v)| {
            v.iter()
                .find(|t| t.size == "640x480")
                .map(|t| (k.clone(), t.encode_ms))
        })
        .collect();
    let plots = super::eval_report::write_plots(
        &args.out,
        &psnr_vs_snr,
        &ssim_vs_snr,
        &rd,
        &timing,
        &task,
    )?;
    Ok(EvalReport {
        frames: frames.len(),
        psnr_vs_snr,
        ms_ssim_vs_snr: ssim_vs_snr,
        rd,
        jpeg_bytes_ratio_at_equal_psnr: ratio,
        ratio_at: best.zip(jpeg_at),
        jpeg_ratio_per_point: per_point,
        h264_ratio_per_point: h264_per_point,
        task,
        encode_ms_640x480,
        time_vs_size: timing,
        codebook_usage: usage,
        codeword_bytes,
        rate_aware,
        models: methods
            .iter()
            .map(|m| (m.name.clone(), m.model.manifest.model_id.clone()))
            .collect(),
        plots,
    })
}
