//! Chairs, tables and monitors as parts in their own floor frame (+x forward).

use rand::Rng;

use crate::builder::{Part, SceneBuilder};
use crate::geometry::V3;
use crate::person::Seat;
use crate::texture::{hsv, Material, Pattern};

/// A four-legged chair; a sitter faces +x.
#[derive(Debug, Clone)]
pub struct ChairSpec {
    pub seat_w: f64,
    pub seat_d: f64,
    pub seat_h: f64,
    seat_t: f64,
    back_h: f64,
    back_t: f64,
    back_tilt: f64,
    leg: f64,
    round_legs: bool,
    frame_mat: u32,
    seat_mat: u32,
}

impl ChairSpec {
    pub fn random(rng: &mut impl Rng, b: &mut SceneBuilder) -> Self {
        let frame_mat = b.random_material(rng);
        let seat_mat = if rng.random_bool(0.5) {
            frame_mat
        } else {
            b.random_material(rng)
        };
        Self {
            seat_w: rng.random_range(0.4..0.5),
            seat_d: rng.random_range(0.38..0.48),
            seat_h: rng.random_range(0.42..0.48),
            seat_t: rng.random_range(0.02..0.06),
            back_h: rng.random_range(0.3..0.5),
            back_t: rng.random_range(0.02..0.05),
            back_tilt: rng.random_range(0.0f64..12.0).to_radians(),
            leg: rng.random_range(0.012..0.025),
            round_legs: rng.random_bool(0.5),
            frame_mat,
            seat_mat,
        }
    }

    /// Half sizes of the floor footprint (x forward, y across).
    pub fn half_extents(&self) -> (f64, f64) {
        let lean = self.back_h * self.back_tilt.sin();
        (0.5 * self.seat_d + lean, 0.5 * self.seat_w)
    }

    /// Seat height and the front face of the back rest, where a sitter's back is.
    pub fn seat(&self) -> Seat {
        Seat {
            top_z: self.seat_h,
            back_x: -0.5 * self.seat_d + self.back_t,
        }
    }

    pub fn parts(&self) -> Vec<Part> {
        let (hd, hw) = (0.5 * self.seat_d, 0.5 * self.seat_w);
        let under = self.seat_h - self.seat_t;
        let mut parts = vec![Part::cuboid(
            V3::new(0.0, 0.0, self.seat_h - 0.5 * self.seat_t),
            V3::new(hd, hw, 0.5 * self.seat_t),
            self.seat_mat,
        )];
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let (x, y) = (sx * (hd - 1.5 * self.leg), sy * (hw - 1.5 * self.leg));
            parts.push(leg(x, y, under, self.leg, self.round_legs, self.frame_mat));
        }
        // The back leans back about its bottom edge.
        let rot = nalgebra::UnitQuaternion::from_axis_angle(&V3::y_axis(), -self.back_tilt);
        let bottom = V3::new(-hd + 0.5 * self.back_t, 0.0, self.seat_h);
        let center = bottom + rot * V3::new(0.0, 0.0, 0.5 * self.back_h);
        parts.push(Part::rotated_cuboid(
            center,
            V3::new(0.5 * self.back_t, hw, 0.5 * self.back_h),
            rot,
            self.seat_mat,
        ));
        parts
    }
}

fn leg(x: f64, y: f64, height: f64, size: f64, round: bool, mat: u32) -> Part {
    if round {
        Part::cylinder(V3::new(x, y, 0.0), V3::new(x, y, height), size, mat)
    } else {
        Part::cuboid(
            V3::new(x, y, 0.5 * height),
            V3::new(size, size, 0.5 * height),
            mat,
        )
    }
}

/// A table: top and four legs; its long side along x.
#[derive(Debug, Clone)]
pub struct TableSpec {
    pub half_w: f64,
    pub half_d: f64,
    pub height: f64,
    top_t: f64,
    leg: f64,
    inset: f64,
    round_legs: bool,
    top_mat: u32,
    leg_mat: u32,
}

impl TableSpec {
    /// `scale` in (0, 1] shrinks the top, for rooms where a big table does not fit.
    pub fn random(rng: &mut impl Rng, b: &mut SceneBuilder, scale: f64) -> Self {
        let top_mat = b.random_material(rng);
        Self {
            half_w: 0.5 * rng.random_range(0.8..1.6) * scale.max(0.5),
            half_d: 0.5 * rng.random_range(0.55..0.9) * scale.max(0.7),
            height: rng.random_range(0.7..0.78),
            top_t: rng.random_range(0.025..0.05),
            leg: rng.random_range(0.02..0.04),
            inset: rng.random_range(0.02..0.08),
            round_legs: rng.random_bool(0.4),
            top_mat,
            leg_mat: b.random_material(rng),
        }
    }

