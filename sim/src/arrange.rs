//! Placing object groups on the floor plan: tables with chairs, monitors and
//! sitters; free chairs; standing figures; clutter piles. Each group is drawn,
//! tried at random poses until its footprints fit, then built.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::Isometry3;
use rand::Rng;

use crate::builder::{floor_pose, SceneBuilder};
use crate::classes::SimClass;
use crate::clutter::random_item;
use crate::furniture::{ChairSpec, MonitorSpec, TableSpec};
use crate::layout::{Footprint, Layout};
use crate::person::PersonSpec;

const TRIES: usize = 120;

/// What a placed group contributed, to check that every class is present.
#[derive(Debug, Clone, Copy, Default)]
pub struct Placed {
    pub chairs: usize,
    pub monitors: usize,
    pub persons: usize,
}

impl std::ops::AddAssign<Option<Placed>> for Placed {
    fn add_assign(&mut self, other: Option<Placed>) {
        if let Some(o) = other {
            self.chairs += o.chairs;
            self.monitors += o.monitors;
            self.persons += o.persons;
        }
    }
}

/// A chair in its group's frame, possibly with a sitter.
struct ChairSlot {
    pose: Isometry3<f64>,
    sitter: Option<PersonSpec>,
}

/// Footprint of a rectangle given in a group frame, for a group placed at `at`.
fn world_footprint(at: &Isometry3<f64>, local: &Isometry3<f64>, half: (f64, f64)) -> Footprint {
    let pose = at * local;
    let (_, _, yaw) = pose.rotation.euler_angles();
    let t = pose.translation.vector;
    Footprint::new(t.x, t.y, yaw, half.0, half.1)
}

fn random_spot(rng: &mut impl Rng, layout: &Layout, yaw: f64) -> Isometry3<f64> {
    let (rx, ry) = layout.room();
    floor_pose(rng.random_range(0.0..rx), rng.random_range(0.0..ry), yaw)
}

/// Footprints of a chair (and its sitter's legs) in the group frame.
fn chair_footprints(chair: &ChairSpec, slot: &ChairSlot) -> Vec<(Isometry3<f64>, (f64, f64))> {
    let mut out = vec![(slot.pose, chair.half_extents())];
    if let Some(p) = &slot.sitter {
        let (from, to, half_y) = p.sitting_extent(chair.seat());
        let at = slot.pose * floor_pose(0.5 * (from + to), 0.0, 0.0);
        out.push((at, (0.5 * (to - from), half_y)));
    }
    out
}

/// A table with chairs around it and monitors on it; `need_monitor` forces one.
pub fn table_group(
    rng: &mut impl Rng,
    b: &mut SceneBuilder,
    layout: &mut Layout,
    need_monitor: bool,
    sit_p: f64,
) -> Option<Placed> {
    for scale in [1.0, 0.8, 0.6] {
        let table = TableSpec::random(rng, b, scale);
        let chair = ChairSpec::random(rng, b);
        let mut slots = table_slots(rng, &table, &chair, sit_p, b);
        loop {
            let mut locals = vec![(Isometry3::identity(), (table.half_w, table.half_d))];
            for s in &slots {
                locals.extend(chair_footprints(&chair, s));
            }
            for _ in 0..TRIES {
                let yaw =
                    f64::from(rng.random_range(0..4u8)) * FRAC_PI_2 + rng.random_range(-0.15..0.15);
                let at = random_spot(rng, layout, yaw);
                let group: Vec<Footprint> = locals
                    .iter()
                    .map(|(l, h)| world_footprint(&at, l, *h))
                    .collect();
                if layout.fits(&group) {
                    layout.commit(&group);
                    return Some(build_table_group(
                        rng,
                        b,
                        &at,
                        &table,
                        &chair,
                        &slots,
                        need_monitor,
                    ));
                }
            }
            if slots.pop().is_none() {
                break;
            }
        }
    }
    None
}

fn table_slots(
    rng: &mut impl Rng,
    table: &TableSpec,
    chair: &ChairSpec,
    sit_p: f64,
    b: &mut SceneBuilder,
) -> Vec<ChairSlot> {
    let (cx, cy) = chair.half_extents();
    let mut slots = Vec::new();
    let per_side = if table.half_w > 0.6 { 2 } else { 1 };
    for side in [-1.0, 1.0] {
        for k in 0..per_side {
            if !rng.random_bool(0.7) {
                continue;
            }
            let x = if per_side == 1 {
                0.0
            } else {
                (k as f64 - 0.5) * table.half_w
            };
            // Pushed a little under the top only where the table legs are out of the way.
            let under = if x.abs() + cy < table.leg_span_x() {
                rng.random_range(0.0..0.06)
            } else {
                -0.03
            };
            let y = side * (table.half_d + cx - under);
            slots.push((floor_pose(x, y, -side * FRAC_PI_2), rng.random_bool(sit_p)));
        }
    }
    for end in [-1.0, 1.0] {
        if rng.random_bool(0.25) && 2.0 * table.half_d > 2.0 * cy + 0.1 {
            let x = end * (table.half_w + cx + 0.03);
            slots.push((floor_pose(x, 0.0, if end > 0.0 { PI } else { 0.0 }), false));
        }
    }
    slots
        .into_iter()
        .map(|(pose, sits)| ChairSlot {
            pose,
            sitter: sits.then(|| PersonSpec::random(rng, b, true)),
        })
        .collect()
}

