//! Where objects may go: oriented floor rectangles that must stay inside the room,
//! apart from each other and clear of the camera's corridor.

/// An oriented rectangle on the floor (metres, radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub half_x: f64,
    pub half_y: f64,
}

/// Minimum distance from the camera path to any object's footprint.
pub const CAMERA_CLEARANCE_M: f64 = 0.45;
/// Gap kept between the footprints of separately placed objects.
pub const OBJECT_GAP_M: f64 = 0.04;
/// Gap kept between an object and a wall.
pub const WALL_GAP_M: f64 = 0.01;

impl Footprint {
    pub fn new(x: f64, y: f64, yaw: f64, half_x: f64, half_y: f64) -> Self {
        Self {
            x,
            y,
            yaw,
            half_x,
            half_y,
        }
    }

    fn axes(&self) -> [[f64; 2]; 2] {
        let (s, c) = self.yaw.sin_cos();
        [[c, s], [-s, c]]
    }

    /// The four corners, counter-clockwise.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let [ax, ay] = self.axes();
        let corner = |sx: f64, sy: f64| {
            [
                self.x + sx * self.half_x * ax[0] + sy * self.half_y * ay[0],
                self.y + sx * self.half_x * ax[1] + sy * self.half_y * ay[1],
            ]
        };
        [
            corner(-1.0, -1.0),
            corner(1.0, -1.0),
            corner(1.0, 1.0),
            corner(-1.0, 1.0),
        ]
    }

    /// Distance from a point to the rectangle (0 inside).
    pub fn distance_to(&self, p: [f64; 2]) -> f64 {
        let [ax, ay] = self.axes();
        let (dx, dy) = (p[0] - self.x, p[1] - self.y);
        let u = (dx * ax[0] + dy * ax[1]).abs() - self.half_x;
        let v = (dx * ay[0] + dy * ay[1]).abs() - self.half_y;
        (u.max(0.0).powi(2) + v.max(0.0).powi(2)).sqrt()
    }

    /// Whether the two rectangles, each grown by `gap / 2`, overlap (separating axes).
    pub fn overlaps(&self, other: &Footprint, gap: f64) -> bool {
        let (ca, cb) = (self.corners(), other.corners());
        for axis in self.axes().iter().chain(other.axes().iter()) {
            let project = |cs: &[[f64; 2]; 4]| {
                cs.iter()
                    .map(|c| c[0] * axis[0] + c[1] * axis[1])
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                        (lo.min(v), hi.max(v))
                    })
            };
            let ((a0, a1), (b0, b1)) = (project(&ca), project(&cb));
            if a1 + gap <= b0 || b1 + gap <= a0 {
                return false;
            }
        }
        true
    }
}

/// The floor plan being filled.
#[derive(Debug, Clone)]
pub struct Layout {
    room_x: f64,
    room_y: f64,
    /// Camera positions on the floor, densely sampled along the path.
    corridor: Vec<[f64; 2]>,
    placed: Vec<Footprint>,
}

impl Layout {
    pub fn new(room_x: f64, room_y: f64, corridor: Vec<[f64; 2]>) -> Self {
        Self {
            room_x,
            room_y,
            corridor,
            placed: Vec::new(),
        }
    }

    pub fn room(&self) -> (f64, f64) {
        (self.room_x, self.room_y)
    }

    /// Whether every rectangle of a group is inside the room, clear of the
    /// corridor and of everything placed before (not of each other).
    pub fn fits(&self, group: &[Footprint]) -> bool {
        group.iter().all(|f| self.fits_one(f))
    }

    fn fits_one(&self, f: &Footprint) -> bool {
        let inside = f.corners().iter().all(|c| {
            (WALL_GAP_M..=self.room_x - WALL_GAP_M).contains(&c[0])
                && (WALL_GAP_M..=self.room_y - WALL_GAP_M).contains(&c[1])
        });
        let reach = f.half_x.hypot(f.half_y) + CAMERA_CLEARANCE_M;
        inside
            && self.corridor.iter().all(|p| {
                // Cheap reject before the exact distance.
                (p[0] - f.x).abs() > reach
                    || (p[1] - f.y).abs() > reach
                    || f.distance_to(*p) >= CAMERA_CLEARANCE_M
            })
            && self.placed.iter().all(|o| !f.overlaps(o, OBJECT_GAP_M))
    }

    pub fn commit(&mut self, group: &[Footprint]) {
        self.placed.extend_from_slice(group);
    }

    pub fn placed(&self) -> &[Footprint] {
        &self.placed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_and_overlap() {
        let a = Footprint::new(0.0, 0.0, 0.0, 1.0, 0.5);
        assert_eq!(a.distance_to([0.5, 0.2]), 0.0);
        assert!((a.distance_to([2.0, 0.0]) - 1.0).abs() < 1e-12);
        assert!((a.distance_to([4.0, 4.5]) - 5.0).abs() < 1e-12);
        let b = Footprint::new(2.2, 0.0, 0.0, 1.0, 0.5);
        assert!(!a.overlaps(&b, 0.1));
        assert!(a.overlaps(&b, 0.3));
        // Rotated 45°: the corner reaches towards a.
        let c = Footprint::new(2.2, 0.0, std::f64::consts::FRAC_PI_4, 1.0, 1.0);
        assert!(a.overlaps(&c, 0.0));
    }

    #[test]
    fn layout_keeps_walls_corridor_and_others() {
        let mut l = Layout::new(4.0, 4.0, vec![[2.0, 2.0]]);
        let small = |x, y| Footprint::new(x, y, 0.3, 0.2, 0.2);
        assert!(l.fits(&[small(0.5, 0.5)]));
        assert!(!l.fits(&[small(0.1, 0.5)]), "through the wall");
        assert!(!l.fits(&[small(2.4, 2.0)]), "too close to the camera");
        l.commit(&[small(0.5, 0.5)]);
        assert!(!l.fits(&[small(0.6, 0.6)]), "overlaps");
        assert!(l.fits(&[small(1.2, 0.5)]));
    }
}