    /// Distance from the centre to the inner side of the legs along x.
    pub fn leg_span_x(&self) -> f64 {
        self.half_w - self.inset - 2.0 * self.leg
    }

    pub fn parts(&self) -> Vec<Part> {
        let mut parts = vec![Part::cuboid(
            V3::new(0.0, 0.0, self.height - 0.5 * self.top_t),
            V3::new(self.half_w, self.half_d, 0.5 * self.top_t),
            self.top_mat,
        )];
        let under = self.height - self.top_t;
        let (lx, ly) = (
            self.half_w - self.inset - self.leg,
            self.half_d - self.inset - self.leg,
        );
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            parts.push(leg(
                sx * lx,
                sy * ly,
                under,
                self.leg,
                self.round_legs,
                self.leg_mat,
            ));
        }
        parts
    }
}

/// A flat monitor on a stand; the screen faces +x. Its frame's origin is on the
/// surface it stands on.
#[derive(Debug, Clone)]
pub struct MonitorSpec {
    pub half_w: f64,
    half_h: f64,
    half_depth: f64,
    bezel: f64,
    stand_h: f64,
    pub base_half: (f64, f64),
    body_mat: u32,
    screen_mat: u32,
}

impl MonitorSpec {
    /// `max_half_w` bounds the half width (the table space it may use).
    pub fn random(rng: &mut impl Rng, b: &mut SceneBuilder, max_half_w: f64) -> Self {
        let grey = rng.random_range(0.03f32..0.6);
        let body = if rng.random_bool(0.7) {
            Material::solid([grey, grey, grey * rng.random_range(0.9..1.1)])
        } else {
            Material::random(rng)
        };
        let body_mat = b.material(body);
        let screen_mat = b.material(screen(rng));
        let half_w = (0.5 * rng.random_range(0.4f64..0.62))
            .min(max_half_w)
            .max(0.1);
        Self {
            half_w,
            half_h: half_w * rng.random_range(0.55..0.68),
            half_depth: 0.5 * rng.random_range(0.02..0.06),
            bezel: rng.random_range(0.005..0.025),
            stand_h: rng.random_range(0.06..0.16),
            base_half: (
                0.5 * rng.random_range(0.14..0.22),
                0.5 * rng.random_range(0.16..0.3),
            ),
            body_mat,
            screen_mat,
        }
    }

    pub fn parts(&self) -> Vec<Part> {
        let (bx, by) = self.base_half;
        let z_body = self.stand_h + self.half_h;
        vec![
            Part::cuboid(
                V3::new(0.0, 0.0, 0.006),
                V3::new(bx, by, 0.006),
                self.body_mat,
            ),
            Part::cuboid(
                V3::new(-0.5 * bx, 0.0, 0.5 * (self.stand_h + 0.05)),
                V3::new(0.012, 0.025, 0.5 * (self.stand_h + 0.05)),
                self.body_mat,
            ),
            Part::cuboid(
                V3::new(0.0, 0.0, z_body),
                V3::new(self.half_depth, self.half_w, self.half_h),
                self.body_mat,
            ),
            Part::cuboid(
                V3::new(self.half_depth + 0.002, 0.0, z_body),
                V3::new(0.002, self.half_w - self.bezel, self.half_h - self.bezel),
                self.screen_mat,
            ),
        ]
    }
}

/// A screen that is off (dark, slightly tinted) or on (showing bright content).
fn screen(rng: &mut impl Rng) -> Material {
    if rng.random_bool(0.6) {
        let v = rng.random_range(0.01f32..0.06);
        return Material::solid(hsv(rng.random_range(0.5..0.7), 0.4, v));
    }
    let mut m = Material::random(rng);
    if m.pattern == Pattern::Solid {
        m.pattern = Pattern::Stripes {
            period_m: rng.random_range(0.02..0.08),
            duty: 0.5,
            along_v: true,
        };
    }
    m.emissive = true;
    m.a = m.a.map(|c| 0.3 + 0.6 * c);
    m.b = m.b.map(|c| 0.1 + 0.4 * c);
    m
}
