use super::super::keyset::KeyBox;
use super::super::ray::for_each_ray_key;
use super::tests;
use super::*;

/// `cargo test --release -p semlink-cloud raycast::timing -- --ignored --nocapture`
#[test]
#[ignore]
fn steps_per_second() {
    let coder = KeyCoder::new(0.02);
    let o = [0.1f32, 0.2, 0.3];
    let ends: Vec<[f32; 3]> = (0..240)
        .flat_map(|v| {
            (0..320).map(move |u| {
                let z = 1.5 + 0.5 * ((u as f32) * 0.05).sin();
                [
                    o[0] + (u as f32 - 160.0) / 260.0 * z,
                    o[1] + (v as f32 - 120.0) / 260.0 * z,
                    o[2] + z,
                ]
            })
        })
        .collect();
    let mut bbox = KeyBox::around(coder.key_from_f32(o).expect("in"));
    for e in &ends {
        bbox.include(coder.key_from_f32(*e).expect("in"));
    }
    let mut steps = 0u64;
    for e in &ends {
        for_each_ray_key(&coder, o, *e, |_| steps += 1);
    }
    let (mut best_dda, mut best_cast, mut cells, mut n) = (f64::MAX, f64::MAX, 0, 0u64);
    for _ in 0..15 {
        let t = std::time::Instant::now();
        for e in &ends {
            for_each_ray_key(&coder, o, *e, |k| n += u64::from(k.0[0]));
        }
        best_dda = best_dda.min(t.elapsed().as_secs_f64());
        let mut seen = KeyBits::default();
        seen.reset(bbox.grown(1));
        let mut out = Vec::new();
        let rays = tests::ray_ends(&coder, &ends);
        let t = std::time::Instant::now();
        cast_rays(&coder, o, &rays, &mut seen, &mut out);
        best_cast = best_cast.min(t.elapsed().as_secs_f64());
        cells = out.len();
        seen.clear(&out);
    }
    println!(
        "{steps} steps ({n}): reference DDA {:.2} ns/step, cast_rays {:.2} ns/step, {cells} cells",
        best_dda * 1e9 / steps as f64,
        best_cast * 1e9 / steps as f64,
    );
}
