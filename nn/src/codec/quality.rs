//! Image quality: PSNR and MS-SSIM (Wang, Simoncelli, Bovik 2003: 5 scales, 11-tap
//! Gaussian σ 1.5, the published scale weights), on images in [0, 1].

use tch::{Kind, Tensor};

const WEIGHTS: [f64; 5] = [0.0448, 0.2856, 0.3001, 0.2363, 0.1333];
const WINDOW: i64 = 11;

/// PSNR in dB of one pair `[1, 3, H, W]` (or any equal shapes).
pub fn psnr(a: &Tensor, b: &Tensor) -> f64 {
    let mse = (a - b).square().mean(Kind::Double).double_value(&[]);
    10.0 * (1.0 / mse.max(1e-12)).log10()
}

fn gaussian(channels: i64) -> Tensor {
    let g: Vec<f32> = (0..WINDOW)
        .map(|i| {
            let x = (i - WINDOW / 2) as f32;
            (-x * x / (2.0 * 1.5 * 1.5)).exp()
        })
        .collect();
    let g = Tensor::from_slice(&g);
    let g = &g / g.sum(Kind::Float);
    let k = g.unsqueeze(1).matmul(&g.unsqueeze(0));
    k.expand([channels, 1, WINDOW, WINDOW], true).contiguous()
}

fn blur(x: &Tensor, k: &Tensor) -> Tensor {
    x.conv2d(k, None::<Tensor>, [1, 1], [0, 0], [1, 1], x.size()[1])
}

/// (SSIM mean, contrast-structure mean) at one scale.
fn ssim_cs(a: &Tensor, b: &Tensor, k: &Tensor) -> (f64, f64) {
    let (c1, c2) = (0.01f64.powi(2), 0.03f64.powi(2));
    let (ma, mb) = (blur(a, k), blur(b, k));
    let saa = blur(&(a * a), k) - &ma * &ma;
    let sbb = blur(&(b * b), k) - &mb * &mb;
    let sab = blur(&(a * b), k) - &ma * &mb;
    let cs = (&sab * 2.0 + c2) / (&saa + &sbb + c2);
    let l = (&ma * &mb * 2.0 + c1) / (&ma * &ma + &mb * &mb + c1);
    let ssim = (&l * &cs).mean(Kind::Double).double_value(&[]);
    (ssim, cs.mean(Kind::Double).double_value(&[]))
}

/// MS-SSIM of one pair `[1, C, H, W]`; scales whose image is smaller than the window
/// are left out (and the weights renormalized), so small frames still get a value.
pub fn ms_ssim(a: &Tensor, b: &Tensor) -> f64 {
    let k = gaussian(a.size()[1]);
    let (mut a, mut b) = (a.to_kind(Kind::Float), b.to_kind(Kind::Float));
    let mut scales = Vec::new();
    for (i, _) in WEIGHTS.iter().enumerate() {
        let (h, w) = (a.size()[2], a.size()[3]);
        if h < WINDOW || w < WINDOW {
            break;
        }
        scales.push(ssim_cs(&a, &b, &k));
        if i + 1 < WEIGHTS.len() {
            a = a.avg_pool2d([2, 2], [2, 2], [0, 0], false, true, None::<i64>);
            b = b.avg_pool2d([2, 2], [2, 2], [0, 0], false, true, None::<i64>);
        }
    }
    let Some(&(last_ssim, _)) = scales.last() else {
        return f64::NAN;
    };
    let n = scales.len();
    let total: f64 = WEIGHTS[..n].iter().sum();
    let mut v = 1.0;
    for (i, &(_, cs)) in scales.iter().enumerate() {
        let value = if i + 1 == n { last_ssim } else { cs };
        v *= value.max(1e-6).powf(WEIGHTS[i] / total);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_images_are_perfect_and_noise_lowers_both() {
        tch::manual_seed(1);
        let a = Tensor::rand([1, 3, 120, 160], (Kind::Float, tch::Device::Cpu));
        assert!((ms_ssim(&a, &a) - 1.0).abs() < 1e-6);
        assert!(psnr(&a, &a) > 100.0);
        let noisy = (&a + a.randn_like() * 0.1).clamp(0.0, 1.0);
        let noisier = (&a + a.randn_like() * 0.3).clamp(0.0, 1.0);
        assert!(ms_ssim(&a, &noisy) > ms_ssim(&a, &noisier));
        let p = psnr(&a, &noisy);
        assert!((19.0..21.5).contains(&p), "{p}");
    }
}
