//! The segmentation network: an SCTNet-style single-branch CNN (Xu et al., AAAI 2024).
//!
//! SCTNet trains a CNN with a transformer branch as a teacher and runs only the CNN at
//! inference. We keep the inference branch: a conv stem down to 1/4, residual stages to 1/32
//! whose deep stages use conv-former blocks (a large depthwise kernel as the token mixer and
//! a 1x1 feed-forward, each residual, the convolutional stand-in for attention that SCTNet's
//! CFBlock uses), a pooled global context, and a light decoder that adds the context back
//! at 1/16 and 1/8 and the 1/4 detail features before the classifier. The transformer
//! teacher is left out (optional in SCTNet's own recipe: it only shapes training).
//! Input: RGB (normalized) plus depth in metres / 5 as a fourth channel; output: class
//! logits at 1/4 of the input resolution.

use tch::nn::{self, ModuleT};
use tch::Tensor;

/// Widths of the network; part of the model manifest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SctNetConfig {
    pub in_channels: i64,
    pub num_classes: i64,
    /// Width at 1/4; the deeper stages use 2x and 4x.
    pub width: i64,
}

fn conv_bn(
    p: nn::Path,
    c_in: i64,
    c_out: i64,
    k: i64,
    stride: i64,
    groups: i64,
) -> nn::SequentialT {
    let conv = nn::ConvConfig {
        stride,
        padding: k / 2,
        groups,
        bias: false,
        ..Default::default()
    };
    nn::seq_t()
        .add(nn::conv2d(&p / "conv", c_in, c_out, k, conv))
        .add(nn::batch_norm2d(&p / "bn", c_out, Default::default()))
}

fn conv_bn_relu(p: nn::Path, c_in: i64, c_out: i64, k: i64, stride: i64) -> nn::SequentialT {
    conv_bn(p, c_in, c_out, k, stride, 1).add_fn(|x| x.relu())
}

/// ResNet basic block; a 1x1 projection on the shortcut when the shape changes.
#[derive(Debug)]
struct BasicBlock {
    body: nn::SequentialT,
    shortcut: Option<nn::SequentialT>,
}

impl BasicBlock {
    fn new(p: nn::Path, c_in: i64, c_out: i64, stride: i64) -> Self {
        let body = nn::seq_t()
            .add(conv_bn_relu(&p / "a", c_in, c_out, 3, stride))
            .add(conv_bn(&p / "b", c_out, c_out, 3, 1, 1));
        let shortcut =
            (stride != 1 || c_in != c_out).then(|| conv_bn(&p / "proj", c_in, c_out, 1, stride, 1));
        Self { body, shortcut }
    }
}

impl ModuleT for BasicBlock {
    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let skip = match &self.shortcut {
            Some(s) => s.forward_t(x, train),
            None => x.shallow_clone(),
        };
        (self.body.forward_t(x, train) + skip).relu()
    }
}

/// Conv-former block: depthwise 7x7 token mixer + 1x1 feed-forward (expansion 2), both residual.
#[derive(Debug)]
struct ConvFormerBlock {
    mixer: nn::SequentialT,
    ffn: nn::SequentialT,
}

impl ConvFormerBlock {
    fn new(p: nn::Path, c: i64) -> Self {
        let mixer = conv_bn(&p / "mix", c, c, 7, 1, c);
        let ffn = nn::seq_t()
            .add(conv_bn_relu(&p / "ffn1", c, 2 * c, 1, 1))
            .add(conv_bn(&p / "ffn2", 2 * c, c, 1, 1, 1));
        Self { mixer, ffn }
    }
}

impl ModuleT for ConvFormerBlock {
    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let x = x + self.mixer.forward_t(x, train);
        (&x + self.ffn.forward_t(&x, train)).relu()
    }
}

