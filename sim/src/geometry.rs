//! Analytic primitives (boxes, capped cylinders, spheres) placed by an isometry,
//! their ray intersections and bounding boxes.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use crate::classes::SimClass;

pub type V3 = Vector3<f64>;
pub type P3 = Point3<f64>;

/// A ray with a unit direction.
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    pub origin: P3,
    pub dir: V3,
}

impl Ray {
    pub fn at(&self, t: f64) -> P3 {
        self.origin + self.dir * t
    }
}

/// A shape in its own frame, centred at the origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Cuboid {
        half: V3,
    },
    /// Capped cylinder along local z.
    Cylinder {
        radius: f64,
        half_height: f64,
    },
    Sphere {
        radius: f64,
    },
}

/// The nearest intersection with one primitive, in the primitive's frame.
#[derive(Debug, Clone, Copy)]
pub struct LocalHit {
    pub t: f64,
    pub normal_local: V3,
    pub point_local: P3,
}

/// A shape placed in the world, with its class and material index.
#[derive(Debug, Clone)]
pub struct Primitive {
    pub shape: Shape,
    pub world_from_local: Isometry3<f64>,
    /// `world_from_local` as a matrix, and its inverse's rotation and translation.
    world_rot: Matrix3<f64>,
    local_rot: Matrix3<f64>,
    local_shift: V3,
    aabb: Aabb,
    /// Centre and squared radius of the bounding ball.
    center: P3,
    ball_r2: f64,
    pub class: SimClass,
    pub material: u32,
}

impl Primitive {
    pub fn new(
        shape: Shape,
        world_from_local: Isometry3<f64>,
        class: SimClass,
        material: u32,
    ) -> Self {
        let local_from_world = world_from_local.inverse();
        let world_rot = *world_from_local.rotation.to_rotation_matrix().matrix();
        let center = P3::from(world_from_local.translation.vector);
        let half = match shape {
            Shape::Cuboid { half } => world_rot.abs() * half,
            Shape::Cylinder {
                radius,
                half_height,
            } => world_rot.abs() * V3::new(radius, radius, half_height),
            Shape::Sphere { radius } => V3::repeat(radius),
        };
        Self {
            shape,
            world_from_local,
            world_rot,
            local_rot: *local_from_world.rotation.to_rotation_matrix().matrix(),
            local_shift: local_from_world.translation.vector,
            aabb: Aabb::around(center, half),
            center,
            ball_r2: match shape {
                Shape::Cuboid { half } => half.norm_squared(),
                Shape::Cylinder {
                    radius,
                    half_height,
                } => radius * radius + half_height * half_height,
                Shape::Sphere { radius } => radius * radius,
            },
            class,
            material,
        }
    }

    pub fn aabb(&self) -> Aabb {
        self.aabb
    }

    pub fn center(&self) -> P3 {
        self.center
    }

    /// Nearest hit with `t_min < t < t_max`.
    #[inline]
    pub fn intersect(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<LocalHit> {
        // Cheap reject by the bounding ball before moving the ray into the local frame.
        let oc = self.center - ray.origin;
        let b = oc.dot(&ray.dir);
        let c = oc.norm_squared() - self.ball_r2;
        if c > 0.0 && (b < 0.0 || b * b < c || b - (b * b - c).sqrt() >= t_max) {
            return None;
        }
        let o = P3::from(self.local_rot * ray.origin.coords + self.local_shift);
        let d = self.local_rot * ray.dir;
        let (t, normal_local) = self.shape.intersect_local(&o, &d, t_min, t_max)?;
        Some(LocalHit {
            t,
            normal_local,
            point_local: o + d * t,
        })
    }

    pub fn normal_to_world(&self, normal_local: &V3) -> V3 {
        self.world_rot * normal_local
    }
}

impl Shape {
    fn intersect_local(&self, o: &P3, d: &V3, t_min: f64, t_max: f64) -> Option<(f64, V3)> {
        match *self {
            Shape::Cuboid { half } => cuboid(o, d, &half, t_min, t_max),
            Shape::Cylinder {
                radius,
                half_height,
            } => cylinder(o, d, radius, half_height, t_min, t_max),
            Shape::Sphere { radius } => sphere(o, d, radius, t_min, t_max),
        }
    }
}

fn cuboid(o: &P3, d: &V3, half: &V3, t_min: f64, t_max: f64) -> Option<(f64, V3)> {
    let (mut t_in, mut t_out) = (f64::NEG_INFINITY, f64::INFINITY);
    let mut axis_in = 0usize;
    for i in 0..3 {
        if d[i].abs() < 1e-12 {
            if o[i].abs() > half[i] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[i];
        let (mut a, mut b) = ((-half[i] - o[i]) * inv, (half[i] - o[i]) * inv);
        if a > b {
            std::mem::swap(&mut a, &mut b);
        }
        if a > t_in {
            t_in = a;
            axis_in = i;
        }
        t_out = t_out.min(b);
    }
    if t_in > t_out || t_in <= t_min || t_in >= t_max {
        return None;
    }
    let mut n = V3::zeros();
    n[axis_in] = -d[axis_in].signum();
    Some((t_in, n))
}

fn cylinder(o: &P3, d: &V3, r: f64, hh: f64, t_min: f64, t_max: f64) -> Option<(f64, V3)> {
    let mut best: Option<(f64, V3)> = None;
    let mut consider = |t: f64, n: V3| {
        if t > t_min && t < t_max && best.is_none_or(|(bt, _)| t < bt) {
            best = Some((t, n));
        }
    };
    let a = d.x * d.x + d.y * d.y;
    if a > 1e-12 {
        let b = o.x * d.x + o.y * d.y;
        let c = o.x * o.x + o.y * o.y - r * r;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            // Only the entering root: rays never start inside a primitive.
            let t = (-b - disc.sqrt()) / a;
            let z = o.z + t * d.z;
            if z.abs() <= hh {
                let p = o + d * t;
                consider(t, V3::new(p.x / r, p.y / r, 0.0));
            }
        }
    }
    if d.z.abs() > 1e-12 {
        let cap_z = -d.z.signum() * hh;
        let t = (cap_z - o.z) / d.z;
        let p = o + d * t;
        if p.x * p.x + p.y * p.y <= r * r {
            consider(t, V3::new(0.0, 0.0, cap_z.signum()));
        }
    }
    best
}

fn sphere(o: &P3, d: &V3, r: f64, t_min: f64, t_max: f64) -> Option<(f64, V3)> {
    let oc = o.coords;
    let b = oc.dot(d);
    let c = oc.dot(&oc) - r * r;
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t > t_min && t < t_max).then(|| (t, (oc + d * t) / r))
}

