//! Ours (`x = P(E(s))`, `y = x + n`, `ŝ = R(Q(y))`) and VQ-VAE, one module: the parts a
//! config leaves out are simply absent.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use super::blocks::{ConvBn, ConvTBn, ResidualDown, ResidualUp};
use super::channel::{awgn, bpsk_ber_tensor, flip_index_bits, normalize_power};
use super::config::{CodecConfig, CodecKind, PATCH_STEM};
use super::quantizer::{Quantized, VectorQuantizer};

/// The network sees `(x − 0.5) / 0.5`.
pub const INPUT_MEAN: f32 = 0.5;
pub const INPUT_STD: f32 = 0.5;
/// The attention's FC sees the SNR in units of 20 dB.
pub const SNR_SCALE_DB: f64 = 20.0;

/// Semantic encoder E: 2 conv down-sampling blocks, 2 residual down-sampling blocks.
#[derive(Debug)]
pub struct SemanticEncoder {
    pub conv1: ConvBn,
    pub conv2: ConvBn,
    pub res1: ResidualDown,
    pub res2: ResidualDown,
}

impl SemanticEncoder {
    pub fn new(p: nn::Path, cfg: &CodecConfig) -> Self {
        let [c1, c2, c3] = cfg.encoder_widths();
        let (conv1, conv2) = if cfg.patch_stem() {
            (
                ConvBn::patch(&p / "conv1", 3, c1, PATCH_STEM),
                ConvBn::new(&p / "conv2", c1, c2, 1, 1),
            )
        } else {
            (
                ConvBn::new(&p / "conv1", 3, c1, cfg.stem_kernel, 2),
                ConvBn::new(&p / "conv2", c1, c2, 3, 2),
            )
        };
        Self {
            conv1,
            conv2,
            res1: ResidualDown::new(&p / "res1", c2, c3, 2, true),
            // No ReLU at the end: embeddings are signed, like the codebook.
            res2: ResidualDown::new(
                &p / "res2",
                c3,
                cfg.code_dim,
                if cfg.downsample == 16 { 2 } else { 1 },
                false,
            ),
        }
    }

    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        // A patch stem reads whole patches: zeros (the mean colour, after
        // normalization) fill the last ones, so the grid rounds up as two
        // padded stride-2 layers' does.
        let padded;
        let x = if self.conv1.padding == 0 && self.conv1.stride > 1 {
            let s = self.conv1.stride;
            let (h, w) = (x.size()[2], x.size()[3]);
            padded = x.constant_pad_nd([0, (s - w % s) % s, 0, (s - h % s) % s]);
            &padded
        } else {
            x
        };
        let h = self.conv1.forward_t(x, train).relu();
        let h = self.conv2.forward_t(&h, train).relu();
        let h = self.res1.forward_t(&h, train);
        self.res2.forward_t(&h, train)
    }
}

/// SNR attention (Eq. 4): `z' = sigmoid(FC(snr)) ⊙ z`, one weight per channel.
#[derive(Debug)]
pub struct SnrAttention {
    pub fc: nn::Linear,
}

impl SnrAttention {
    pub fn new(p: nn::Path, channels: i64) -> Self {
        Self {
            fc: nn::linear(p / "fc", 1, channels, Default::default()),
        }
    }

    /// `snr_db`: `[B]`.
    pub fn forward(&self, z: &Tensor, snr_db: &Tensor) -> Tensor {
        let s = (snr_db.to_kind(Kind::Float) / SNR_SCALE_DB).unsqueeze(1);
        let w = self.fc.forward(&s).sigmoid();
        z * w.unsqueeze(-1).unsqueeze(-1)
    }
}

/// Decoder R: the mirror of E with transposed convolutions; tanh mapped to [0, 1].
#[derive(Debug)]
pub struct SemanticDecoder {
    res1: ResidualUp,
    res2: ResidualUp,
    up3: ConvTBn,
    up4: nn::ConvTranspose2D,
}

