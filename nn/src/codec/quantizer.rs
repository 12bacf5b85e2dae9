//! Vector quantization (Eq. 5): each embedding becomes its nearest codebook vector.
//! The codebook learns by exponential moving averages (VQ-VAE-2 style), the encoder by
//! the straight-through estimator plus a commitment loss; codes unused for a while are
//! restarted at random embeddings of the current batch, so that the codebook stays in use.

use tch::nn;
use tch::{Kind, Tensor};

const DECAY: f64 = 0.99;
const EPS: f64 = 1e-5;
/// A code whose running count falls below this is restarted.
const DEAD_COUNT: f64 = 0.03;

#[derive(Debug)]
pub struct VectorQuantizer {
    /// `[K, D]`, saved with the model; not trained by the optimizer.
    pub codebook: Tensor,
    ema_count: Tensor,
    ema_sum: Tensor,
    pub k: i64,
    pub d: i64,
}

/// What quantization gives the rest of the model.
#[derive(Debug)]
pub struct Quantized {
    /// `[B, D, H, W]`, straight-through: its gradient reaches the encoder.
    pub embeddings: Tensor,
    /// `[B, H, W]` int64.
    pub indices: Tensor,
    /// `‖z − sg(e)‖²`, mean.
    pub commitment: Tensor,
}

impl VectorQuantizer {
    pub fn new(p: nn::Path, k: i64, d: i64) -> Self {
        let mut codebook = p.zeros_no_train("codebook", &[k, d]);
        tch::no_grad(|| codebook.copy_(&Tensor::randn([k, d], (Kind::Float, p.device()))));
        // Counts start at zero: the first training batch restarts every code at one of
        // its embeddings, i.e. the codebook is initialised from data.
        let ema_count = p.zeros_no_train("ema_count", &[k]);
        let ema_sum = p.zeros_no_train("ema_sum", &[k, d]);
        Self {
            codebook,
            ema_count,
            ema_sum,
            k,
            d,
        }
    }

    /// Indices of the nearest codebook vectors of `flat` `[N, D]`.
    pub fn nearest(&self, flat: &Tensor) -> Tensor {
        let dist = flat.square().sum_dim_intlist(1, true, Kind::Float)
            - flat.matmul(&self.codebook.tr()) * 2.0
            + self
                .codebook
                .square()
                .sum_dim_intlist(1, false, Kind::Float)
                .unsqueeze(0);
        dist.argmin(1, false)
    }

    /// `[B, H, W]` indices → `[B, D, H, W]` codebook vectors.
    pub fn lookup(&self, indices: &Tensor) -> Tensor {
        let s = indices.size();
        self.codebook
            .index_select(0, &indices.flatten(0, -1))
            .view([s[0], s[1], s[2], self.d])
            .permute([0, 3, 1, 2])
            .contiguous()
    }

    pub fn forward(&self, z: &Tensor, train: bool) -> Quantized {
        let s = z.size();
        let flat = z.permute([0, 2, 3, 1]).reshape([-1, self.d]);
        let idx = tch::no_grad(|| self.nearest(&flat.detach()));
        if train {
            tch::no_grad(|| self.ema_update(&flat.detach(), &idx));
        }
        let q = self.codebook.index_select(0, &idx);
        let commitment = (&flat - q.detach()).square().mean(Kind::Float);
        let st = &flat + (q - &flat).detach();
        Quantized {
            embeddings: st
                .view([s[0], s[2], s[3], self.d])
                .permute([0, 3, 1, 2])
                .contiguous(),
            indices: idx.view([s[0], s[2], s[3]]),
            commitment,
        }
    }

    fn ema_update(&self, flat: &Tensor, idx: &Tensor) {
        let onehot = idx.one_hot(self.k).to_kind(Kind::Float);
        let count = onehot.sum_dim_intlist(0, false, Kind::Float);
        let sum = onehot.tr().matmul(flat);
        let mut ema_count = self.ema_count.shallow_clone();
        let mut ema_sum = self.ema_sum.shallow_clone();
        ema_count.copy_(&(&ema_count * DECAY + count * (1.0 - DECAY)));
        ema_sum.copy_(&(&ema_sum * DECAY + sum * (1.0 - DECAY)));
        let n = ema_count.sum(Kind::Float);
        let smoothed = (&ema_count + EPS) / (&n + EPS * self.k as f64) * &n;
        let mut codebook = self.codebook.shallow_clone();
        codebook.copy_(&(&ema_sum / smoothed.unsqueeze(1)));
        // Dead codes: restart at random embeddings of this batch.
        let dead = ema_count.lt(DEAD_COUNT).nonzero().squeeze_dim(1);
        let n_dead = dead.size()[0];
        if n_dead > 0 && flat.size()[0] > 0 {
            let pick = Tensor::randint(flat.size()[0], [n_dead], (Kind::Int64, flat.device()));
            let fresh = flat.index_select(0, &pick);
            let _ = codebook.index_copy_(0, &dead, &fresh);
            let _ = ema_sum.index_copy_(0, &dead, &fresh);
            let _ = ema_count.index_fill_(0, &dead, 1.0);
        }
    }

    /// Share of the K codes that `indices` use.
    pub fn usage(&self, indices: &Tensor) -> f64 {
        let used = indices
            .flatten(0, -1)
            .bincount::<Tensor>(None, self.k)
            .gt(0);
        used.to_kind(Kind::Float)
            .mean(Kind::Float)
            .double_value(&[])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_code_and_straight_through() {
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let vq = VectorQuantizer::new(vs.root(), 4, 2);
        tch::no_grad(|| {
            let mut cb = vq.codebook.shallow_clone();
            cb.copy_(&Tensor::from_slice(&[0f32, 0., 1., 0., 0., 1., 1., 1.]).view([4, 2]));
        });
        // Two positions: (0.9, 0.1) → code 1, (0.6, 0.7) → code 3.
        let z = Tensor::from_slice(&[0.9f32, 0.6, 0.1, 0.7])
            .view([1, 2, 1, 2])
            .set_requires_grad(true);
        let q = vq.forward(&z, false);
        assert_eq!(
            Vec::<i64>::try_from(q.indices.flatten(0, -1)).expect("v"),
            [1, 3]
        );
        assert_eq!(q.embeddings.size(), [1, 2, 1, 2]);
        let e = Vec::<f32>::try_from(q.embeddings.flatten(0, -1)).expect("v");
        assert_eq!(e, [1.0, 1.0, 0.0, 1.0]);
        q.embeddings.sum(Kind::Float).backward();
        let g = Vec::<f32>::try_from(z.grad().flatten(0, -1)).expect("v");
        assert_eq!(g, [1.0; 4], "straight-through gradient");
        assert!((vq.usage(&q.indices) - 0.5).abs() < 1e-9);
    }

    #[test]
    fn ema_moves_codes_to_the_data_and_restarts_dead_ones() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let vq = VectorQuantizer::new(vs.root(), 8, 2);
        let data = Tensor::randn([64, 2, 4, 4], (Kind::Float, tch::Device::Cpu)) * 0.1 + 5.0;
        for _ in 0..400 {
            let _ = vq.forward(&data, true);
        }
        let q = vq.forward(&data, false);
        let err = (q.embeddings - &data)
            .square()
            .mean(Kind::Float)
            .double_value(&[]);
        assert!(err < 0.01, "quantization error {err}");
        assert!(
            vq.usage(&q.indices) > 0.5,
            "codes in use {}",
            vq.usage(&q.indices)
        );
    }
}
