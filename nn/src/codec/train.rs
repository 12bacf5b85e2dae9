//! Training a codec: random crops (with flips) of the training images, a random SNR in
//! 0–20 dB per batch, MSE + commitment loss, Adam with a cosine schedule; held-out PSNR,
//! codebook use, curves (CSV + PNG) and resumable checkpoints. With a teacher, the
//! first iterations distil its encoder instead ([`super::distill`]).

use std::io::Write;
use std::path::Path;

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use tch::nn::OptimizerConfig;
use tch::{Device, Kind, Tensor};

use super::config::CodecConfig;
use super::distill::{check_compatible, LoadedTeacher, Teacher};
use super::images::ImageSet;
use super::model::Path as ChannelPath;
use super::net::{psnr_db, CodecNet};
use crate::plot::{line_plot, Series};
use crate::train_io::{load_checkpoint, open_curve_csv, save_checkpoint};
use crate::{NnError, NnResult};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CodecTrainConfig {
    pub model: CodecConfig,
    pub iterations: usize,
    pub batch: usize,
    pub crop: i64,
    pub learning_rate: f64,
    pub commitment_weight: f64,
    pub snr_range_db: [f64; 2],
    pub eval_every: usize,
    pub seed: u64,
    /// Start from these weights (a model's `weights.safetensors`, of the same
    /// architecture) instead of random ones: fine-tuning to a scene.
    pub init_weights: Option<std::path::PathBuf>,
    /// Distil the encoder from this model first (see [`super::distill`]).
    #[serde(default)]
    pub teacher: Option<Teacher>,
}