impl SemanticDecoder {
    pub fn new(p: nn::Path, cfg: &CodecConfig) -> Self {
        let [c1, c2, c3] = cfg.widths;
        Self {
            res1: ResidualUp::new(&p / "res1", cfg.code_dim, c3, cfg.downsample == 16),
            res2: ResidualUp::new(&p / "res2", c3, c2, true),
            up3: ConvTBn::new(&p / "up3", c2, c1, 3, true),
            up4: nn::conv_transpose2d(
                &p / "up4",
                c1,
                3,
                5,
                nn::ConvTransposeConfig {
                    stride: 2,
                    padding: 2,
                    output_padding: 1,
                    ..Default::default()
                },
            ),
        }
    }

    /// Image in [0, 1], cropped to `height` x `width`.
    pub fn forward_t(&self, y: &Tensor, train: bool, height: i64, width: i64) -> Tensor {
        let h = self.res1.forward_t(y, train);
        let h = self.res2.forward_t(&h, train);
        let h = self.up3.forward_t(&h, train).relu();
        let out = (h.apply(&self.up4).tanh() + 1.0) * 0.5;
        out.narrow(2, 0, height).narrow(3, 0, width)
    }
}

/// Channel encoder P / decoder Q of the analog path: per code position, D ↔ channel symbols.
#[derive(Debug)]
pub struct ChannelCoder {
    a: nn::Conv2D,
    b: nn::Conv2D,
}

impl ChannelCoder {
    pub fn new(p: nn::Path, c_in: i64, hidden: i64, c_out: i64) -> Self {
        Self {
            a: nn::conv2d(&p / "a", c_in, hidden, 1, Default::default()),
            b: nn::conv2d(&p / "b", hidden, c_out, 1, Default::default()),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.apply(&self.a).relu().apply(&self.b)
    }
}

/// How the code reaches the cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Path {
    /// No channel: the codewords as sent.
    Clean,
    /// Channel-coded symbols over AWGN.
    Analog,
    /// Packed indices over BPSK + AWGN: bit errors.
    Digital,
}

#[derive(Debug)]
pub struct CodecOutput {
    pub image: Tensor,
    pub quantized: Quantized,
    /// Analog path: `‖Q(P(e) + n) − sg(e)‖²`: the channel decoder maps back to the
    /// codewords, so the decoder R sees the same kind of input on both paths.
    pub channel_loss: Option<Tensor>,
}

#[derive(Debug)]
pub struct SemanticCodec {
    pub cfg: CodecConfig,
    pub encoder: SemanticEncoder,
    pub edge_attention: Option<SnrAttention>,
    pub vq: VectorQuantizer,
    channel: Option<(ChannelCoder, ChannelCoder)>,
    cloud_attention: Option<SnrAttention>,
    decoder: SemanticDecoder,
}

impl SemanticCodec {
    pub fn new(p: &nn::Path, cfg: CodecConfig) -> Self {
        let d = cfg.code_dim;
        let semantic = cfg.kind == CodecKind::Semantic;
        let attention = semantic && cfg.attention;
        Self {
            encoder: SemanticEncoder::new(p / "encoder", &cfg),
            edge_attention: attention.then(|| SnrAttention::new(p / "edge_attention", d)),
            vq: VectorQuantizer::new(p / "vq", cfg.codebook_size, d),
            channel: semantic.then(|| {
                (
                    ChannelCoder::new(p / "channel_encoder", d, d, cfg.channel_symbols),
                    ChannelCoder::new(p / "channel_decoder", cfg.channel_symbols, d, d),
                )
            }),
            cloud_attention: attention.then(|| SnrAttention::new(p / "cloud_attention", d)),
            decoder: SemanticDecoder::new(p / "decoder", &cfg),
            cfg,
        }
    }

