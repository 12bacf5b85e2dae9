//! `eval`'s time per frame against image size: edge encode, cloud decode, and
//! encode + transmit + decode at each link rate, for every method.

use std::collections::BTreeMap;
use std::time::Instant;

use image::RgbImage;
use semlink_encoder::runner::OnnxEncoder;
use semlink_nn::codec::CodecNet;
use semlink_rgbd::color::{decode_jpeg, ColorCodec, JpegCodec};
use tch::Tensor;

use super::eval_cmd::{internal, parse_size, to_tensor, EvalArgs, Method, Timing};
use semlink_cloud::CloudResult;

pub(super) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn time_ms(reps: usize, mut f: impl FnMut() -> CloudResult<()>) -> CloudResult<f64> {
    f()?; // warm-up
    let mut t = Vec::new();
    for _ in 0..reps {
        let s = Instant::now();
        f()?;
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(t))
}

/// `first` (resized) for the intra codecs; the first frames of `stream` for H.264.
pub(super) fn time_vs_size(
    args: &EvalArgs,
    methods: &[Method],
    first: &RgbImage,
    stream: &[RgbImage],
) -> CloudResult<BTreeMap<String, Vec<Timing>>> {
    let mut timing: BTreeMap<String, Vec<Timing>> = BTreeMap::new();
    let sizes: Vec<(u32, u32)> = args
        .sizes
        .iter()
        .map(|s| parse_size(s))
        .collect::<CloudResult<_>>()?;
    for &(w, h) in &sizes {
        let rgb = image::imageops::resize(first, w, h, image::imageops::FilterType::Triangle);
        let x = to_tensor(&rgb);
        let snr = Tensor::from_slice(&[10.0f32]);
        // One row: encode and decode ms, bits, and end to end at each link rate.
        let row = |encode_ms: f64, decode_ms: f64, bits: f64| Timing {
            size: format!("{w}x{h}"),
            encode_ms,
            decode_ms,
            bits,
            end_to_end_ms: args
                .links_mbps
                .iter()
                .map(|&r| (format!("{r}"), encode_ms + decode_ms + bits / (r * 1e3)))
                .collect(),
        };
        for m in methods.iter().filter(|m| !m.name.contains("-no-attention")) {
            let c = m.model.details.config;
            let t = match (&m.model.net, &m.onnx) {
                (CodecNet::Vq(net), Some(onnx)) => {
                    let runner =
                        OnnxEncoder::from_bytes(onnx, w as usize, h as usize).map_err(internal)?;
                    let mut grid = None;
                    let enc = time_ms(5, || {
                        grid = Some(runner.encode(rgb.as_raw(), 10.0).map_err(internal)?);
                        Ok(())
                    })?;
                    let grid = grid.ok_or_else(|| internal("no grid"))?;
                    let idx = Tensor::from_slice(
                        &grid.indices.iter().map(|&v| v as i64).collect::<Vec<_>>(),
                    )
                    .view([1, grid.height as i64, grid.width as i64]);
                    let dec = time_ms(3, || {
                        let _ = tch::no_grad(|| net.decode_indices(&idx, &snr, h as i64, w as i64));
                        Ok(())
                    })?;
                    let bits = grid.pack().len() as f64 * 8.0;
                    row(enc, dec, bits)
                }
                (CodecNet::DeepJscc(net), _) => {
                    let mut sym = None;
                    let enc = time_ms(3, || {
                        sym = Some(tch::no_grad(|| net.encode(&x)));
                        Ok(())
                    })?;
                    let sym = sym.ok_or_else(|| internal("no symbols"))?;
                    let dec = time_ms(3, || {
                        let _ = tch::no_grad(|| net.decode(&sym, h as i64, w as i64));
                        Ok(())
                    })?;
                    let bits = c.channel_uses(w as i64, h as i64) as f64;
                    row(enc, dec, bits)
                }
                _ => continue,
            };
            timing.entry(m.name.clone()).or_default().push(t);
        }
        let mut codec = JpegCodec::new(90).map_err(internal)?;
        let mut data = Vec::new();
        let enc = time_ms(5, || {
            data = codec.encode(&rgb).map_err(internal)?.data;
            Ok(())
        })?;
        let dec = time_ms(5, || decode_jpeg(&data).map(|_| ()).map_err(internal))?;
        let bits = data.len() as f64 * 8.0;
        timing
            .entry("jpeg-q90".into())
            .or_default()
            .push(row(enc, dec, bits));
        // H.264 takes even sizes only; the default sizes all are.
        if w.is_multiple_of(2) && h.is_multiple_of(2) {
            let run: Vec<RgbImage> = stream
                .iter()
                .take(10)
                .map(|f| image::imageops::resize(f, w, h, image::imageops::FilterType::Triangle))
                .collect();
            let settings = args.h264(semlink_rgbd::color::h264::DEFAULT_QP);
            let (enc, dec, bits) = super::eval_h264::time_per_frame(&run, settings)?;
            timing
                .entry(format!("h264-qp{}", settings.qp))
                .or_default()
                .push(row(enc, dec, bits));
        }
    }
    Ok(timing)
}
