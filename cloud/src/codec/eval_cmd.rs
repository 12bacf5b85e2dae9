//! `semlink-cloud eval`: the learned codec against its baselines on a test dump (TUM
//! fr1/rpy, never trained on), in one harness: quality vs channel SNR, rate–distortion,
//! and time per frame vs image size (edge encode, cloud decode, transmit).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use image::RgbImage;
use rand::SeedableRng;
use semlink_encoder::runner::OnnxEncoder;
use semlink_nn::codec::channel::{bpsk_ber, flip_bits};
use semlink_nn::codec::model::Path as ChannelPath;
use semlink_nn::codec::quality::{ms_ssim, psnr};
use semlink_nn::codec::{CodecKind, CodecNet};
use semlink_nn::segment::input::rgb_u8_tensor;
use semlink_rgbd::color::{decode_jpeg, ColorCodec, JpegCodec};
use semlink_rgbd::tum::TumDump;
use serde::Serialize;
use tch::{Kind, Tensor};

use super::model_dir::{CodecModel, ENCODER_FILE};
use crate::{CloudError, CloudResult};

#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// The test dump (e.g. ../shared/data/tum_fr1_rpy_head).
    #[arg(long)]
    pub dump: PathBuf,
    /// Codec model directories; by default every one under models/codec/.
    #[arg(long, num_args = 1..)]
    pub models: Vec<PathBuf>,
    /// Frames evaluated, spread evenly over the dump.
    #[arg(long, default_value_t = 20)]
    pub frames: usize,
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 5.0, 10.0, 15.0, 20.0])]
    pub snrs: Vec<f64>,
    #[arg(long, value_delimiter = ',', default_values_t = [1u8, 2, 3, 5, 10, 20, 30, 50, 70, 90, 95])]
    pub jpeg_qualities: Vec<u8>,
    /// JPEG quality on the noisy digital channel (PSNR vs SNR).
    #[arg(long, default_value_t = 50)]
    pub jpeg_channel_quality: u8,
    #[arg(long, value_delimiter = ',', default_values = ["160x120", "320x240", "640x480", "1280x960"])]
    pub sizes: Vec<String>,
    /// Link rates for the transmit time, Mbit/s.
    #[arg(long, value_delimiter = ',', default_values_t = [1.0, 5.0, 10.0, 20.0])]
    pub links_mbps: Vec<f64>,
    /// Plots go here (psnr_vs_snr.png, ms_ssim_vs_snr.png, rd.png, time_vs_size.png).
    #[arg(long, default_value = "eval-out")]
    pub out: PathBuf,
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct RdPoint {
    pub label: String,
    pub bytes_per_frame: f64,
    pub bpp: f64,
    pub psnr_db: f64,
    pub ms_ssim: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct PointRatio {
    pub label: String,
    pub psnr_db: f64,
    pub bytes_per_frame: f64,
    /// JPEG bytes ÷ ours at this PSNR, when JPEG's measured qualities reach it.
    pub ratio: Option<f64>,
    /// JPEG's smallest file (its lowest quality, at a higher PSNR than ours when `ratio`
    /// is missing) ÷ ours.
    pub smallest_jpeg_ratio: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Timing {
    pub size: String,
    /// Edge encode (tract, 1 thread; libtorch 1 thread for Deep-JSCC).
    pub encode_ms: f64,
    /// Cloud decode (libtorch, 1 thread).
    pub decode_ms: f64,
    /// Bits (or real channel uses, one BPSK bit-time each) per frame.
    pub bits: f64,
    /// Link rate (Mbit/s) → encode + transmit + decode, ms.
    pub end_to_end_ms: BTreeMap<String, f64>,
}

#[derive(Debug, Serialize)]
pub struct EvalReport {
    pub frames: usize,
    pub psnr_vs_snr: BTreeMap<String, BTreeMap<String, f64>>,
    pub ms_ssim_vs_snr: BTreeMap<String, BTreeMap<String, f64>>,
    pub rd: BTreeMap<String, Vec<RdPoint>>,
    /// JPEG bytes ÷ ours at our best operating point's PSNR (log-bytes interpolated).
    pub jpeg_bytes_ratio_at_equal_psnr: Option<f64>,
    /// Where the ratio was taken: our point and the JPEG bytes there.
    pub ratio_at: Option<(RdPoint, f64)>,
    /// Every operating point of ours against JPEG.
    pub jpeg_ratio_per_point: Vec<PointRatio>,
    pub encode_ms_640x480: BTreeMap<String, f64>,
    pub time_vs_size: BTreeMap<String, Vec<Timing>>,
    /// Share of the K codes used on the test frames, per VQ model.
    pub codebook_usage: BTreeMap<String, f64>,
    pub models: BTreeMap<String, String>,
    pub plots: Vec<String>,
}

pub(super) fn internal(e: impl std::fmt::Display) -> CloudError {
    CloudError::Internal(e.to_string())
}

/// A model and the names it goes by in the tables.
struct Method {
    name: String,
    model: CodecModel,
    onnx: Option<Vec<u8>>,
}

fn method_name(model: &CodecModel, main: bool) -> String {
    let c = &model.details.config;
    let base = match (c.kind, c.attention) {
        (CodecKind::Semantic, true) => "ours",
        (CodecKind::Semantic, false) => "ours-no-attention",
        (CodecKind::VqVae, _) => "vq-vae",
        (CodecKind::DeepJscc, _) => "deep-jscc",
    };
    if main {
        base.to_string()
    } else {
        format!("{base}-d{}-k{}", c.downsample, c.codebook_size)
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

fn to_tensor(rgb: &RgbImage) -> Tensor {
    rgb_u8_tensor(rgb).unsqueeze(0).to_kind(Kind::Float) / 255.0
}

fn from_tensor(t: &Tensor) -> Tensor {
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

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn time_ms(reps: usize, mut f: impl FnMut() -> CloudResult<()>) -> CloudResult<f64> {
    f()?; // warm-up
    let mut t = Vec::new();
    for _ in 0..reps {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(t))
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

/// JPEG bytes at `psnr` by interpolating log(bytes) between the two nearest qualities.
fn jpeg_bytes_at(points: &[RdPoint], psnr_db: f64) -> Option<f64> {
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
        let main = c.downsample == 16 && seen.insert(base);
        let onnx = match c.kind {
            CodecKind::DeepJscc => None,
            _ => Some(std::fs::read(d.join(ENCODER_FILE)).map_err(internal)?),
        };
        methods.push(Method {
            name: method_name(&model, main),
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
    let (fw, fh) = frames[0].dimensions();
    let pixels = (fw * fh) as f64;
    let bar = crate::pipeline::replay::frame_bar(progress, 0, "evaluations")
        .unwrap_or_else(indicatif::ProgressBar::hidden);

    // 1. Quality vs channel SNR.
    let mut psnr_vs_snr: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
    let mut ssim_vs_snr: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
    let mut curves: Vec<(String, ChannelPath, Option<&Method>)> = Vec::new();
    for m in methods.iter().filter(|m| !m.name.contains("-d")) {
        for &p in CodecNet::paths(&m.model.details.config) {
            let label = match (m.model.details.config.kind, p) {
                (CodecKind::Semantic, ChannelPath::Digital) => format!("{}-digital", m.name),
                _ => m.name.clone(),
            };
            curves.push((label, p, Some(m)));
        }
    }
    curves.push(("jpeg".into(), ChannelPath::Digital, None));
    bar.set_length((curves.len() * args.snrs.len() * frames.len()) as u64);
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

    // 2. Rate–distortion without channel noise.
    let mut rd: BTreeMap<String, Vec<RdPoint>> = BTreeMap::new();
    let mut usage = BTreeMap::new();
    for m in &methods {
        let c = m.model.details.config;
        let CodecNet::Vq(net) = &m.model.net else {
            continue;
        };
        if c.kind != CodecKind::Semantic {
            continue;
        }
        let (mut p, mut s, mut bytes) = (0.0, 0.0, 0.0);
        let mut all = Vec::new();
        for (i, rgb) in frames.iter().enumerate() {
            let x = to_tensor(rgb);
            let y = reconstruct(m, &x, 20.0, ChannelPath::Clean, i as i64);
            p += psnr(&y, &x);
            s += ms_ssim(&y, &x);
            let q = tch::no_grad(|| net.encode(&x, &Tensor::from_slice(&[20.0f32]), false));
            all.push(q.indices.flatten(0, -1));
            let (gh, gw) = (q.indices.size()[1], q.indices.size()[2]);
            let idx: Vec<u16> = Vec::<i64>::try_from(q.indices.flatten(0, -1))
                .map_err(internal)?
                .into_iter()
                .map(|v| v as u16)
                .collect();
            let grid = semlink_proto::codewords::CodewordGrid::new(
                gw as u16,
                gh as u16,
                c.index_bits() as u8,
                idx,
            )
            .map_err(internal)?;
            bytes += grid.pack().len() as f64;
        }
        let n = frames.len() as f64;
        usage.insert(m.name.clone(), net.vq.usage(&Tensor::cat(&all, 0)));
        rd.entry("ours".into()).or_default().push(RdPoint {
            label: m.name.clone(),
            bytes_per_frame: bytes / n,
            bpp: bytes * 8.0 / n / pixels,
            psnr_db: p / n,
            ms_ssim: s / n,
        });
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
    let best = rd
        .get("ours")
        .and_then(|v| v.iter().max_by(|a, b| a.psnr_db.total_cmp(&b.psnr_db)))
        .cloned();
    let jpeg_at = best
        .as_ref()
        .and_then(|b| jpeg_bytes_at(rd.get("jpeg").map_or(&[][..], |v| v), b.psnr_db));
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
                    ratio: jpeg_bytes_at(&jpeg_points, p.psnr_db).map(|j| j / p.bytes_per_frame),
                    smallest_jpeg_ratio: smallest_jpeg / p.bytes_per_frame,
                })
                .collect()
        })
        .unwrap_or_default();

    // 3. Time vs image size.
    let mut timing: BTreeMap<String, Vec<Timing>> = BTreeMap::new();
    let sizes: Vec<(u32, u32)> = args
        .sizes
        .iter()
        .map(|s| parse_size(s))
        .collect::<CloudResult<_>>()?;
    for &(w, h) in &sizes {
        let rgb = image::imageops::resize(&frames[0], w, h, image::imageops::FilterType::Triangle);
        let x = to_tensor(&rgb);
        let snr = Tensor::from_slice(&[10.0f32]);
        let e2e = |enc: f64, dec: f64, bits: f64| -> BTreeMap<String, f64> {
            args.links_mbps
                .iter()
                .map(|&r| (format!("{r}"), enc + dec + bits / (r * 1e3)))
                .collect()
        };
        for m in methods.iter().filter(|m| !m.name.contains("-no-attention")) {
            let c = m.model.details.config;
            let t = match (&m.model.net, &m.onnx) {
                (CodecNet::Vq(net), Some(onnx)) => {
                    let runner =
                        OnnxEncoder::from_bytes(onnx, w as usize, h as usize).map_err(internal)?;
                    let mut grid = None;
                    let enc = time_ms(5, || {
                        grid = Some(runner.encode(rgb.as_raw(), 10.0).map_err(internal)?);
                        Ok(())
                    })?;
                    let grid = grid.ok_or_else(|| internal("no grid"))?;
                    let idx = Tensor::from_slice(
                        &grid.indices.iter().map(|&v| v as i64).collect::<Vec<_>>(),
                    )
                    .view([1, grid.height as i64, grid.width as i64]);
                    let dec = time_ms(3, || {
                        let _ = tch::no_grad(|| net.decode_indices(&idx, &snr, h as i64, w as i64));
                        Ok(())
                    })?;
                    let bits = grid.pack().len() as f64 * 8.0;
                    Timing {
                        size: format!("{w}x{h}"),
                        encode_ms: enc,
                        decode_ms: dec,
                        bits,
                        end_to_end_ms: e2e(enc, dec, bits),
                    }
                }
                (CodecNet::DeepJscc(net), _) => {
                    let mut sym = None;
                    let enc = time_ms(3, || {
                        sym = Some(tch::no_grad(|| net.encode(&x)));
                        Ok(())
                    })?;
                    let sym = sym.ok_or_else(|| internal("no symbols"))?;
                    let dec = time_ms(3, || {
                        let _ = tch::no_grad(|| net.decode(&sym, h as i64, w as i64));
                        Ok(())
                    })?;
                    let bits = c.channel_uses(w as i64, h as i64) as f64;
                    Timing {
                        size: format!("{w}x{h}"),
                        encode_ms: enc,
                        decode_ms: dec,
                        bits,
                        end_to_end_ms: e2e(enc, dec, bits),
                    }
                }
                _ => continue,
            };
            timing.entry(m.name.clone()).or_default().push(t);
        }
        let mut codec = JpegCodec::new(90).map_err(internal)?;
        let mut data = Vec::new();
        let enc = time_ms(5, || {
            data = codec.encode(&rgb).map_err(internal)?.data;
            Ok(())
        })?;
        let dec = time_ms(5, || decode_jpeg(&data).map(|_| ()).map_err(internal))?;
        let bits = data.len() as f64 * 8.0;
        timing.entry("jpeg-q90".into()).or_default().push(Timing {
            size: format!("{w}x{h}"),
            encode_ms: enc,
            decode_ms: dec,
            bits,
            end_to_end_ms: e2e(enc, dec, bits),
        });
    }
    bar.finish_and_clear();
    let encode_ms_640x480 = timing
        .iter()
        .filter_map(|(k, v)| {
            v.iter()
                .find(|t| t.size == "640x480")
                .map(|t| (k.clone(), t.encode_ms))
        })
        .collect();
    let plots =
        super::eval_report::write_plots(&args.out, &psnr_vs_snr, &ssim_vs_snr, &rd, &timing)?;
    Ok(EvalReport {
        frames: frames.len(),
        psnr_vs_snr,
        ms_ssim_vs_snr: ssim_vs_snr,
        rd,
        jpeg_bytes_ratio_at_equal_psnr: ratio,
        ratio_at: best.zip(jpeg_at),
        jpeg_ratio_per_point: per_point,
        encode_ms_640x480,
        time_vs_size: timing,
        codebook_usage: usage,
        models: methods
            .iter()
            .map(|m| (m.name.clone(), m.model.manifest.model_id.clone()))
            .collect(),
        plots,
    })
}
