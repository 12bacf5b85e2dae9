//! The simulated channel. Analog path: power-normalized real symbols, `y = x + n`,
//! `n ~ N(0, σ²)` with `σ² = 10^(−SNR/10)`: one channel use is one *real* symbol, of unit
//! average power per frame. Digital path: the packed bits over BPSK at the same SNR
//! (one bit per real channel use, hard decisions), i.e. independent bit flips at
//! `BER = Q(√(2·SNR)) = ½·erfc(√SNR)`.

use rand::Rng;
use tch::{Kind, Tensor};

/// Scales each sample (dim 0) to unit average power per real symbol.
pub fn normalize_power(x: &Tensor) -> Tensor {
    let b = x.size()[0];
    let flat = x.reshape([b, -1]);
    let n = flat.size()[1] as f64;
    let power = flat.square().sum_dim_intlist(1, true, Kind::Float) / n;
    (flat / (power + 1e-12).sqrt()).reshape(x.size())
}

/// Noise standard deviation for unit signal power at `snr_db`.
pub fn noise_std(snr_db: f64) -> f64 {
    10f64.powf(-snr_db / 20.0)
}

/// `x + n` with per-sample SNRs (`snr_db`: `[B]`, dB).
pub fn awgn(x: &Tensor, snr_db: &Tensor) -> Tensor {
    let b = x.size()[0];
    let mut shape = vec![b];
    shape.extend(std::iter::repeat_n(1, x.dim() - 1));
    let std = Tensor::from(10.0f64)
        .to_kind(Kind::Float)
        .pow(&(-snr_db.to_kind(Kind::Float) / 20.0))
        .reshape(&shape[..]);
    x + x.randn_like() * std
}

/// BPSK bit error rate with hard decisions at `snr_db` (Es/N0 per real symbol).
pub fn bpsk_ber(snr_db: f64) -> f64 {
    0.5 * libm::erfc(10f64.powf(snr_db / 10.0).sqrt())
}

/// [`bpsk_ber`] per element of a `[B]` SNR tensor.
pub fn bpsk_ber_tensor(snr_db: &Tensor) -> Tensor {
    (Tensor::from(10.0f64)
        .to_kind(Kind::Float)
        .pow(&(snr_db.to_kind(Kind::Float) / 10.0)))
    .sqrt()
    .erfc()
        * 0.5
}

/// Flips each bit of `data` independently with probability `ber`.
pub fn flip_bits(data: &mut [u8], ber: f64, rng: &mut impl Rng) -> usize {
    if ber <= 0.0 {
        return 0;
    }
    let mut flips = 0;
    if ber < 0.01 {
        // Geometric gaps between flips: O(flips), not O(bits), at realistic BERs.
        let total = data.len() as u64 * 8;
        // ln(1 − ber) without losing a tiny ber to rounding (BER at 20 dB is ~1e-45).
        let ln_q = (-ber).ln_1p();
        let mut pos: u64 = 0;
        loop {
            let u: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
            let gap = (u.ln() / ln_q).floor();
            if !gap.is_finite() || gap >= (total - pos) as f64 {
                break;
            }
            pos += gap as u64;
            if pos >= total {
                break;
            }
            data[(pos / 8) as usize] ^= 1 << (pos % 8);
            flips += 1;
            pos += 1;
        }
    } else {
        for byte in data.iter_mut() {
            for bit in 0..8 {
                if rng.random_bool(ber.min(1.0)) {
                    *byte ^= 1 << bit;
                    flips += 1;
                }
            }
        }
    }
    flips
}

