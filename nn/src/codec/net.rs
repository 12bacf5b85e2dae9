//! One type for every codec family, so that training and evaluation treat them alike.

use tch::nn;
use tch::Tensor;

use super::config::{CodecConfig, CodecKind};
use super::deepjscc::DeepJscc;
use super::model::{Path, SemanticCodec};

#[derive(Debug)]
pub enum CodecNet {
    /// Ours, its no-attention ablation, and VQ-VAE.
    Vq(Box<SemanticCodec>),
    DeepJscc(DeepJscc),
}

/// A reconstruction and, for VQ models, the commitment loss and the indices sent.
#[derive(Debug)]
pub struct Reconstruction {
    pub image: Tensor,
    /// Commitment loss, plus the channel decoder's on the analog path.
    pub commitment: Option<Tensor>,
    pub indices: Option<Tensor>,
}

impl CodecNet {
    pub fn new(p: &nn::Path, cfg: CodecConfig) -> Self {
        match cfg.kind {
            CodecKind::DeepJscc => CodecNet::DeepJscc(DeepJscc::new(p, &cfg)),
            _ => CodecNet::Vq(Box::new(SemanticCodec::new(p, cfg))),
        }
    }

    /// The paths this family can use: what evaluation runs it over.
    pub fn paths(cfg: &CodecConfig) -> &'static [Path] {
        match cfg.kind {
            CodecKind::Semantic => &[Path::Analog, Path::Digital],
            CodecKind::VqVae => &[Path::Digital],
            CodecKind::DeepJscc => &[Path::Analog],
        }
    }

    /// The path trained on at `iteration`: ours alternates analog and digital batches.
    pub fn training_path(cfg: &CodecConfig, iteration: usize) -> Path {
        match cfg.kind {
            CodecKind::Semantic if iteration % 2 == 1 => Path::Digital,
            CodecKind::Semantic | CodecKind::DeepJscc => Path::Analog,
            CodecKind::VqVae => Path::Clean,
        }
    }

    pub fn reconstruct(
        &self,
        image: &Tensor,
        snr_db: &Tensor,
        path: Path,
        train: bool,
    ) -> Reconstruction {
        match self {
            CodecNet::Vq(m) => {
                let out = m.forward(image, snr_db, path, train);
                Reconstruction {
                    image: out.image,
                    commitment: Some(match out.channel_loss {
                        Some(c) => out.quantized.commitment + c,
                        None => out.quantized.commitment,
                    }),
                    indices: Some(out.quantized.indices),
                }
            }
            CodecNet::DeepJscc(m) => Reconstruction {
                image: m.forward(image, snr_db),
                commitment: None,
                indices: None,
            },
        }
    }
}

/// PSNR in dB of images in [0, 1], per batch element.
pub fn psnr_db(a: &Tensor, b: &Tensor) -> Vec<f64> {
    let mse = (a - b)
        .square()
        .mean_dim(&[1i64, 2, 3][..], false, tch::Kind::Double);
    Vec::<f64>::try_from(mse)
        .unwrap_or_default()
        .into_iter()
        .map(|m| 10.0 * (1.0 / m.max(1e-12)).log10())
        .collect()
}
