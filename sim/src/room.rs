//! The room: the inside of the box `[0, x] × [0, y] × [0, height]`, z up.
//! Floor, four walls and the ceiling; the ceiling is labelled as wall.

use crate::classes::SimClass;
use crate::geometry::{Ray, P3, V3};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    Floor,
    Ceiling,
    /// Walls at x = 0, x = max, y = 0, y = max.
    Wall(usize),
}

impl Surface {
    pub fn class(self) -> SimClass {
        match self {
            Surface::Floor => SimClass::Floor,
            Surface::Ceiling | Surface::Wall(_) => SimClass::Wall,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Room {
    pub size: V3,
    pub floor_material: u32,
    pub ceiling_material: u32,
    pub wall_materials: [u32; 4],
}

/// Where a ray from inside the room leaves it.
#[derive(Debug, Clone, Copy)]
pub struct RoomHit {
    pub t: f64,
    pub surface: Surface,
    /// Pointing into the room.
    pub normal: V3,
}

impl Room {
    pub fn material(&self, s: Surface) -> u32 {
        match s {
            Surface::Floor => self.floor_material,
            Surface::Ceiling => self.ceiling_material,
            Surface::Wall(i) => self.wall_materials[i],
        }
    }

    pub fn contains(&self, p: &P3) -> bool {
        (0..3).all(|i| p[i] > 0.0 && p[i] < self.size[i])
    }

    /// The exit point of a ray that starts inside the room.
    pub fn exit(&self, ray: &Ray) -> RoomHit {
        let mut best = RoomHit {
            t: f64::INFINITY,
            surface: Surface::Floor,
            normal: V3::z(),
        };
        for axis in 0..3 {
            let d = ray.dir[axis];
            if d.abs() < 1e-12 {
                continue;
            }
            let (bound, high) = if d > 0.0 {
                (self.size[axis], true)
            } else {
                (0.0, false)
            };
            let t = (bound - ray.origin[axis]) / d;
            if t < best.t {
                let surface = match (axis, high) {
                    (2, false) => Surface::Floor,
                    (2, true) => Surface::Ceiling,
                    (0, false) => Surface::Wall(0),
                    (0, true) => Surface::Wall(1),
                    (_, false) => Surface::Wall(2),
                    (_, true) => Surface::Wall(3),
                };
                let mut normal = V3::zeros();
                normal[axis] = if high { -1.0 } else { 1.0 };
                best = RoomHit { t, surface, normal };
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exits_through_the_expected_surface() {
        let room = Room {
            size: V3::new(4.0, 5.0, 2.5),
            floor_material: 0,
            ceiling_material: 1,
            wall_materials: [2, 3, 4, 5],
        };
        let o = P3::new(1.0, 1.0, 1.0);
        let cases = [
            (V3::new(0.0, 0.0, -1.0), Surface::Floor, 1.0),
            (V3::new(0.0, 0.0, 1.0), Surface::Ceiling, 1.5),
            (V3::new(-1.0, 0.0, 0.0), Surface::Wall(0), 1.0),
            (V3::new(1.0, 0.0, 0.0), Surface::Wall(1), 3.0),
            (V3::new(0.0, 1.0, 0.0), Surface::Wall(3), 4.0),
        ];
        for (dir, surface, t) in cases {
            let h = room.exit(&Ray { origin: o, dir });
            assert_eq!(h.surface, surface);
            assert!((h.t - t).abs() < 1e-12);
            assert!(h.normal.dot(&dir) < 0.0);
        }
        assert_eq!(Surface::Ceiling.class(), SimClass::Wall);
        assert!(room.contains(&o));
    }
}