/// Index tensor `[B, ...]` (int64, values < 2^bits) with each of its `bits` bits flipped
/// with probability `ber[b]` (`[B]`, one BER per sample); flipped values ≥ `k` wrap
/// modulo `k` (the cloud would do the same with a received index out of range).
pub fn flip_index_bits(indices: &Tensor, bits: u32, k: i64, ber: &Tensor) -> Tensor {
    let mut shape = vec![indices.size()[0]];
    shape.extend(std::iter::repeat_n(1, indices.dim() - 1));
    let ber = ber.to_kind(Kind::Float).reshape(&shape[..]);
    let mut mask = indices.zeros_like();
    for b in 0..bits {
        let flip = indices
            .to_kind(Kind::Float)
            .rand_like()
            .lt_tensor(&ber)
            .to_kind(Kind::Int64);
        mask += flip * (1i64 << b);
    }
    indices.bitwise_xor_tensor(&mask).remainder(k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn unit_power_and_the_requested_snr() {
        tch::manual_seed(3);
        let x = Tensor::randn([4, 8, 30, 40], (Kind::Float, tch::Device::Cpu)) * 3.7 + 0.5;
        let xn = normalize_power(&x);
        for i in 0..4 {
            let p = xn.get(i).square().mean(Kind::Float).double_value(&[]);
            assert!((p - 1.0).abs() < 1e-4, "power {p}");
        }
        for snr in [0.0, 5.0, 10.0, 20.0] {
            // 4 x 38 400 symbols per SNR, repeated: ~1.5 M noise samples.
            let mut noise_power = 0.0;
            for _ in 0..10 {
                let y = awgn(&xn, &Tensor::from_slice(&[snr as f32; 4]));
                noise_power += (&y - &xn).square().mean(Kind::Float).double_value(&[]) / 10.0;
            }
            let measured = 10.0 * (1.0 / noise_power).log10();
            assert!(
                (measured - snr).abs() < 0.1,
                "asked {snr} dB, got {measured:.3}"
            );
        }
        // Per-sample SNRs.
        let y = awgn(&xn, &Tensor::from_slice(&[0.0f32, 20.0, 0.0, 20.0]));
        let n = (&y - &xn)
            .square()
            .mean_dim(&[1i64, 2, 3][..], false, Kind::Float);
        let n = Vec::<f64>::try_from(n.to_kind(Kind::Double)).expect("vec");
        assert!(n[0] > 50.0 * n[1], "{n:?}");
    }

    #[test]
    fn ber_of_bpsk_and_measured_flips() {
        assert!((bpsk_ber(0.0) - 0.0786).abs() < 1e-3);
        assert!((bpsk_ber(10.0) - 3.87e-6).abs() < 1e-7);
        let t = Vec::<f64>::try_from(
            bpsk_ber_tensor(&Tensor::from_slice(&[0.0f32, 10.0])).to_kind(Kind::Double),
        )
        .expect("v");
        assert!(
            (t[0] - 0.0786).abs() < 1e-3 && (t[1] - 3.87e-6).abs() < 1e-7,
            "{t:?}"
        );
        // No flips at all at 20 dB (BER ~1e-45), however many bits.
        let mut clean = vec![0u8; 1 << 20];
        assert_eq!(
            flip_bits(
                &mut clean,
                bpsk_ber(20.0),
                &mut rand::rngs::StdRng::seed_from_u64(2)
            ),
            0
        );
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        for ber in [0.2, 0.0786, 1e-3] {
            let mut data = vec![0u8; 200_000];
            let flips = flip_bits(&mut data, ber, &mut rng);
            let ones: u32 = data.iter().map(|b| b.count_ones()).sum();
            assert_eq!(ones as usize, flips);
            let rate = flips as f64 / 1.6e6;
            assert!((rate / ber - 1.0).abs() < 0.05, "ber {ber}: {rate}");
        }
        let idx = Tensor::from_slice(&[5i64; 100_000]);
        let flipped = flip_index_bits(
            &idx.view([1000, 100]),
            8,
            200,
            &Tensor::from_slice(&[0.05f32; 1000]),
        );
        let changed = flipped
            .ne(5)
            .to_kind(Kind::Float)
            .mean(Kind::Float)
            .double_value(&[]);
        // P(any of 8 bits flips) = 1 - 0.95^8 = 0.337
        assert!((changed - 0.337).abs() < 0.01, "{changed}");
        assert!(flipped.max().int64_value(&[]) < 200);
    }
}
