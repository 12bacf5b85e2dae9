use super::super::keyset::KeyBox;
use super::super::ray::KeyRay;
use super::*;

pub(super) fn ray_ends(coder: &KeyCoder, ends: &[[f32; 3]]) -> Vec<RayEnd> {
    ends.iter()
        .filter_map(|&end| coder.key_from_f32(end).map(|key| RayEnd { end, key }))
        .collect()
}

#[test]
fn walker_matches_compute_ray_keys() {
    let mut rand = super::super::test_rand::uniform(0x9e37_79b9_7f4a_7c15);
    for res in [0.05, 0.02, 0.1] {
        let coder = KeyCoder::new(res);
        let o = [0.3f32, -0.2, 1.1];
        let mut ends: Vec<[f32; 3]> = (0..3000)
            .map(|_| [0, 1, 2].map(|_| (rand() * 6.0 - 3.0) as f32))
            .collect();
        // Axis-aligned, diagonal and degenerate rays too.
        ends.extend([
            [0.3, -0.2, 2.5],
            [0.3, 1.0, 1.1],
            [1.3, 0.8, 2.1],
            o,
            [0.31, -0.2, 1.1],
        ]);
        let mut expected = Vec::new();
        let mut ray = KeyRay::new();
        let mut set = std::collections::HashSet::new();
        for e in &ends {
            ray.compute(&coder, o, *e);
            for k in ray.keys() {
                if set.insert(*k) {
                    expected.push(*k);
                }
            }
        }
        let mut bbox = KeyBox::around(coder.key_from_f32(o).expect("in tree"));
        for e in &ends {
            bbox.include(coder.key_from_f32(*e).expect("in tree"));
        }
        let rays = ray_ends(&coder, &ends);
        let mut seen = KeyBits::default();
        seen.reset(bbox.grown(1));
        for (stepper, cast) in casts() {
            let mut got = Vec::new();
            cast(&coder, o, &rays, &mut seen, &mut got);
            let got_set: std::collections::HashSet<VoxelKey> = got.iter().copied().collect();
            assert_eq!(got.len(), got_set.len(), "{stepper}: a cell listed twice");
            assert_eq!(got_set, set, "{stepper} at {res} m");
            seen.clear(&got);
        }
    }
}

pub(super) type Cast = fn(&KeyCoder, [f32; 3], &[RayEnd], &mut KeyBits, &mut Vec<VoxelKey>);

/// `cast_rays` and each stepper it may pick, whichever this CPU has, so that
/// a machine with AVX2 checks the SSE2 walk as well.
pub(super) fn casts() -> Vec<(&'static str, Cast)> {
    let mut casts: Vec<(&'static str, Cast)> = vec![
        ("cast_rays", cast_rays),
        ("portable", |c, o, r, s, out| {
            walk(Portable, c, o, r, s, out)
        }),
    ];
    #[cfg(target_arch = "x86_64")]
    if pulp::x86::V3::is_available() {
        casts.push(("avx2", |c, o, r, s, out| {
            let v3 = pulp::x86::V3::try_new().expect("available");
            v3.vectorize(|| walk(lanes::Avx2(v3), c, o, r, s, out))
        }));
    } else {
        eprintln!("this CPU has no AVX2: its walk is not checked here");
    }
    casts
}
