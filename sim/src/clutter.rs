//! Clutter ("other"): boxes, balls, bins, cans and bottles lying about, plants,
//! papers, in their own floor frame.

use rand::Rng;

use crate::builder::{Part, SceneBuilder};
use crate::geometry::V3;
use crate::texture::{hsv, Material};

/// One clutter item and the half sizes of its floor footprint.
#[derive(Debug, Clone)]
pub struct ClutterItem {
    pub parts: Vec<Part>,
    pub half: (f64, f64),
}

pub fn random_item(rng: &mut impl Rng, b: &mut SceneBuilder) -> ClutterItem {
    let mat = b.random_material(rng);
    match rng.random_range(0..100) {
        0..30 => cardboard_box(rng, mat),
        30..45 => {
            let r = rng.random_range(0.04..0.16);
            ClutterItem {
                parts: vec![Part::sphere(V3::new(0.0, 0.0, r), r, mat)],
                half: (r, r),
            }
        }
        45..60 => {
            let r = rng.random_range(0.1..0.2);
            let h = rng.random_range(0.25..0.6);
            ClutterItem {
                parts: vec![Part::cylinder(V3::zeros(), V3::new(0.0, 0.0, h), r, mat)],
                half: (r, r),
            }
        }
        60..75 => {
            // A can or bottle lying on its side along x.
            let r = rng.random_range(0.025..0.06);
            let hl = 0.5 * rng.random_range(0.1..0.3);
            ClutterItem {
                parts: vec![Part::cylinder(
                    V3::new(-hl, 0.0, r),
                    V3::new(hl, 0.0, r),
                    r,
                    mat,
                )],
                half: (hl, r),
            }
        }
        75..88 => plant(rng, b, mat),
        _ => {
            let (hx, hy) = (
                0.5 * rng.random_range(0.15..0.4),
                0.5 * rng.random_range(0.1..0.3),
            );
            let t = rng.random_range(0.002..0.02);
            ClutterItem {
                parts: vec![Part::cuboid(V3::new(0.0, 0.0, t), V3::new(hx, hy, t), mat)],
                half: (hx, hy),
            }
        }
    }
}

fn cardboard_box(rng: &mut impl Rng, mat: u32) -> ClutterItem {
    let half = V3::new(
        0.5 * rng.random_range(0.12..0.55),
        0.5 * rng.random_range(0.12..0.5),
        0.5 * rng.random_range(0.08..0.45),
    );
    let mut parts = vec![Part::cuboid(V3::new(0.0, 0.0, half.z), half, mat)];
    if rng.random_bool(0.3) {
        // A smaller box on top, turned.
        let top = half.component_mul(&V3::new(0.7, 0.7, 0.8));
        let rot =
            nalgebra::UnitQuaternion::from_axis_angle(&V3::z_axis(), rng.random_range(-0.5..0.5));
        parts.push(Part::rotated_cuboid(
            V3::new(0.0, 0.0, 2.0 * half.z + top.z),
            top,
            rot,
            mat,
        ));
    }
    ClutterItem {
        parts,
        half: (half.x, half.y),
    }
}

fn plant(rng: &mut impl Rng, b: &mut SceneBuilder, pot: u32) -> ClutterItem {
    let r = rng.random_range(0.09..0.18);
    let h = rng.random_range(0.18..0.35);
    let leaves = b.material(Material {
        a: hsv(
            rng.random_range(0.2..0.45),
            rng.random_range(0.3..0.8),
            rng.random_range(0.2..0.7),
        ),
        ..Material::random(rng)
    });
    let mut parts = vec![Part::cylinder(V3::zeros(), V3::new(0.0, 0.0, h), r, pot)];
    let mut spread: f64 = r;
    for k in 0..rng.random_range(1..4) {
        let fr = rng.random_range(0.12..0.28);
        let off = if k == 0 {
            V3::zeros()
        } else {
            V3::new(
                rng.random_range(-0.12..0.12),
                rng.random_range(-0.12..0.12),
                0.0,
            )
        };
        spread = spread.max(off.x.abs().max(off.y.abs()) + fr);
        parts.push(Part::sphere(
            off + V3::new(0.0, 0.0, h + 0.7 * fr + 0.1 * k as f64),
            fr,
            leaves,
        ));
    }
    ClutterItem {
        parts,
        half: (spread, spread),
    }
}