fn build_table_group(
    rng: &mut impl Rng,
    b: &mut SceneBuilder,
    at: &Isometry3<f64>,
    table: &TableSpec,
    chair: &ChairSpec,
    slots: &[ChairSlot],
    need_monitor: bool,
) -> Placed {
    let mut placed = Placed::default();
    b.add(SimClass::Table, at, &table.parts());
    let chair_parts = chair.parts();
    let seat = chair.seat();
    for s in slots {
        let pose = at * s.pose;
        b.add(SimClass::Chair, &pose, &chair_parts);
        placed.chairs += 1;
        if let Some(p) = &s.sitter {
            b.add(SimClass::Person, &pose, &p.sitting(seat));
            placed.persons += 1;
        }
    }
    // Monitors face the side with more chairs, standing near the other edge.
    let minus = slots
        .iter()
        .filter(|s| s.pose.translation.vector.y < 0.0)
        .count();
    let face = if 2 * minus >= slots.len() { -1.0 } else { 1.0 };
    let most = if table.half_w < 0.55 { 1 } else { 2 };
    let count = rng.random_range(usize::from(need_monitor)..=most);
    for k in 0..count {
        let slot_w = table.half_w / count as f64;
        let m = MonitorSpec::random(rng, b, slot_w - 0.02);
        let x = if count == 1 {
            0.0
        } else {
            (2.0 * k as f64 + 1.0) * slot_w - table.half_w
        };
        let y = -face * (table.half_d - m.base_half.0 - rng.random_range(0.03..0.12));
        let local = floor_pose(x, y, face * FRAC_PI_2 + rng.random_range(-0.2..0.2))
            * Isometry3::translation(0.0, 0.0, table.height);
        b.add(SimClass::Monitor, &(at * local), &m.parts());
        placed.monitors += 1;
    }
    placed
}

/// A chair on its own, maybe with a sitter.
pub fn free_chair(
    rng: &mut impl Rng,
    b: &mut SceneBuilder,
    layout: &mut Layout,
    sit_p: f64,
) -> Option<Placed> {
    let chair = ChairSpec::random(rng, b);
    let slot = ChairSlot {
        pose: Isometry3::identity(),
        sitter: rng
            .random_bool(sit_p)
            .then(|| PersonSpec::random(rng, b, true)),
    };
    let locals = chair_footprints(&chair, &slot);
    let at = try_place(rng, layout, &locals)?;
    b.add(SimClass::Chair, &at, &chair.parts());
    let mut placed = Placed {
        chairs: 1,
        ..Placed::default()
    };
    if let Some(p) = &slot.sitter {
        b.add(SimClass::Person, &at, &p.sitting(chair.seat()));
        placed.persons = 1;
    }
    Some(placed)
}

pub fn standing_person(
    rng: &mut impl Rng,
    b: &mut SceneBuilder,
    layout: &mut Layout,
) -> Option<Placed> {
    let p = PersonSpec::random(rng, b, false);
    let at = try_place(
        rng,
        layout,
        &[(Isometry3::identity(), p.standing_half_extents())],
    )?;
    b.add(SimClass::Person, &at, &p.standing());
    Some(Placed {
        persons: 1,
        ..Placed::default()
    })
}

/// Up to `n` clutter items around one random spot (`spread_m` = 0: anywhere).
pub fn clutter(
    rng: &mut impl Rng,
    b: &mut SceneBuilder,
    layout: &mut Layout,
    n: usize,
    spread_m: f64,
) -> usize {
    let (rx, ry) = layout.room();
    let (px, py) = (rng.random_range(0.0..rx), rng.random_range(0.0..ry));
    let mut placed = 0;
    for _ in 0..n {
        let item = random_item(rng, b);
        for _ in 0..TRIES / 4 {
            let at = if spread_m > 0.0 {
                floor_pose(
                    px + rng.random_range(-spread_m..spread_m),
                    py + rng.random_range(-spread_m..spread_m),
                    rng.random_range(0.0..TAU),
                )
            } else {
                let yaw = rng.random_range(0.0..TAU);
                random_spot(rng, layout, yaw)
            };
            let fp = [world_footprint(&at, &Isometry3::identity(), item.half)];
            if layout.fits(&fp) {
                layout.commit(&fp);
                b.add(SimClass::Clutter, &at, &item.parts);
                placed += 1;
                break;
            }
        }
    }
    placed
}

fn try_place(
    rng: &mut impl Rng,
    layout: &mut Layout,
    locals: &[(Isometry3<f64>, (f64, f64))],
) -> Option<Isometry3<f64>> {
    for _ in 0..TRIES {
        let yaw = rng.random_range(0.0..TAU);
        let at = random_spot(rng, layout, yaw);
        let group: Vec<Footprint> = locals
            .iter()
            .map(|(l, h)| world_footprint(&at, l, *h))
            .collect();
        if layout.fits(&group) {
            layout.commit(&group);
            return Some(at);
        }
    }
    None
}
