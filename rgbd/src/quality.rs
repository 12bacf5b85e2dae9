//! Distortion measures for lossy colour codecs.

use image::RgbImage;

/// PSNR in dB over all channels, peak 255; `f64::INFINITY` for identical images.
/// Returns `None` when the sizes differ.
pub fn psnr_db(reference: &RgbImage, decoded: &RgbImage) -> Option<f64> {
    if reference.dimensions() != decoded.dimensions() {
        return None;
    }
    let n = reference.as_raw().len();
    if n == 0 {
        return None;
    }
    let sse: u64 = reference
        .as_raw()
        .iter()
        .zip(decoded.as_raw())
        .map(|(&a, &b)| {
            let d = i64::from(a) - i64::from(b);
            (d * d) as u64
        })
        .sum();
    if sse == 0 {
        return Some(f64::INFINITY);
    }
    let mse = sse as f64 / n as f64;
    Some(10.0 * (255.0_f64 * 255.0 / mse).log10())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psnr_of_known_error() {
        let a = RgbImage::from_pixel(4, 4, image::Rgb([100, 100, 100]));
        let b = RgbImage::from_pixel(4, 4, image::Rgb([110, 100, 100]));
        // MSE = 100 / 3
        let expected = 10.0 * (255.0f64 * 255.0 / (100.0 / 3.0)).log10();
        let got = psnr_db(&a, &b).unwrap();
        assert!((got - expected).abs() < 1e-9);
        assert_eq!(psnr_db(&a, &a), Some(f64::INFINITY));
        assert_eq!(psnr_db(&a, &RgbImage::new(2, 2)), None);
    }
}
