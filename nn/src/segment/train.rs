//! Training the segmentation net: random crops with flips and colour jitter, class-balanced
//! cross-entropy, Adam with a cosine schedule, held-out mIoU, curves (CSV + PNG), checkpoints.

use std::io::Write;
use std::path::Path;

use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use tch::nn::{ModuleT, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use super::dataset::LabelledFrames;
use super::input::normalize_rgb;
use super::metrics::{ConfusionMatrix, IGNORE_LABEL};
use super::net::{SctNet, SctNetConfig};
use crate::plot::{line_plot, Series};
use crate::train_io::{load_checkpoint, open_curve_csv, save_checkpoint};
use crate::{NnError, NnResult};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainConfig {
    pub iterations: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub width: i64,
    /// Crop size (multiples of 32); inference runs on the whole frame.
    pub crop_width: i64,
    pub crop_height: i64,
    pub eval_every: usize,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            iterations: 2000,
            batch: 8,
            learning_rate: 3e-3,
            width: 24,
            crop_width: 192,
            crop_height: 128,
            eval_every: 200,
            seed: 1,
        }
    }
}

/// One row of the curves.
#[derive(Debug, Clone, Serialize)]
pub struct CurvePoint {
    pub iteration: usize,
    pub loss: f64,
    pub val_miou: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Checkpoint {
    iteration: usize,
    config: TrainConfig,
}

/// Where training starts from.
#[derive(Debug, Clone, Copy)]
pub enum TrainStart<'a> {
    /// Random weights.
    Fresh,
    /// Weights and iteration from `out`'s checkpoint (Adam's moments start afresh).
    Resume,
    /// Fine-tuning: these weights (a model's safetensors, same architecture), iteration 0.
    From(&'a Path),
}

/// Trains in `out` (curves, checkpoints) and returns the trained variables and net.
pub fn train(
    train_set: &LabelledFrames,
    val_set: &LabelledFrames,
    cfg: &TrainConfig,
    out: &Path,
    start_from: TrainStart<'_>,
    progress: &indicatif::ProgressBar,
) -> NnResult<(tch::nn::VarStore, SctNet, Vec<CurvePoint>)> {
    let resume = matches!(start_from, TrainStart::Resume);
    tch::manual_seed(cfg.seed as i64);
    let net_cfg = SctNetConfig {
        in_channels: 4,
        num_classes: train_set.classes.len() as i64,
        width: cfg.width,
    };
    let mut vs = tch::nn::VarStore::new(Device::Cpu);
    let net = SctNet::new(&vs.root(), net_cfg);
    let mut start = 0;
    if resume {
        let state: Checkpoint = load_checkpoint(&mut vs, out)?;
        start = state.iteration;
        tracing::info!(iteration = start, "resumed from {}", out.display());
    }
    if let TrainStart::From(weights) = start_from {
        vs.load(weights).map_err(|e| NnError::torch(weights, e))?;
        tracing::info!("fine-tuning from {}", weights.display());
    }
    let mut opt = tch::nn::Adam::default()
        .wd(1e-4)
        .build(&vs, cfg.learning_rate)?;
    let weights = class_weights(&train_set.class_frequencies());
    let mut rng = rand::rngs::StdRng::seed_from_u64(cfg.seed.wrapping_add(start as u64));
    let mut curve = Vec::new();
    let mut csv = open_curve_csv(out, "iteration,loss,val_miou", resume)?;
    progress.set_length(cfg.iterations as u64);
    progress.set_position(start as u64);
    let mut running = None::<f64>;
    for it in start..cfg.iterations {
        let lr = cfg.learning_rate
            * 0.5
            * (1.0 + (std::f64::consts::PI * it as f64 / cfg.iterations as f64).cos());
        opt.set_lr(lr);
        let (x, y) = batch(train_set, cfg, &mut rng);
        let logits = net.forward_t(&x, true);
        let logits =
            logits.upsample_bilinear2d([cfg.crop_height, cfg.crop_width], false, None, None);
        let loss = logits.cross_entropy_loss(
            &y,
            Some(&weights),
            tch::Reduction::Mean,
            IGNORE_LABEL as i64,
            0.0,
        );
        opt.backward_step(&loss);
        let l = loss.double_value(&[]);
        let avg = running.map_or(l, |r| 0.95 * r + 0.05 * l);
        running = Some(avg);
        progress.set_message(format!("loss {avg:.3}"));
        progress.inc(1);
        let done = it + 1;
        if done % cfg.eval_every == 0 || done == cfg.iterations {
            let miou = evaluate(&net, val_set, cfg.batch)?.mean_iou();
            let point = CurvePoint {
                iteration: done,
                loss: avg,
                val_miou: Some(miou),
            };
            writeln!(csv, "{},{:.5},{:.5}", done, avg, miou).map_err(|e| NnError::io(out, e))?;
            progress.println(format!(
                "iteration {done}: loss {avg:.3}, held-out mIoU {:.1} %",
                miou * 100.0
            ));
            curve.push(point);
            save_checkpoint(
                &vs,
                out,
                &Checkpoint {
                    iteration: done,
                    config: cfg.clone(),
                },
            )?;
        } else if done % 20 == 0 {
            curve.push(CurvePoint {
                iteration: done,
                loss: avg,
                val_miou: None,
            });
            writeln!(csv, "{},{:.5},", done, avg).map_err(|e| NnError::io(out, e))?;
        }
    }
    plot_curves(out, &curve)?;
    Ok((vs, net, curve))
}

/// Confusion over `set` with the net in inference mode, on whole frames.
pub fn evaluate(net: &SctNet, set: &LabelledFrames, batch: usize) -> NnResult<ConfusionMatrix> {
    let mut m = ConfusionMatrix::new(set.classes.len());
    let n = set.len() as i64;
    let (h, w) = (set.labels.size()[1], set.labels.size()[2]);
    let mut i = 0;
    while i < n {
        let len = (batch as i64).min(n - i);
        let x = input(&set.rgb.narrow(0, i, len), &set.depth.narrow(0, i, len));
        let logits = tch::no_grad(|| net.forward_t(&x, false));
        let pred = logits
            .upsample_bilinear2d([h, w], false, None, None)
            .argmax(1, false)
            .to_kind(Kind::Uint8);
        let truth = Vec::<u8>::try_from(set.labels.narrow(0, i, len).flatten(0, -1))?;
        let pred = Vec::<u8>::try_from(pred.flatten(0, -1))?;
        m.add(&truth, &pred);
        i += len;
    }
    Ok(m)
}

fn input(rgb_u8: &Tensor, depth: &Tensor) -> Tensor {
    let rgb = rgb_u8.to_kind(Kind::Float) / 255.0;
    normalize_rgb(&Tensor::cat(&[rgb, depth.to_kind(Kind::Float)], 1))
}

/// A random batch of crops, flipped half of the time, with brightness/contrast/colour jitter.
fn batch(set: &LabelledFrames, cfg: &TrainConfig, rng: &mut impl Rng) -> (Tensor, Tensor) {
    let (h, w) = (set.labels.size()[1], set.labels.size()[2]);
    let (ch, cw) = (cfg.crop_height.min(h), cfg.crop_width.min(w));
    let mut xs = Vec::with_capacity(cfg.batch);
    let mut ys = Vec::with_capacity(cfg.batch);
    for _ in 0..cfg.batch {
        let i = rng.random_range(0..set.len() as i64);
        let (y0, x0) = (rng.random_range(0..=h - ch), rng.random_range(0..=w - cw));
        let crop = |t: &Tensor| t.get(i).narrow(-2, y0, ch).narrow(-1, x0, cw);
        let mut rgb = crop(&set.rgb).to_kind(Kind::Float) / 255.0;
        let mut depth = crop(&set.depth).to_kind(Kind::Float);
        let mut label = crop(&set.labels).to_kind(Kind::Int64);
        let gain: Vec<f32> = (0..3).map(|_| rng.random_range(0.85..1.15)).collect();
        let brightness = rng.random_range(0.7..1.3);
        let contrast = rng.random_range(0.8..1.2);
        let mean = rgb.mean(Kind::Float);
        rgb = ((&rgb - &mean) * contrast + &mean)
            * brightness
            * Tensor::from_slice(&gain).view([3, 1, 1]);
        rgb = (&rgb + Tensor::randn_like(&rgb) * 0.01).clamp(0.0, 1.0);
        if rng.random_bool(0.5) {
            rgb = rgb.flip([-1]);
            depth = depth.flip([-1]);
            label = label.flip([-1]);
        }
        xs.push(Tensor::cat(&[rgb, depth], 0));
        ys.push(label);
    }
    (normalize_rgb(&Tensor::stack(&xs, 0)), Tensor::stack(&ys, 0))
}

/// Inverse square-root frequency weights, mean 1, so small classes (monitor, person) count.
fn class_weights(freq: &[f64]) -> Tensor {
    let raw: Vec<f64> = freq.iter().map(|f| 1.0 / (f + 1e-3).sqrt()).collect();
    let mean = raw.iter().sum::<f64>() / raw.len().max(1) as f64;
    let w: Vec<f32> = raw.iter().map(|r| (r / mean) as f32).collect();
    Tensor::from_slice(&w)
}

fn plot_curves(out: &Path, curve: &[CurvePoint]) -> NnResult<()> {
    let loss: Vec<(f64, f64)> = curve.iter().map(|p| (p.iteration as f64, p.loss)).collect();
    let miou: Vec<(f64, f64)> = curve
        .iter()
        .filter_map(|p| p.val_miou.map(|m| (p.iteration as f64, m * 100.0)))
        .collect();
    line_plot(
        &out.join("loss.png"),
        "segmentation training loss",
        "iteration",
        "cross-entropy",
        &[Series::new("train (EMA)", loss)],
    )?;
    line_plot(
        &out.join("miou.png"),
        "held-out mIoU",
        "iteration",
        "mIoU (%)",
        &[Series::new("held-out", miou)],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::classes::{ClassList, SemanticClass};

    /// Frames whose left half is dark and near (class 0), right half bright and far (class 1).
    fn toy_set(n: i64) -> LabelledFrames {
        let (h, w) = (64, 64);
        let left = Tensor::zeros([n, 3, h, w / 2], (Kind::Uint8, Device::Cpu)) + 40;
        let right = Tensor::zeros([n, 3, h, w / 2], (Kind::Uint8, Device::Cpu)) + 200;
        let rgb = Tensor::cat(&[left, right], 3);
        let depth = Tensor::cat(
            &[
                Tensor::full([n, 1, h, w / 2], 0.2, (Kind::Half, Device::Cpu)),
                Tensor::full([n, 1, h, w / 2], 0.6, (Kind::Half, Device::Cpu)),
            ],
            3,
        );
        let labels = Tensor::cat(
            &[
                Tensor::zeros([n, h, w / 2], (Kind::Uint8, Device::Cpu)),
                Tensor::ones([n, h, w / 2], (Kind::Uint8, Device::Cpu)),
            ],
            2,
        );
        let classes = ClassList::new(
            ["near", "far"]
                .iter()
                .map(|n| SemanticClass {
                    name: n.to_string(),
                    color: [0, 0, 0],
                })
                .collect(),
        )
        .expect("classes");
        LabelledFrames {
            rgb,
            depth,
            labels,
            classes,
            sources: Vec::new(),
        }
    }

    #[test]
    fn a_few_steps_lower_the_loss_and_resume_continues() {
        let set = toy_set(4);
        let cfg = TrainConfig {
            iterations: 30,
            batch: 2,
            learning_rate: 1e-2,
            width: 8,
            crop_width: 64,
            crop_height: 64,
            eval_every: 10,
            seed: 7,
        };
        let dir = tempfile::tempdir().expect("tempdir");
        let bar = indicatif::ProgressBar::hidden();
        let (_, net, curve) =
            train(&set, &set, &cfg, dir.path(), TrainStart::Fresh, &bar).expect("train");
        let first = curve.first().expect("curve").loss;
        let last = curve.last().expect("curve").loss;
        // The curve's loss is a running average, so it lags the model.
        assert!(last < first, "loss {first} -> {last}");
        assert!(evaluate(&net, &set, 2).expect("eval").mean_iou() > 0.9);
        for f in [
            "curves.csv",
            "loss.png",
            "miou.png",
            "checkpoint.safetensors",
            "checkpoint.json",
        ] {
            assert!(dir.path().join(f).exists(), "{f}");
        }
        // Resuming from the checkpoint at 30 with a longer schedule runs only the rest.
        let longer = TrainConfig {
            iterations: 40,
            ..cfg
        };
        let (_, _, more) =
            train(&set, &set, &longer, dir.path(), TrainStart::Resume, &bar).expect("resume");
        assert_eq!(more.first().map(|p| p.iteration), Some(40));
    }
}
