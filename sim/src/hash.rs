//! Stateless, deterministic per-pixel randomness: the same (seed, frame, pixel)
//! gives the same value whichever thread renders the row.

/// SplitMix64 finaliser: a good 64-bit mix of `x`.
#[inline]
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Hash of several words.
#[inline]
pub fn hash(words: &[u64]) -> u64 {
    words
        .iter()
        .fold(0x243F_6A88_85A3_08D3u64, |h, &w| mix64(h ^ w))
}

/// Uniform in [0, 1) from a hash.
#[inline]
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Standard normal from a hash (Box–Muller on its two halves).
#[inline]
pub fn gaussian(h: u64) -> f64 {
    let u1 = ((h >> 32) as f64 + 0.5) * (1.0 / 4_294_967_296.0);
    let u2 = ((h & 0xFFFF_FFFF) as f64) * (1.0 / 4_294_967_296.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Roughly standard normal from one hash, cheaply: the sum of four 16-bit
/// uniforms (Irwin–Hall, n = 4), scaled to unit variance; tails end at ±3.46.
#[inline]
pub fn approx_gaussian(h: u64) -> f64 {
    let sum: u64 = (0..4).map(|i| (h >> (16 * i)) & 0xFFFF).sum();
    (sum as f64 / 65536.0 - 2.0) * 3f64.sqrt()
}

/// Lattice value in [0, 1) for integer cell coordinates.
#[inline]
pub fn lattice(seed: u64, x: i64, y: i64, z: i64) -> f64 {
    unit(hash(&[seed, x as u64, y as u64, z as u64]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_has_unit_moments() {
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|i| gaussian(hash(&[7, i]))).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "{mean}");
        assert!((var - 1.0).abs() < 0.05, "{var}");
        assert!(xs.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn approx_gaussian_has_unit_variance() {
        let n = 20_000u64;
        let xs: Vec<f64> = (0..n).map(|i| approx_gaussian(mix64(i))).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "{mean} {var}"
        );
    }

    #[test]
    fn unit_is_in_range() {
        for i in 0..1000 {
            let u = unit(mix64(i));
            assert!((0.0..1.0).contains(&u));
        }
    }
}