/// Axis-aligned bounding box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: P3,
    pub max: P3,
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb {
        min: P3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY),
        max: P3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY),
    };

    pub fn around(center: P3, half: V3) -> Self {
        Self {
            min: center - half,
            max: center + half,
        }
    }

    pub fn union(&self, other: &Aabb) -> Aabb {
        Aabb {
            min: self.min.inf(&other.min),
            max: self.max.sup(&other.max),
        }
    }

    pub fn center(&self) -> P3 {
        nalgebra::center(&self.min, &self.max)
    }

    /// Entry distance of a ray (given `1/dir`) if it meets the box before `t_max`.
    #[inline]
    pub fn entry(&self, origin: &P3, inv_dir: &V3, t_max: f64) -> Option<f64> {
        let (mut t0, mut t1) = (0.0f64, t_max);
        for i in 0..3 {
            let a = (self.min[i] - origin[i]) * inv_dir[i];
            let b = (self.max[i] - origin[i]) * inv_dir[i];
            let (a, b) = if a < b { (a, b) } else { (b, a) };
            t0 = t0.max(a);
            t1 = t1.min(b);
        }
        (t0 <= t1).then_some(t0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn ray(o: [f64; 3], d: [f64; 3]) -> Ray {
        Ray {
            origin: P3::from(o),
            dir: V3::from(d).normalize(),
        }
    }

    fn prim(shape: Shape, at: [f64; 3], yaw: f64) -> Primitive {
        let iso = Isometry3::from_parts(
            Translation3::from(V3::from(at)),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        );
        Primitive::new(shape, iso, SimClass::Clutter, 0)
    }

    #[test]
    fn hits_each_shape_at_its_surface() {
        let r = ray([0.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
        let b = prim(
            Shape::Cuboid {
                half: V3::new(0.5, 1.0, 1.0),
            },
            [3.0, 0.0, 0.0],
            0.0,
        );
        let h = b.intersect(&r, 1e-6, 100.0).unwrap();
        assert!((h.t - 2.5).abs() < 1e-12);
        assert_eq!(b.normal_to_world(&h.normal_local), V3::new(-1.0, 0.0, 0.0));

        let s = prim(Shape::Sphere { radius: 1.0 }, [5.0, 0.0, 0.0], 0.0);
        assert!((s.intersect(&r, 1e-6, 100.0).unwrap().t - 4.0).abs() < 1e-12);

        let c = prim(
            Shape::Cylinder {
                radius: 0.5,
                half_height: 1.0,
            },
            [4.0, 0.0, 0.0],
            0.3,
        );
        let h = c.intersect(&r, 1e-6, 100.0).unwrap();
        assert!((h.t - 3.5).abs() < 1e-12);
        // From above: the cap.
        let down = ray([4.0, 0.1, 5.0], [0.0, 0.0, -1.0]);
        let h = c.intersect(&down, 1e-6, 100.0).unwrap();
        assert!((h.t - 4.0).abs() < 1e-12);
        assert!((c.normal_to_world(&h.normal_local) - V3::z()).norm() < 1e-12);
        assert!(c.intersect(&down, 1e-6, 3.0).is_none());
    }

    #[test]
    fn rotated_box_aabb_contains_corners_and_is_hit_by_slab() {
        let b = prim(
            Shape::Cuboid {
                half: V3::new(1.0, 0.2, 0.3),
            },
            [0.0, 0.0, 0.0],
            0.7,
        );
        let bb = b.aabb();
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                let p = b.world_from_local * P3::new(sx, 0.2 * sy, 0.3);
                assert!(p.x <= bb.max.x + 1e-12 && p.x >= bb.min.x - 1e-12);
                assert!(p.y <= bb.max.y + 1e-12 && p.y >= bb.min.y - 1e-12);
            }
        }
        let r = ray([-5.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
        let inv = r.dir.map(|x| 1.0 / x);
        assert!(bb.entry(&r.origin, &inv, 100.0).is_some());
        assert!(bb.entry(&r.origin, &inv, 1.0).is_none());
    }
}
