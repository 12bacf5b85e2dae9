//! Person-like figures: cylinder torso and limbs, sphere head, hands and joints,
//! standing or sitting; the figure faces +x in its own floor frame.

use rand::Rng;

use crate::builder::{Part, SceneBuilder};
use crate::geometry::V3;
use crate::texture::{hsv, Material};

#[derive(Debug, Clone)]
pub struct PersonSpec {
    height: f64,
    torso_r: f64,
    hip_w: f64,
    leg_r: f64,
    arm_r: f64,
    head_r: f64,
    /// Arms: forward swing and outward spread (rad), left and right.
    arms: [(f64, f64); 2],
    skin: u32,
    hair: u32,
    shirt: u32,
    trousers: u32,
    shoes: u32,
}

/// Where a sitting figure's hips are: the seat top and the x of its back rest.
#[derive(Debug, Clone, Copy)]
pub struct Seat {
    pub top_z: f64,
    pub back_x: f64,
}

impl PersonSpec {
    pub fn random(rng: &mut impl Rng, b: &mut SceneBuilder, sitting: bool) -> Self {
        let skin = hsv(
            rng.random_range(0.03..0.1),
            rng.random_range(0.25..0.6),
            rng.random_range(0.3..0.95),
        );
        let hair = hsv(
            rng.random_range(0.0..0.15),
            rng.random_range(0.0..0.7),
            rng.random_range(0.05..0.6),
        );
        let max_swing: f64 = if sitting { 12.0 } else { 40.0 };
        let mut arm = || {
            (
                rng.random_range(-10.0..max_swing).to_radians(),
                rng.random_range(3.0f64..10.0).to_radians(),
            )
        };
        let arms = [arm(), arm()];
        Self {
            height: rng.random_range(1.5..1.9),
            torso_r: rng.random_range(0.14..0.19),
            hip_w: rng.random_range(0.08..0.11),
            leg_r: rng.random_range(0.06..0.08),
            arm_r: rng.random_range(0.04..0.055),
            head_r: rng.random_range(0.095..0.12),
            arms,
            skin: b.material(Material::solid(skin)),
            hair: b.material(Material::solid(hair)),
            shirt: b.random_material(rng),
            trousers: b.random_material(rng),
            shoes: b.random_material(rng),
        }
    }

    /// Half the width across the shoulders, arms and hands included.
    fn half_width(&self) -> f64 {
        let spread = self.arms.iter().map(|a| a.1.sin()).fold(0.0, f64::max);
        self.torso_r + 2.2 * self.arm_r + 0.36 * self.height * spread
    }

    /// Half sizes of a standing figure's footprint (x forward, y across).
    pub fn standing_half_extents(&self) -> (f64, f64) {
        let swing = self
            .arms
            .iter()
            .map(|a| a.0.abs().sin())
            .fold(0.0, f64::max);
        let reach = 0.36 * self.height * swing + 1.1 * self.arm_r;
        (self.torso_r.max(0.17).max(reach), self.half_width())
    }

    /// The x range (from, to) and half width a sitter covers on `seat`.
    pub fn sitting_extent(&self, seat: Seat) -> (f64, f64, f64) {
        let hip_x = seat.back_x + self.torso_r + 0.02;
        (
            seat.back_x,
            hip_x + 0.245 * self.height + 0.22,
            self.half_width(),
        )
    }

    pub fn standing(&self) -> Vec<Part> {
        let leg_len = 0.47 * self.height;
        let mut parts = Vec::new();
        for side in [-1.0, 1.0] {
            let y = side * self.hip_w;
            parts.push(Part::cylinder(
                V3::new(0.0, y, 0.04),
                V3::new(0.0, y, leg_len),
                self.leg_r,
                self.trousers,
            ));
            parts.push(self.shoe(V3::new(0.04, y, 0.0)));
        }
        parts.extend(self.upper_body(0.0, leg_len - 0.06));
        parts
    }

    pub fn sitting(&self, seat: Seat) -> Vec<Part> {
        let hip_x = seat.back_x + self.torso_r + 0.02;
        let hip_z = seat.top_z + self.leg_r;
        let knee_x = hip_x + 0.245 * self.height;
        let mut parts = Vec::new();
        for side in [-1.0, 1.0] {
            let y = side * self.hip_w;
            let knee = V3::new(knee_x, y, hip_z);
            parts.push(Part::cylinder(
                V3::new(hip_x, y, hip_z),
                knee,
                self.leg_r,
                self.trousers,
            ));
            parts.push(Part::sphere(knee, self.leg_r, self.trousers));
            parts.push(Part::cylinder(
                knee,
                V3::new(knee_x + 0.04, y, 0.05),
                self.leg_r * 0.9,
                self.trousers,
            ));
            parts.push(self.shoe(V3::new(knee_x + 0.08, y, 0.0)));
        }
        parts.extend(self.upper_body(hip_x, seat.top_z));
        parts
    }

    fn shoe(&self, at: V3) -> Part {
        Part::cuboid(
            at + V3::new(0.0, 0.0, 0.03),
            V3::new(0.13, 0.05, 0.03),
            self.shoes,
        )
    }

    /// Torso from `base_z` up, shoulders, arms, neck and head, centred at `x`.
    fn upper_body(&self, x: f64, base_z: f64) -> Vec<Part> {
        let neck = 0.06;
        let torso_len = 0.53 * self.height - 2.0 * self.head_r - neck;
        let shoulder_z = base_z + torso_len;
        let mut parts = vec![
            Part::cylinder(
                V3::new(x, 0.0, base_z),
                V3::new(x, 0.0, shoulder_z),
                self.torso_r,
                self.shirt,
            ),
            Part::cylinder(
                V3::new(x, 0.0, shoulder_z - 0.01),
                V3::new(x, 0.0, shoulder_z + neck + 0.02),
                0.045,
                self.skin,
            ),
        ];
        let head = V3::new(x, 0.0, shoulder_z + neck + self.head_r);
        parts.push(Part::sphere(head, self.head_r, self.skin));
        parts.push(Part::sphere(
            head + V3::new(-0.02, 0.0, 0.02),
            self.head_r * 0.98,
            self.hair,
        ));
        let arm_len = 0.36 * self.height;
        for (side, (swing, spread)) in [-1.0, 1.0].into_iter().zip(self.arms) {
            let shoulder = V3::new(
                x,
                side * (self.torso_r + self.arm_r),
                shoulder_z - self.arm_r,
            );
            let dir = V3::new(
                swing.sin(),
                side * spread.sin(),
                -(swing.cos() * spread.cos()),
            )
            .normalize();
            let hand = shoulder + dir * arm_len;
            parts.push(Part::sphere(shoulder, self.arm_r * 1.15, self.shirt));
            parts.push(Part::cylinder(shoulder, hand, self.arm_r, self.shirt));
            parts.push(Part::sphere(hand, self.arm_r * 1.1, self.skin));
        }
        parts
    }
}
