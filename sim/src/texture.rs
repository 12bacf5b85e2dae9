//! Procedural materials: solid, checker, stripes, value noise, wood grain, tiles.
//! Colours and pattern scales are drawn per object, independent of its class, so
//! that no class can be told by its colour alone.

use rand::Rng;

use crate::geometry::{P3, V3};
use crate::hash;

/// Linear RGB in [0, 1].
pub type Rgb = [f32; 3];

#[derive(Debug, Clone, PartialEq)]
pub enum Pattern {
    Solid,
    Checker {
        size_m: f64,
    },
    Stripes {
        period_m: f64,
        duty: f64,
        along_v: bool,
    },
    Noise {
        scale_m: f64,
        seed: u64,
    },
    Wood {
        ring_m: f64,
        axis: usize,
        seed: u64,
    },
    Tiles {
        size_m: f64,
        grout_m: f64,
        seed: u64,
    },
}

/// Two colours combined by a pattern in the primitive's own frame (metres).
/// An emissive material (a screen that is on) ignores the lights.
#[derive(Debug, Clone, PartialEq)]
pub struct Material {
    pub pattern: Pattern,
    pub a: Rgb,
    pub b: Rgb,
    pub emissive: bool,
}

impl Material {
    pub fn solid(a: Rgb) -> Self {
        Self {
            pattern: Pattern::Solid,
            a,
            b: a,
            emissive: false,
        }
    }

    /// Albedo at a point on the surface with local normal `n`.
    pub fn albedo(&self, p: &P3, n: &V3) -> Rgb {
        let (u, v) = plane_coords(p, n);
        let t = match self.pattern {
            Pattern::Solid => return self.a,
            Pattern::Checker { size_m } => {
                let k = floor(u / size_m) as i64 + floor(v / size_m) as i64;
                (k & 1) as f64
            }
            Pattern::Stripes {
                period_m,
                duty,
                along_v,
            } => {
                let x = if along_v { v } else { u };
                f64::from(u8::from(fract(x / period_m) >= duty))
            }
            Pattern::Noise { scale_m, seed } => fbm(seed, &(p.coords / scale_m), 3),
            Pattern::Wood { ring_m, axis, seed } => wood(p, n, ring_m, axis, seed),
            Pattern::Tiles {
                size_m,
                grout_m,
                seed,
            } => return self.tiles(u, v, size_m, grout_m, seed),
        };
        mix(&self.a, &self.b, t as f32)
    }

    fn tiles(&self, u: f64, v: f64, size_m: f64, grout_m: f64, seed: u64) -> Rgb {
        let (cu, cv) = (floor(u / size_m), floor(v / size_m));
        let (fu, fv) = (u - cu * size_m, v - cv * size_m);
        if fu < grout_m || fv < grout_m {
            return self.b;
        }
        let jitter = 0.85 + 0.3 * hash::lattice(seed, cu as i64, cv as i64, 0) as f32;
        self.a.map(|c| (c * jitter).min(1.0))
    }

    /// A random pattern with random colours.
    pub fn random(rng: &mut impl Rng) -> Self {
        let seed = rng.random::<u64>();
        let pattern = match rng.random_range(0..100) {
            0..25 => Pattern::Solid,
            25..37 => Pattern::Checker {
                size_m: rng.random_range(0.06..0.5),
            },
            37..52 => Pattern::Stripes {
                period_m: rng.random_range(0.05..0.35),
                duty: rng.random_range(0.2..0.8),
                along_v: rng.random_bool(0.5),
            },
            52..72 => Pattern::Noise {
                scale_m: rng.random_range(0.05..0.4),
                seed,
            },
            72..87 => Pattern::Wood {
                ring_m: rng.random_range(0.015..0.05),
                axis: rng.random_range(0..2),
                seed,
            },
            _ => Pattern::Tiles {
                size_m: rng.random_range(0.08..0.6),
                grout_m: rng.random_range(0.006..0.02),
                seed,
            },
        };
        let a = random_colour(rng);
        let b = if rng.random_bool(0.6) {
            // Same hue family, other brightness.
            let k = rng.random_range(0.4f32..0.85);
            a.map(|c| c * k)
        } else {
            random_colour(rng)
        };
        Self {
            pattern,
            a,
            b,
            emissive: false,
        }
    }
}

/// A random colour: any hue, moderate saturation, not too dark.
pub fn random_colour(rng: &mut impl Rng) -> Rgb {
    let h = rng.random_range(0.0f32..1.0);
    let s = rng.random_range(0.0f32..0.8);
    let v = rng.random_range(0.25f32..0.95);
    hsv(h, s, v)
}

