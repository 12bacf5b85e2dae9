use super::super::keyset::KeyBox;
use super::super::ray::for_each_ray_key;
use super::tests;
use super::*;

/// `cargo test --release -p semlink-cloud raycast::timing -- --ignored --nocapture`
#[test]
#[ignore]
fn steps_per_second() {
    for res in [0.05, 0.02] {
        steps_per_second_at(res);
    }
}

fn steps_per_second_at(res: f64) {
    let coder = KeyCoder::new(res);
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
    let casts = tests::casts();
    let rays = tests::ray_ends(&coder, &ends);
    let (mut best_dda, mut n) = (f64::MAX, 0u64);
    let mut best_cast = vec![f64::MAX; casts.len()];
    let mut cells = 0;
    let mut seen = KeyBits::default();
    seen.reset(bbox.grown(1));
    let mut out = Vec::new();
    for _ in 0..15 {
        let t = std::time::Instant::now();
        for e in &ends {
            for_each_ray_key(&coder, o, *e, |k| n += u64::from(k.0[0]));
        }
        best_dda = best_dda.min(t.elapsed().as_secs_f64());
        for ((_, cast), best) in casts.iter().zip(&mut best_cast) {
            out.clear();
            let t = std::time::Instant::now();
            cast(&coder, o, &rays, &mut seen, &mut out);
            *best = best.min(t.elapsed().as_secs_f64());
            cells = out.len();
            seen.clear(&out);
        }
    }
    let per_step = |s: f64| s * 1e9 / steps as f64;
    let casts: Vec<String> = casts
        .iter()
        .zip(&best_cast)
        .map(|((name, _), best)| format!("{name} {:.2}", per_step(*best)))
        .collect();
    println!(
        "{res} m: {steps} steps ({n}), {cells} cells; ns/step: reference DDA {:.2}, {}",
        per_step(best_dda),
        casts.join(", "),
    );
}
