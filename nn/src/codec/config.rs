//! What a codec model is: the architecture's sizes and which parts it has.

use serde::{Deserialize, Serialize};

/// The families compared in `semlink-cloud eval`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum CodecKind {
    /// Ours: E → SNR attention → VQ → channel coding (analog) or packed indices (digital)
    /// → SNR attention → R.
    Semantic,
    /// VQ-VAE: E → VQ → R, no attention, no channel coding (digital path only).
    VqVae,
    /// Deep-JSCC (Bourtsoulatze et al. 2019): PReLU conv encoder, power normalization,
    /// AWGN, mirrored decoder; analog only.
    DeepJscc,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CodecConfig {
    pub kind: CodecKind,
    /// Channels after conv1, conv2 and the first residual block (the decoder
    /// mirrors them).
    pub widths: [i64; 3],
    /// The edge encoder's own widths, when narrower than the decoder's (a fast
    /// encoder distilled for a trained decoder, [`super::distill`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoder_widths: Option<[i64; 3]>,
    /// D: the embedding (and codebook vector) size.
    pub code_dim: i64,
    /// K: codebook vectors.
    pub codebook_size: i64,
    /// 16 (both residual blocks down-sample) or 8 (the second keeps the size).
    pub downsample: i64,
    /// Real channel symbols per code position on the analog path.
    pub channel_symbols: i64,
    /// SNR attention on both ends (off for the ablation).
    pub attention: bool,
    /// conv1's kernel: 5, or 3 for an edge encoder a third cheaper in its most
    /// expensive layer (models from before it existed have 5); both stride 2,
    /// then conv2 is 3x3 stride 2. [`PATCH_STEM`] instead: conv1 is a 4x4
    /// stride-4 patch embedding and conv2 a 1x1 — the full-resolution layers
    /// become plain matrix products (a frame's sides must then be multiples
    /// of 4 on the edge).
    #[serde(default = "default_stem_kernel")]
    pub stem_kernel: i64,
}

/// The `stem_kernel` of a patch stem: conv1 reads 4x4 patches, stride 4.
pub const PATCH_STEM: i64 = 4;

fn default_stem_kernel() -> i64 {
    5
}

impl CodecConfig {
    pub fn semantic() -> Self {
        Self {
            kind: CodecKind::Semantic,
            widths: [32, 64, 96],
            encoder_widths: None,
            code_dim: 64,
            codebook_size: 256,
            downsample: 16,
            channel_symbols: 8,
            attention: true,
            stem_kernel: 5,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if self
            .widths
            .iter()
            .chain(self.encoder_widths.iter().flatten())
            .any(|&w| !(1..=1024).contains(&w))
            || !(1..=1024).contains(&self.code_dim)
        {
            return Err("widths and code_dim must be in 1..=1024".into());
        }
        if !(2..=65536).contains(&self.codebook_size) {
            return Err("codebook_size must be in 2..=65536".into());
        }
        if !matches!(self.downsample, 8 | 16) {
            return Err("downsample must be 8 or 16".into());
        }
        if !matches!(self.stem_kernel, 3 | PATCH_STEM | 5) {
            return Err(format!(
                "stem_kernel must be 3, 5 or {PATCH_STEM} (a patch stem)"
            ));
        }
        if !(1..=256).contains(&self.channel_symbols) {
            return Err("channel_symbols must be in 1..=256".into());
        }
        Ok(())
    }

    /// Whether conv1 is a 4x4 stride-4 patch embedding ([`PATCH_STEM`]).
    pub fn patch_stem(&self) -> bool {
        self.stem_kernel == PATCH_STEM
    }

    /// The edge encoder's widths: its own, or the decoder's mirror.
    pub fn encoder_widths(&self) -> [i64; 3] {
        self.encoder_widths.unwrap_or(self.widths)
    }

    /// Bits per code index: ceil(log2 K).
    pub fn index_bits(&self) -> u32 {
        (self.codebook_size.max(2) as u64 - 1).ilog2() + 1
    }

    /// Code grid for an image: each stride-2 layer halves, rounding up.
    pub fn grid(&self, width: i64, height: i64) -> (i64, i64) {
        let steps = self.downsample.ilog2();
        let mut wh = (width, height);
        for _ in 0..steps {
            wh = ((wh.0 + 1) / 2, (wh.1 + 1) / 2);
        }
        wh
    }

    /// Real channel uses per frame on the analog path.
    pub fn channel_uses(&self, width: i64, height: i64) -> i64 {
        let (w, h) = self.grid(width, height);
        w * h * self.channel_symbols
    }

    /// Payload bits per frame on the digital path (before the wire header).
    pub fn digital_bits(&self, width: i64, height: i64) -> i64 {
        let (w, h) = self.grid(width, height);
        w * h * self.index_bits() as i64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes() {
        let c = CodecConfig::semantic();
        assert_eq!(c.index_bits(), 8);
        assert_eq!(c.grid(640, 480), (40, 30));
        assert_eq!(c.grid(100, 75), (7, 5));
        assert_eq!(c.digital_bits(640, 480), 1200 * 8);
        let k = CodecConfig {
            codebook_size: 1000,
            ..c
        };
        assert_eq!(k.index_bits(), 10);
        let k2 = CodecConfig {
            codebook_size: 1024,
            ..c
        };
        assert_eq!(k2.index_bits(), 10);
        assert!(CodecConfig { downsample: 4, ..c }.validate().is_err());
    }
}