    /// The encoder's embeddings `[B, D, h, w]`, before SNR attention.
    pub fn embed(&self, image: &Tensor, train: bool) -> Tensor {
        let x = (image - INPUT_MEAN as f64) / INPUT_STD as f64;
        self.encoder.forward_t(&x, train)
    }

    /// Edge half: image `[B, 3, H, W]` in [0, 1] → quantized code.
    pub fn encode(&self, image: &Tensor, snr_db: &Tensor, train: bool) -> Quantized {
        let mut z = self.embed(image, train);
        if let Some(a) = &self.edge_attention {
            z = a.forward(&z, snr_db);
        }
        self.vq.forward(&z, train)
    }

    /// Cloud half from received embeddings `[B, D, h, w]`.
    pub fn decode_embeddings(
        &self,
        embeddings: &Tensor,
        snr_db: &Tensor,
        train: bool,
        height: i64,
        width: i64,
    ) -> Tensor {
        let e = match &self.cloud_attention {
            Some(a) => a.forward(embeddings, snr_db),
            None => embeddings.shallow_clone(),
        };
        self.decoder.forward_t(&e, train, height, width)
    }

    /// Cloud half from received indices `[B, h, w]` (the wire's digital payload).
    pub fn decode_indices(
        &self,
        indices: &Tensor,
        snr_db: &Tensor,
        height: i64,
        width: i64,
    ) -> Tensor {
        let e = self.vq.lookup(indices);
        self.decode_embeddings(&e, snr_db, false, height, width)
    }

    /// Both halves and the channel between them; `snr_db` `[B]`.
    pub fn forward(&self, image: &Tensor, snr_db: &Tensor, path: Path, train: bool) -> CodecOutput {
        let (h, w) = (image.size()[2], image.size()[3]);
        let quantized = self.encode(image, snr_db, train);
        let mut channel_loss = None;
        let received = match (path, &self.channel) {
            (Path::Analog, Some((enc, dec))) => {
                let x = normalize_power(&enc.forward(&quantized.embeddings));
                let y = dec.forward(&awgn(&x, snr_db));
                channel_loss = Some(
                    (&y - quantized.embeddings.detach())
                        .square()
                        .mean(Kind::Float),
                );
                y
            }
            (Path::Digital, _) => {
                let noisy = flip_index_bits(
                    &quantized.indices,
                    self.cfg.index_bits(),
                    self.cfg.codebook_size,
                    &bpsk_ber_tensor(snr_db),
                );
                let e = self.vq.lookup(&noisy);
                // Straight-through: the encoder still learns from the decoder's loss.
                &quantized.embeddings + (e - &quantized.embeddings).detach()
            }
            _ => quantized.embeddings.shallow_clone(),
        };
        let image = self.decode_embeddings(&received, snr_db, train, h, w);
        CodecOutput {
            image,
            quantized,
            channel_loss,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::train::tests::tiny;

    /// A patch stem reads frames whose sides are not multiples of 4 as the
    /// strided stems do: the grid rounds up and the picture comes back whole.
    #[test]
    fn a_patch_stem_codes_any_frame_size_on_the_strided_grid() {
        let cfg = CodecConfig {
            stem_kernel: PATCH_STEM,
            ..tiny(CodecKind::Semantic).model
        };
        cfg.validate().unwrap();
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let net = SemanticCodec::new(&vs.root(), cfg);
        assert_eq!(net.encoder.conv1.stride, 4);
        for (w, h) in [(64, 48), (70, 50), (33, 17)] {
            let image = Tensor::rand([1, 3, h, w], (Kind::Float, tch::Device::Cpu));
            let out = tch::no_grad(|| {
                net.forward(&image, &Tensor::from_slice(&[10f32]), Path::Digital, false)
            });
            let (gw, gh) = cfg.grid(w, h);
            assert_eq!(out.quantized.indices.size(), [1, gh, gw], "{w}x{h}");
            assert_eq!(out.image.size(), [1, 3, h, w], "{w}x{h}");
        }
    }
}