/// The network; `forward_t` maps `[N, in_channels, H, W]` to logits `[N, classes, H/4, W/4]`
/// (rounded up; any size, the decoder resizes each level to the one it joins).
#[derive(Debug)]
pub struct SctNet {
    stem: nn::SequentialT,
    stage1: nn::SequentialT,
    stage2: nn::SequentialT,
    stage3: nn::SequentialT,
    stage4: nn::SequentialT,
    context: nn::SequentialT,
    fuse16: nn::SequentialT,
    fuse8: nn::SequentialT,
    fuse4: nn::SequentialT,
    detail4: nn::SequentialT,
    classifier: nn::Conv2D,
}

impl SctNet {
    pub fn new(p: &nn::Path, cfg: SctNetConfig) -> Self {
        let w = cfg.width;
        let stem = nn::seq_t()
            .add(conv_bn_relu(p / "stem1", cfg.in_channels, w / 2, 3, 2))
            .add(conv_bn_relu(p / "stem2", w / 2, w, 3, 2));
        let stage1 = nn::seq_t().add(BasicBlock::new(p / "s1b1", w, w, 1));
        let stage2 = nn::seq_t()
            .add(BasicBlock::new(p / "s2b1", w, 2 * w, 2))
            .add(BasicBlock::new(p / "s2b2", 2 * w, 2 * w, 1));
        let stage3 = nn::seq_t()
            .add(BasicBlock::new(p / "s3b1", 2 * w, 4 * w, 2))
            .add(ConvFormerBlock::new(p / "s3cf", 4 * w));
        let stage4 = nn::seq_t()
            .add(BasicBlock::new(p / "s4b1", 4 * w, 4 * w, 2))
            .add(ConvFormerBlock::new(p / "s4cf", 4 * w));
        let context = conv_bn_relu(p / "ctx", 4 * w, 4 * w, 1, 1);
        let fuse16 = conv_bn_relu(p / "fuse16", 4 * w, 2 * w, 3, 1);
        let fuse8 = conv_bn_relu(p / "fuse8", 2 * w, w, 3, 1);
        let detail4 = conv_bn(p / "detail4", w, w, 1, 1, 1);
        let fuse4 = conv_bn_relu(p / "fuse4", w, w, 3, 1);
        let classifier = nn::conv2d(p / "cls", w, cfg.num_classes, 1, Default::default());
        Self {
            stem,
            stage1,
            stage2,
            stage3,
            stage4,
            context,
            fuse16,
            fuse8,
            fuse4,
            detail4,
            classifier,
        }
    }
}

fn upsample_to(x: &Tensor, like: &Tensor) -> Tensor {
    let size = like.size();
    x.upsample_bilinear2d([size[2], size[3]], false, None, None)
}

impl ModuleT for SctNet {
    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let x4 = self.stage1.forward_t(&self.stem.forward_t(x, train), train);
        let x8 = self.stage2.forward_t(&x4, train);
        let x16 = self.stage3.forward_t(&x8, train);
        let x32 = self.stage4.forward_t(&x16, train);
        let global = self
            .context
            .forward_t(&x32.adaptive_avg_pool2d([1, 1]), train);
        let c32 = &x32 + global;
        let f16 = self
            .fuse16
            .forward_t(&(upsample_to(&c32, &x16) + &x16), train);
        let f8 = self.fuse8.forward_t(&(upsample_to(&f16, &x8) + &x8), train);
        let f4 = self.fuse4.forward_t(
            &(upsample_to(&f8, &x4) + self.detail4.forward_t(&x4, train)),
            train,
        );
        f4.apply(&self.classifier)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn logits_are_a_quarter_of_the_input() {
        let vs = nn::VarStore::new(Device::Cpu);
        let net = SctNet::new(
            &vs.root(),
            SctNetConfig {
                in_channels: 4,
                num_classes: 7,
                width: 16,
            },
        );
        let x = Tensor::randn([2, 4, 96, 128], (Kind::Float, Device::Cpu));
        let y = net.forward_t(&x, false);
        assert_eq!(y.size(), vec![2, 7, 24, 32]);
    }
}
