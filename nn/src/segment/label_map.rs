//! `LabelMap`: a segmentation result, the per-pixel class distribution of one frame.

use tch::{Kind, Tensor};

use crate::{NnError, NnResult};

/// Per-pixel softmax probabilities, pixel-major (`probs[(y * width + x) * classes + c]`) so
/// that the mapper reads one pixel's distribution as one slice.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelMap {
    width: u32,
    height: u32,
    classes: usize,
    probs: Vec<f32>,
}

impl LabelMap {
    /// From logits `[1, C, H, W]` (any float kind), resized bilinearly to `width` x `height`.
    pub fn from_logits(logits: &Tensor, width: u32, height: u32) -> NnResult<Self> {
        let size = logits.size();
        if size.len() != 4 || size[0] != 1 || size[1] < 1 {
            return Err(NnError::Shape(format!(
                "segmentation output must be [1, classes, H, W], got {size:?}"
            )));
        }
        let classes = size[1] as usize;
        let probs = logits
            .f_to_kind(Kind::Float)?
            .f_upsample_bilinear2d([height as i64, width as i64], false, None, None)?
            .f_softmax(1, Kind::Float)?
            .f_squeeze_dim(0)?
            .f_permute([1, 2, 0])?
            .f_contiguous()?;
        let probs = Vec::<f32>::try_from(probs.f_flatten(0, -1)?)?;
        Ok(Self {
            width,
            height,
            classes,
            probs,
        })
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    pub fn classes(&self) -> usize {
        self.classes
    }

    /// The distribution at a pixel (inside the map).
    pub fn probs_at(&self, x: u32, y: u32) -> &[f32] {
        let i = (y as usize * self.width as usize + x as usize) * self.classes;
        &self.probs[i..i + self.classes]
    }

    /// The most likely class at a pixel.
    pub fn label_at(&self, x: u32, y: u32) -> u8 {
        argmax(self.probs_at(x, y))
    }

    /// The most likely class of every pixel, row-major.
    pub fn labels(&self) -> Vec<u8> {
        self.probs.chunks_exact(self.classes).map(argmax).collect()
    }
}

fn argmax(p: &[f32]) -> u8 {
    let mut best = 0;
    for (i, v) in p.iter().enumerate() {
        if *v > p[best] {
            best = i;
        }
    }
    best as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probabilities_sum_to_one_and_argmax_matches() {
        // Class 2 wins on the left half, class 0 on the right.
        let mut logits = vec![0f32; 3 * 2 * 4];
        for y in 0..2 {
            for x in 0..4 {
                let c = if x < 2 { 2 } else { 0 };
                logits[c * 8 + y * 4 + x] = 5.0;
            }
        }
        let t = Tensor::from_slice(&logits).reshape([1, 3, 2, 4]);
        let map = LabelMap::from_logits(&t, 4, 2).expect("label map");
        assert_eq!(map.labels(), vec![2, 2, 0, 0, 2, 2, 0, 0]);
        let s: f32 = map.probs_at(1, 1).iter().sum();
        assert!((s - 1.0).abs() < 1e-5);
        assert!(LabelMap::from_logits(&Tensor::zeros([3, 2], tch::kind::FLOAT_CPU), 4, 2).is_err());
    }
}
