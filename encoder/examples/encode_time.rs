//! Times the tract edge encoder on one thread for a 640x480 frame with the
//! edge model's widths (C1 = 32 5x5, C2 = 64, C3 = 96, D = 64, K = 256;
//! random weights: the time does not depend on their values).
//!
//! `cargo run --release -p semlink-encoder --example encode_time [-- FRAMES]`

use std::time::Instant;

use semlink_encoder::synthetic::{synthetic, test_image, SyntheticSpec};
use semlink_encoder::{EncoderResult, OnnxEncoder};

fn main() -> EncoderResult<()> {
    let frames: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(30);
    let (w, h) = (640, 480);
    for attention in [true, false] {
        let weights = synthetic(&SyntheticSpec::edge(attention), 1);
        let onnx = semlink_encoder::to_onnx(&weights)?;
        let t0 = Instant::now();
        let enc = OnnxEncoder::from_bytes(&onnx, w, h)?;
        let load_ms = t0.elapsed().as_secs_f64() * 1e3;
        let rgb = test_image(w, h, 7);
        for _ in 0..3 {
            enc.encode(&rgb, 20.0)?;
        }
        let mut ms: Vec<f64> = (0..frames)
            .map(|_| {
                let t = Instant::now();
                let grid = enc.encode(&rgb, 20.0);
                (t.elapsed().as_secs_f64() * 1e3, grid)
            })
            .map(|(t, grid)| grid.map(|_| t))
            .collect::<EncoderResult<_>>()?;
        ms.sort_by(f64::total_cmp);
        let (gw, gh) = enc.grid_size();
        let packed = enc.encode(&rgb, 20.0)?.pack().len();
        println!(
            "640x480 → {gw}x{gh} codes, attention {attention}: median {:.1} ms, min {:.1}, p90 {:.1} over {frames} frames (1 thread); model {} KB, load {load_ms:.0} ms, payload {packed} B",
            ms[ms.len() / 2],
            ms[0],
            ms[ms.len() * 9 / 10],
            onnx.len() / 1024,
        );
    }
    Ok(())
}
