//! Conv + BatchNorm blocks with their parameters reachable, so that the exporter can fold
//! each BatchNorm into its convolution.

use tch::nn::{self, ModuleT};
use tch::Tensor;

/// A convolution (no bias) followed by BatchNorm.
#[derive(Debug)]
pub struct ConvBn {
    pub conv: nn::Conv2D,
    pub bn: nn::BatchNorm,
    pub stride: i64,
    pub padding: i64,
}

impl ConvBn {
    /// `k`x`k`, padded by `k / 2` on each side.
    pub fn new(p: nn::Path, c_in: i64, c_out: i64, k: i64, stride: i64) -> Self {
        Self::with_padding(p, c_in, c_out, k, stride, k / 2)
    }

    /// A `k`x`k` stride-`k` convolution without padding: each output reads
    /// its own patch of the input, so the layer is one matrix product.
    pub fn patch(p: nn::Path, c_in: i64, c_out: i64, k: i64) -> Self {
        Self::with_padding(p, c_in, c_out, k, k, 0)
    }

    fn with_padding(p: nn::Path, c_in: i64, c_out: i64, k: i64, stride: i64, padding: i64) -> Self {
        let cfg = nn::ConvConfig {
            stride,
            padding,
            bias: false,
            ..Default::default()
        };
        Self {
            conv: nn::conv2d(&p / "conv", c_in, c_out, k, cfg),
            bn: nn::batch_norm2d(&p / "bn", c_out, Default::default()),
            stride,
            padding,
        }
    }

    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        self.bn.forward_t(&x.apply(&self.conv), train)
    }
}

/// ResNet-style down-sampling block: `act(bn(conv(relu(bn(conv_s(x))))) + shortcut(x))`.
#[derive(Debug)]
pub struct ResidualDown {
    pub main1: ConvBn,
    pub main2: ConvBn,
    /// 1x1 conv + BN when the size or width changes, else identity.
    pub shortcut: Option<ConvBn>,
    pub relu: bool,
}

impl ResidualDown {
    pub fn new(p: nn::Path, c_in: i64, c_out: i64, stride: i64, relu: bool) -> Self {
        Self {
            main1: ConvBn::new(&p / "main1", c_in, c_out, 3, stride),
            main2: ConvBn::new(&p / "main2", c_out, c_out, 3, 1),
            shortcut: (stride != 1 || c_in != c_out)
                .then(|| ConvBn::new(&p / "shortcut", c_in, c_out, 1, stride)),
            relu,
        }
    }

    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let main = self
            .main2
            .forward_t(&self.main1.forward_t(x, train).relu(), train);
        let short = match &self.shortcut {
            Some(s) => s.forward_t(x, train),
            None => x.shallow_clone(),
        };
        let y = main + short;
        if self.relu {
            y.relu()
        } else {
            y
        }
    }
}

/// Transposed convolution (×2 when `up`) + BatchNorm.
#[derive(Debug)]
pub struct ConvTBn {
    conv: nn::ConvTranspose2D,
    bn: nn::BatchNorm,
}

impl ConvTBn {
    pub fn new(p: nn::Path, c_in: i64, c_out: i64, k: i64, up: bool) -> Self {
        let cfg = nn::ConvTransposeConfig {
            stride: if up { 2 } else { 1 },
            padding: k / 2,
            output_padding: if up { 1 } else { 0 },
            bias: false,
            ..Default::default()
        };
        Self {
            conv: nn::conv_transpose2d(&p / "conv", c_in, c_out, k, cfg),
            bn: nn::batch_norm2d(&p / "bn", c_out, Default::default()),
        }
    }

    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        self.bn.forward_t(&x.apply(&self.conv), train)
    }
}

/// The decoder's mirror of [`ResidualDown`]: transposed convolutions up-sample.
#[derive(Debug)]
pub struct ResidualUp {
    main1: ConvTBn,
    main2: ConvBn,
    shortcut: Option<ConvTBn>,
}

impl ResidualUp {
    pub fn new(p: nn::Path, c_in: i64, c_out: i64, up: bool) -> Self {
        Self {
            main1: ConvTBn::new(&p / "main1", c_in, c_out, 3, up),
            main2: ConvBn::new(&p / "main2", c_out, c_out, 3, 1),
            shortcut: (up || c_in != c_out)
                .then(|| ConvTBn::new(&p / "shortcut", c_in, c_out, 1, up)),
        }
    }

    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let main = self
            .main2
            .forward_t(&self.main1.forward_t(x, train).relu(), train);
        let short = match &self.shortcut {
            Some(s) => s.forward_t(x, train),
            None => x.shallow_clone(),
        };
        (main + short).relu()
    }
}