pub fn hsv(h: f32, s: f32, v: f32) -> Rgb {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let c = v * s;
    let x = c * (1.0 - ((h6 % 2.0) - 1.0).abs());
    let (r, g, b) = match h6 as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

fn mix(a: &Rgb, b: &Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// `x.floor()` without the library call (x86-64's baseline has no rounding
/// instruction); exact for |x| < 2⁶³.
#[inline]
pub fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

#[inline]
fn fract(x: f64) -> f64 {
    x - floor(x)
}

/// Coordinates in the plane across the normal's dominant axis.
fn plane_coords(p: &P3, n: &V3) -> (f64, f64) {
    let (ax, ay, az) = (n.x.abs(), n.y.abs(), n.z.abs());
    if az >= ax && az >= ay {
        (p.x, p.y)
    } else if ax >= ay {
        (p.y, p.z)
    } else {
        (p.x, p.z)
    }
}

/// Growth rings around a grain axis off to one side, distorted by noise, in
/// planks with their own ring offsets; 0 = early wood, 1 = late wood. Planks
/// are cut across the face (normal `n`), along the grain.
fn wood(p: &P3, n: &V3, ring_m: f64, axis: usize, seed: u64) -> f64 {
    let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
    let across = if n[a].abs() <= n[b].abs() { a } else { b };
    let off = |k: i64| 0.3 + 1.5 * hash::lattice(seed, k, 0, 0);
    let plank_w = 0.08 + 0.14 * hash::lattice(seed, 2, 0, 0);
    let plank = floor(p[across] / plank_w) as i64;
    let (pa, pb) = (p[a] + off(0), p[b] + off(1));
    let mut q = p.coords * 6.0;
    q[axis] *= 0.08;
    let r = (pa * pa + pb * pb).sqrt()
        + 2.0 * ring_m * value_noise(seed, &q)
        + 3.0 * hash::lattice(seed, plank, 1, 0);
    let x = fract(r / ring_m);
    // A dark seam between planks.
    let seam = fract(p[across] / plank_w) < 0.04;
    if seam {
        1.0
    } else {
        x * x * x
    }
}

/// Trilinear value noise in [0, 1] with smoothstep weights.
pub fn value_noise(seed: u64, p: &V3) -> f64 {
    let (fx, fy, fz) = (floor(p.x), floor(p.y), floor(p.z));
    let (ix, iy, iz) = (fx as i64, fy as i64, fz as i64);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (tx, ty, tz) = (s(p.x - fx), s(p.y - fy), s(p.z - fz));
    let l = |dx: i64, dy: i64, dz: i64| hash::lattice(seed, ix + dx, iy + dy, iz + dz);
    let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
    let x00 = lerp(l(0, 0, 0), l(1, 0, 0), tx);
    let x10 = lerp(l(0, 1, 0), l(1, 1, 0), tx);
    let x01 = lerp(l(0, 0, 1), l(1, 0, 1), tx);
    let x11 = lerp(l(0, 1, 1), l(1, 1, 1), tx);
    lerp(lerp(x00, x10, ty), lerp(x01, x11, ty), tz)
}

/// Fractal sum of `octaves` value-noise layers, in [0, 1].
pub fn fbm(seed: u64, p: &V3, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut norm, mut q) = (0.0, 1.0, 0.0, *p);
    for o in 0..octaves {
        sum += amp * value_noise(seed.wrapping_add(u64::from(o)), &q);
        norm += amp;
        amp *= 0.5;
        q *= 2.03;
    }
    sum / norm
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn random_materials_stay_in_gamut() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let m = Material::random(&mut rng);
            for k in 0..50 {
                let p = P3::new(k as f64 * 0.013, k as f64 * 0.029, -(k as f64) * 0.007);
                let c = m.albedo(&p, &V3::new(0.2, 0.1, 0.9).normalize());
                assert!(c.iter().all(|x| (0.0..=1.0).contains(x)), "{m:?} {c:?}");
            }
        }
    }

    #[test]
    fn checker_alternates() {
        let m = Material {
            pattern: Pattern::Checker { size_m: 1.0 },
            a: [0.0; 3],
            b: [1.0; 3],
            emissive: false,
        };
        let up = V3::z();
        assert_eq!(m.albedo(&P3::new(0.5, 0.5, 0.0), &up), [0.0; 3]);
        assert_eq!(m.albedo(&P3::new(1.5, 0.5, 0.0), &up), [1.0; 3]);
        assert_eq!(m.albedo(&P3::new(-0.5, 0.5, 0.0), &up), [1.0; 3]);
    }

    #[test]
    fn value_noise_is_continuous() {
        let a = value_noise(1, &V3::new(0.999_999, 2.0, 3.0));
        let b = value_noise(1, &V3::new(1.000_001, 2.0, 3.0));
        assert!((a - b).abs() < 1e-4);
    }
}
