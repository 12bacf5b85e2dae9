//! The Deep-JSCC baseline (Bourtsoulatze, Kurka, Gündüz 2019): conv encoder with PReLU,
//! power normalization, AWGN, mirrored transposed-conv decoder, sigmoid output. Four
//! stride-2 layers so that its channel-use count equals ours (same grid, same symbols
//! per position).

use tch::nn::{self, Module};
use tch::Tensor;

use super::channel::{awgn, normalize_power};
use super::config::CodecConfig;

#[derive(Debug)]
pub struct DeepJscc {
    enc: Vec<(nn::Conv2D, Option<Tensor>)>,
    dec: Vec<(nn::ConvTranspose2D, Option<Tensor>)>,
}

fn prelu(p: nn::Path, c: i64) -> Tensor {
    p.var("prelu", &[c], nn::Init::Const(0.25))
}

impl DeepJscc {
    pub fn new(p: &nn::Path, cfg: &CodecConfig) -> Self {
        let [c1, c2, c3] = cfg.widths;
        let cs = cfg.channel_symbols;
        let down = |s| nn::ConvConfig {
            stride: s,
            padding: 2,
            ..Default::default()
        };
        let chans = [
            (3, c1, 2),
            (c1, c2, 2),
            (c2, c3, 2),
            (c3, c3, 2),
            (c3, cs, 1),
        ];
        let enc = chans
            .iter()
            .enumerate()
            .map(|(i, &(a, b, s))| {
                let q = p / format!("enc{i}");
                let conv = nn::conv2d(&q, a, b, 5, down(s));
                (conv, (i + 1 < chans.len()).then(|| prelu(q, b)))
            })
            .collect();
        let up = |s| nn::ConvTransposeConfig {
            stride: s,
            padding: 2,
            output_padding: s - 1,
            ..Default::default()
        };
        let back = [
            (cs, c3, 1),
            (c3, c3, 2),
            (c3, c2, 2),
            (c2, c1, 2),
            (c1, 3, 2),
        ];
        let dec = back
            .iter()
            .enumerate()
            .map(|(i, &(a, b, s))| {
                let q = p / format!("dec{i}");
                let conv = nn::conv_transpose2d(&q, a, b, 5, up(s));
                (conv, (i + 1 < back.len()).then(|| prelu(q, b)))
            })
            .collect();
        Self { enc, dec }
    }

    /// Edge half: power-normalized channel symbols `[B, C, h, w]`.
    pub fn encode(&self, image: &Tensor) -> Tensor {
        let mut x = image * 2.0 - 1.0;
        for (conv, a) in &self.enc {
            x = conv.forward(&x);
            if let Some(a) = a {
                x = x.prelu(a);
            }
        }
        normalize_power(&x)
    }

    /// Cloud half: received symbols → image in [0, 1], cropped to `height` x `width`.
    pub fn decode(&self, received: &Tensor, height: i64, width: i64) -> Tensor {
        let mut y = received.shallow_clone();
        for (conv, a) in &self.dec {
            y = conv.forward(&y);
            if let Some(a) = a {
                y = y.prelu(a);
            }
        }
        y.sigmoid().narrow(2, 0, height).narrow(3, 0, width)
    }

    pub fn forward(&self, image: &Tensor, snr_db: &Tensor) -> Tensor {
        let (h, w) = (image.size()[2], image.size()[3]);
        self.decode(&awgn(&self.encode(image), snr_db), h, w)
    }
}