impl Default for CodecTrainConfig {
    fn default() -> Self {
        Self {
            model: CodecConfig::semantic(),
            iterations: 3000,
            batch: 8,
            crop: 128,
            learning_rate: 2e-3,
            commitment_weight: 0.25,
            snr_range_db: [0.0, 20.0],
            eval_every: 250,
            seed: 1,
            init_weights: None,
            teacher: None,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct CodecCurvePoint {
    pub iteration: usize,
    pub loss: f64,
    pub train_psnr_db: f64,
    /// Held-out PSNR at 10 dB SNR on the family's first path.
    pub val_psnr_db: Option<f64>,
    pub codebook_usage: Option<f64>,
}

#[derive(Debug, Serialize, Deserialize)]
struct CodecCheckpoint {
    iteration: usize,
    config: CodecTrainConfig,
}

/// A random batch of crops `[B, 3, crop, crop]` in [0, 1].
fn batch(set: &ImageSet, cfg: &CodecTrainConfig, rng: &mut impl Rng) -> Tensor {
    let crops: Vec<Tensor> = (0..cfg.batch)
        .map(|_| {
            let img = &set.images[rng.random_range(0..set.len())];
            let (h, w) = (img.size()[1], img.size()[2]);
            let (y0, x0) = (
                rng.random_range(0..=h - cfg.crop),
                rng.random_range(0..=w - cfg.crop),
            );
            let c = img.narrow(1, y0, cfg.crop).narrow(2, x0, cfg.crop);
            if rng.random_bool(0.5) {
                c.flip([-1])
            } else {
                c
            }
        })
        .collect();
    Tensor::stack(&crops, 0).to_kind(Kind::Float) / 255.0
}

/// Mean PSNR and codebook use over whole held-out images at `snr_db` on `path`.
pub fn evaluate(
    net: &CodecNet,
    set: &ImageSet,
    snr_db: f64,
    path: ChannelPath,
) -> NnResult<(f64, Option<f64>)> {
    let mut psnr = Vec::new();
    let mut indices = Vec::new();
    for img in &set.images {
        let x = img.unsqueeze(0).to_kind(Kind::Float) / 255.0;
        let snr = Tensor::from_slice(&[snr_db as f32]);
        let r = tch::no_grad(|| net.reconstruct(&x, &snr, path, false));
        psnr.extend(psnr_db(&r.image, &x));
        if let Some(i) = r.indices {
            indices.push(i.flatten(0, -1));
        }
    }
    let usage = match net {
        CodecNet::Vq(m) if !indices.is_empty() => Some(m.vq.usage(&Tensor::cat(&indices, 0))),
        _ => None,
    };
    Ok((psnr.iter().sum::<f64>() / psnr.len().max(1) as f64, usage))
}

/// Trains in `out` and returns the variables and the net.
pub fn train(
    train_set: &ImageSet,
    val_set: &ImageSet,
    cfg: &CodecTrainConfig,
    out: &Path,
    resume: bool,
    progress: &indicatif::ProgressBar,
) -> NnResult<(tch::nn::VarStore, CodecNet, Vec<CodecCurvePoint>)> {
    cfg.model.validate().map_err(NnError::Data)?;
    if train_set
        .images
        .iter()
        .any(|i| i.size()[1] < cfg.crop || i.size()[2] < cfg.crop)
    {
        return Err(NnError::Data(format!(
            "training images must be at least {} px",
            cfg.crop
        )));
    }
    tch::manual_seed(cfg.seed as i64);
    let mut vs = tch::nn::VarStore::new(Device::Cpu);
    let net = CodecNet::new(&vs.root(), cfg.model);
    let mut start = 0;
    if resume {
        let state: CodecCheckpoint = load_checkpoint(&mut vs, out)?;
        start = state.iteration;
        tracing::info!(iteration = start, "resumed from {}", out.display());
    } else if let Some(init) = &cfg.init_weights {
        vs.load(init).map_err(|e| NnError::torch(init, e))?;
        tracing::info!("starting from {}", init.display());
    }
    let teacher = match &cfg.teacher {
        Some(t) => {
            check_compatible(&t.model, &cfg.model)?;
            let loaded = LoadedTeacher::load(t)?;
            if !resume {
                let (copied, fresh) = loaded.copy_shared(&vs);
                tracing::info!(copied, fresh, "variables taken from the teacher");
            }
            Some(loaded)
        }
        None => None,
    };
    let mut opt = tch::nn::Adam::default().build(&vs, cfg.learning_rate)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(cfg.seed.wrapping_add(start as u64));
    let mut csv = open_curve_csv(
        out,
        "iteration,loss,train_psnr_db,val_psnr_db,codebook_usage",
        resume,
    )?;
    let mut curve = Vec::new();
    progress.set_length(cfg.iterations as u64);
    progress.set_position(start as u64);
    let eval_path = CodecNet::paths(&cfg.model)[0];
    let (mut loss_avg, mut psnr_avg) = (None::<f64>, None::<f64>);
    for it in start..cfg.iterations {
        let lr = cfg.learning_rate
            * 0.5
            * (1.0 + (std::f64::consts::PI * it as f64 / cfg.iterations as f64).cos());
        opt.set_lr(lr);
        let x = batch(train_set, cfg, &mut rng);
        // One SNR per sample, not per batch: BatchNorm's batch statistics must mix SNRs
        // as its running statistics do, or inference at the ends of the range is off
        // (measured: 3–6 dB lower PSNR at 0 and 20 dB with one SNR per batch).
        let snrs: Vec<f32> = (0..cfg.batch)
            .map(|_| rng.random_range(cfg.snr_range_db[0]..=cfg.snr_range_db[1]) as f32)
            .collect();
        let snr_t = Tensor::from_slice(&snrs);
        let (loss, mse) = match teacher.as_ref().filter(|t| it < t.iterations) {
            // Embedding matching: the PSNR column waits for end-to-end training.
            Some(t) => (t.loss(&net, &x)?, None),
            None => {
                let path = CodecNet::training_path(&cfg.model, it);
                let r = net.reconstruct(&x, &snr_t, path, true);
                let mse = (&r.image - &x).square().mean(Kind::Float);
                let loss = match &r.commitment {
                    Some(c) => &mse + c * cfg.commitment_weight,
                    None => mse.shallow_clone(),
                };
                (loss, Some(mse.double_value(&[])))
            }
        };
        opt.backward_step(&loss);
        let l = loss.double_value(&[]);
        let p = mse.map_or(f64::NAN, |m| 10.0 * (1.0 / m.max(1e-12)).log10());
        let ema = |a: Option<f64>, v: f64| Some(a.map_or(v, |a| 0.95 * a + 0.05 * v));
        let distilling = mse.is_none();
        if Some(it) == teacher.as_ref().map(|t| t.iterations) {
            // Another loss from here: its average starts again.
            loss_avg = None;
        }
        loss_avg = ema(loss_avg, l);
        psnr_avg = if distilling { None } else { ema(psnr_avg, p) };
        let (la, pa) = (loss_avg.unwrap_or(l), psnr_avg.unwrap_or(p));
        progress.set_message(if distilling {
            format!("distilling the encoder: embedding MSE {la:.4}")
        } else {
            format!("loss {la:.4}, PSNR {pa:.2} dB")
        });
        progress.inc(1);
        let done = it + 1;
        let evaluate_now = done % cfg.eval_every == 0 || done == cfg.iterations;
        if evaluate_now || done % 20 == 0 {
            let (val, usage) = if evaluate_now {
                let (v, u) = evaluate(&net, val_set, 10.0, eval_path)?;
                progress.println(format!(
                    "iteration {done}: loss {la:.4}, train PSNR {pa:.2} dB, held-out PSNR at 10 dB {v:.2} dB{}",
                    u.map_or(String::new(), |u| format!(", codes used {:.1} %", u * 100.0))
                ));
                save_checkpoint(
                    &vs,
                    out,
                    &CodecCheckpoint {
                        iteration: done,
                        config: cfg.clone(),
                    },
                )?;
                (Some(v), u)
            } else {
                (None, None)
            };
            let opt_num = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.5}"));
            writeln!(
                csv,
                "{done},{la:.6},{pa:.4},{},{}",
                opt_num(val),
                opt_num(usage)
            )
            .map_err(|e| NnError::io(out, e))?;
            curve.push(CodecCurvePoint {
                iteration: done,
                loss: la,
                train_psnr_db: pa,
                val_psnr_db: val,
                codebook_usage: usage,
            });
        }
    }
    plot_curves(out, &curve)?;
    Ok((vs, net, curve))
}

fn plot_curves(out: &Path, curve: &[CodecCurvePoint]) -> NnResult<()> {
    let series = |f: &dyn Fn(&CodecCurvePoint) -> Option<f64>| -> Vec<(f64, f64)> {
        curve
            .iter()
            .filter_map(|p| {
                f(p).filter(|v| v.is_finite())
                    .map(|v| (p.iteration as f64, v))
            })
            .collect()
    };
    line_plot(
        &out.join("loss.png"),
        "codec training loss",
        "iteration",
        "MSE + commitment (embedding MSE while distilling)",
        &[Series::new("train (EMA)", series(&|p| Some(p.loss)))],
    )?;
    line_plot(
        &out.join("psnr.png"),
        "codec PSNR",
        "iteration",
        "PSNR (dB)",
        &[
            Series::new("train crops (EMA)", series(&|p| Some(p.train_psnr_db))),
            Series::new("held-out at 10 dB", series(&|p| p.val_psnr_db)),
        ],
    )
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::codec::CodecKind;

    pub(crate) fn tiny_set() -> ImageSet {
        // Smooth gradients with a few edges: learnable in a few steps.
        let images = (0..4)
            .map(|i| {
                let img = image::RgbImage::from_fn(64, 48, |u, v| {
                    image::Rgb([
                        (u * 4) as u8,
                        (v * 5) as u8,
                        if (u + i * 7) % 32 < 16 { 200 } else { 40 },
                    ])
                });
                crate::segment::input::rgb_u8_tensor(&img)
            })
            .collect();
        ImageSet {
            images,
            files: vec![],
        }
    }

    pub(crate) fn tiny(kind: CodecKind) -> CodecTrainConfig {
        CodecTrainConfig {
            model: CodecConfig {
                kind,
                widths: [8, 8, 16],
                encoder_widths: None,
                code_dim: 8,
                codebook_size: 16,
                downsample: 16,
                channel_symbols: 4,
                attention: true,
                stem_kernel: 3,
            },
            iterations: 30,
            batch: 4,
            crop: 32,
            learning_rate: 3e-3,
            eval_every: 15,
            ..Default::default()
        }
    }

    #[test]
    fn training_lowers_the_loss_and_resumes() {
        let set = tiny_set();
        for kind in [CodecKind::Semantic, CodecKind::DeepJscc] {
            let dir = tempfile::tempdir().expect("tmp");
            let cfg = tiny(kind);
            let bar = indicatif::ProgressBar::hidden();
            let (_, _, curve) = train(&set, &set, &cfg, dir.path(), false, &bar).expect("train");
            let first = curve.first().expect("points").loss;
            let last = curve.last().expect("points").loss;
            assert!(last < first, "{kind:?}: loss {first} -> {last}");
            assert!(dir.path().join("psnr.png").is_file());
            let longer = CodecTrainConfig {
                iterations: 40,
                ..cfg
            };
            let (_, _, more) = train(&set, &set, &longer, dir.path(), true, &bar).expect("resume");
            assert_eq!(more.first().map(|p| p.iteration), Some(40));
        }
    }

    #[test]
    fn fine_tuning_starts_from_the_given_weights() {
        let set = tiny_set();
        let bar = indicatif::ProgressBar::hidden();
        let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().expect("tmp")).collect();
        let cfg = tiny(CodecKind::Semantic);
        let (trained, _, _) = train(&set, &set, &cfg, dirs[0].path(), false, &bar).expect("train");
        let weights = dirs[0].path().join("init.safetensors");
        trained.save(&weights).expect("save");
        // One small step from the given weights, and one from random ones.
        let step = |init: Option<std::path::PathBuf>, dir: &Path| {
            let c = CodecTrainConfig {
                iterations: 1,
                eval_every: 1,
                learning_rate: 1e-6,
                init_weights: init,
                seed: 99,
                ..tiny(CodecKind::Semantic)
            };
            train(&set, &set, &c, dir, false, &bar).expect("train").0
        };
        let (tuned, fresh) = (
            step(Some(weights), dirs[1].path()),
            step(None, dirs[2].path()),
        );
        let distance = |vs: &tch::nn::VarStore| -> f64 {
            let theirs = trained.variables();
            vs.variables()
                .iter()
                .map(|(name, t)| {
                    (t - &theirs[name])
                        .abs()
                        .sum(Kind::Double)
                        .double_value(&[])
                })
                .sum()
        };
        let (near, far) = (distance(&tuned), distance(&fresh));
        assert!(
            near < far / 20.0,
            "from the weights {near}, from scratch {far}"
        );
    }
}
