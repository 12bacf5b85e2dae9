//! H.264 in `eval`'s harness. Unlike the intra codecs, which are measured on
//! frames spread over the dump, H.264 is inter-coded and only fair on the
//! stream it was made for: it codes the dump's first frames consecutively, at
//! the recorded rate, and its bytes and quality are the means over all of them.

use image::RgbImage;
use rand::SeedableRng;
use semlink_nn::codec::channel::{bpsk_ber, flip_bits};
use semlink_nn::codec::quality::{ms_ssim, psnr};
use semlink_rgbd::color::{ColorCodec, H264Codec, H264Decoder, H264Settings};
use tch::{Kind, Tensor};

use super::eval_cmd::{internal, to_tensor, RdPoint};
use semlink_cloud::CloudResult;

/// What one run of the sequence gives: mean bytes, PSNR and MS-SSIM per frame.
#[derive(Debug, Clone, Copy)]
pub struct SequenceQuality {
    pub bytes_per_frame: f64,
    pub psnr_db: f64,
    pub ms_ssim: f64,
}

/// Codes `frames` in order at `settings`; with `snr_db` finite, each frame's
/// bitstream crosses the same BPSK bit-error channel as JPEG's file does.
///
/// The receiver shows the last good frame for one it cannot decode (mid-grey
/// before any), and a P frame after a lost one is not decoded (its reference is
/// gone: [`H264Decoder`] refuses it). The keyframe the cloud then asks for is
/// modelled as arriving with the next frame — an instant downlink, which
/// flatters H.264.
pub fn run_sequence(
    frames: &[RgbImage],
    settings: H264Settings,
    snr_db: f64,
    seed: u64,
    with_ms_ssim: bool,
) -> CloudResult<SequenceQuality> {
    let first = frames.first().ok_or_else(|| internal("no frames"))?;
    let (w, h) = first.dimensions();
    let mut encoder = H264Codec::new(settings).map_err(internal)?;
    let mut decoder = H264Decoder::new(w, h).map_err(internal)?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let ber = bpsk_ber(snr_db);
    let mut shown: Option<Tensor> = None;
    let (mut bytes, mut p, mut s) = (0.0, 0.0, 0.0);
    for (i, rgb) in frames.iter().enumerate() {
        let mut data = encoder.encode(rgb).map_err(internal)?.data;
        bytes += data.len() as f64;
        if ber > 0.0 {
            flip_bits(&mut data, ber, &mut rng);
        }
        match decoder.decode(&data, i as u64 + 1) {
            Ok(img) => shown = Some(to_tensor(&img)),
            Err(_) => encoder.request_keyframe(),
        }
        let x = to_tensor(rgb);
        let y = shown.as_ref().map_or_else(
            || {
                Tensor::full(
                    [1, 3, h as i64, w as i64],
                    0.5,
                    (Kind::Float, tch::Device::Cpu),
                )
            },
            Tensor::shallow_clone,
        );
        p += psnr(&y, &x);
        if with_ms_ssim {
            s += ms_ssim(&y, &x);
        }
    }
    let n = frames.len() as f64;
    Ok(SequenceQuality {
        bytes_per_frame: bytes / n,
        psnr_db: p / n,
        ms_ssim: s / n,
    })
}

/// The rate–distortion curve: one point per quantizer, clean channel.
pub fn rd_points(
    frames: &[RgbImage],
    qps: &[u8],
    keyframe_interval: u32,
    mut tick: impl FnMut(),
) -> CloudResult<Vec<RdPoint>> {
    let pixels = frames
        .first()
        .map_or(1.0, |f| f64::from(f.width() * f.height()));
    qps.iter()
        .map(|&qp| {
            let settings = H264Settings {
                qp,
                keyframe_interval,
            };
            let q = run_sequence(frames, settings, f64::INFINITY, 0, true)?;
            tick();
            Ok(RdPoint {
                label: format!("qp{qp}"),
                bytes_per_frame: q.bytes_per_frame,
                bpp: q.bytes_per_frame * 8.0 / pixels,
                psnr_db: q.psnr_db,
                ms_ssim: q.ms_ssim,
            })
        })
        .collect()
}

/// Encode and decode time per frame over a short consecutive stretch (P frames
/// included: one frame coded again and again would be all skip blocks).
pub fn time_per_frame(frames: &[RgbImage], settings: H264Settings) -> CloudResult<(f64, f64, f64)> {
    let first = frames.first().ok_or_else(|| internal("no frames"))?;
    let (w, h) = first.dimensions();
    let mut encoder = H264Codec::new(settings).map_err(internal)?;
    let mut decoder = H264Decoder::new(w, h).map_err(internal)?;
    let (mut enc, mut dec, mut bytes) = (Vec::new(), Vec::new(), 0.0);
    for (i, rgb) in frames.iter().enumerate() {
        let t = std::time::Instant::now();
        let data = encoder.encode(rgb).map_err(internal)?.data;
        enc.push(t.elapsed().as_secs_f64() * 1e3);
        let t = std::time::Instant::now();
        decoder.decode(&data, i as u64 + 1).map_err(internal)?;
        dec.push(t.elapsed().as_secs_f64() * 1e3);
        bytes += data.len() as f64;
    }
    let median = super::eval_timing::median;
    Ok((median(enc), median(dec), bytes * 8.0 / frames.len() as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames() -> Vec<RgbImage> {
        (0..12)
            .map(|i| {
                RgbImage::from_fn(64, 48, |x, y| {
                    let u = (x + i) as f32;
                    let a = (u * 0.2).sin() * (y as f32 * 0.15).cos();
                    image::Rgb([(128.0 + 90.0 * a) as u8, (100.0 + y as f32) as u8, 90])
                })
            })
            .collect()
    }

    #[test]
    fn a_noisy_channel_costs_quality_and_a_clean_one_does_not() {
        let s = H264Settings {
            qp: 26,
            keyframe_interval: 30,
        };
        let clean = run_sequence(&frames(), s, f64::INFINITY, 1, false).unwrap();
        let noisy = run_sequence(&frames(), s, 0.0, 1, false).unwrap();
        assert!(clean.psnr_db > 30.0, "{clean:?}");
        assert!(
            noisy.psnr_db < clean.psnr_db - 5.0,
            "{noisy:?} vs {clean:?}"
        );
        // Lost frames make the sender code keyframes: never fewer bytes.
        assert!(noisy.bytes_per_frame >= clean.bytes_per_frame);
    }
}
