//! Collecting primitives and materials while a scene is laid out: objects are
//! lists of [`Part`]s in their own floor frame (origin on the floor, +x forward,
//! z up) placed by one isometry.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use crate::classes::SimClass;
use crate::geometry::{Aabb, Primitive, Shape, V3};
use crate::texture::Material;

/// One primitive of an object, in the object's frame.
#[derive(Debug, Clone)]
pub struct Part {
    pub shape: Shape,
    pub pose: Isometry3<f64>,
    pub material: u32,
}

impl Part {
    pub fn cuboid(center: V3, half: V3, material: u32) -> Self {
        Self::rotated_cuboid(center, half, UnitQuaternion::identity(), material)
    }

    pub fn rotated_cuboid(
        center: V3,
        half: V3,
        rotation: UnitQuaternion<f64>,
        material: u32,
    ) -> Self {
        Self {
            shape: Shape::Cuboid { half },
            pose: Isometry3::from_parts(Translation3::from(center), rotation),
            material,
        }
    }

    pub fn sphere(center: V3, radius: f64, material: u32) -> Self {
        Self {
            shape: Shape::Sphere { radius },
            pose: Isometry3::from_parts(Translation3::from(center), UnitQuaternion::identity()),
            material,
        }
    }

    /// A capped cylinder whose axis runs from `a` to `b`.
    pub fn cylinder(a: V3, b: V3, radius: f64, material: u32) -> Self {
        let axis = b - a;
        let rotation = UnitQuaternion::rotation_between(&V3::z(), &axis).unwrap_or_else(|| {
            // Anti-parallel to z: any half turn about x.
            UnitQuaternion::from_axis_angle(&V3::x_axis(), std::f64::consts::PI)
        });
        Self {
            shape: Shape::Cylinder {
                radius,
                half_height: 0.5 * axis.norm(),
            },
            pose: Isometry3::from_parts(Translation3::from((a + b) * 0.5), rotation),
            material,
        }
    }
}

/// One placed object, for the ground-truth object list.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObject {
    pub class: SimClass,
    pub aabb: Aabb,
}

#[derive(Debug, Default)]
pub struct SceneBuilder {
    pub prims: Vec<Primitive>,
    pub materials: Vec<Material>,
    pub objects: Vec<SceneObject>,
}

impl SceneBuilder {
    pub fn material(&mut self, m: Material) -> u32 {
        self.materials.push(m);
        (self.materials.len() - 1) as u32
    }

    /// A random material, registered.
    pub fn random_material(&mut self, rng: &mut impl rand::Rng) -> u32 {
        self.material(Material::random(rng))
    }

    /// Places `parts` (one object of `class`) at `world_from_object`.
    pub fn add(&mut self, class: SimClass, world_from_object: &Isometry3<f64>, parts: &[Part]) {
        let mut aabb = Aabb::EMPTY;
        for p in parts {
            let prim = Primitive::new(p.shape, world_from_object * p.pose, class, p.material);
            aabb = aabb.union(&prim.aabb());
            self.prims.push(prim);
        }
        if !parts.is_empty() {
            self.objects.push(SceneObject { class, aabb });
        }
    }
}

/// The floor frame of an object at `(x, y)` turned by `yaw` about z.
pub fn floor_pose(x: f64, y: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, 0.0),
        UnitQuaternion::from_axis_angle(&V3::z_axis(), yaw),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Ray, P3};

    #[test]
    fn cylinder_between_points_is_hit_along_its_length() {
        let p = Part::cylinder(V3::new(0.0, 0.0, 1.0), V3::new(2.0, 0.0, 1.0), 0.1, 0);
        let prim = Primitive::new(p.shape, p.pose, SimClass::Person, 0);
        let ray = Ray {
            origin: P3::new(1.5, 0.0, 3.0),
            dir: -V3::z(),
        };
        let h = prim.intersect(&ray, 0.0, 10.0).unwrap();
        assert!((h.t - 1.9).abs() < 1e-9);
        let down = Part::cylinder(V3::new(0.0, 0.0, 1.0), V3::new(0.0, 0.0, 0.0), 0.1, 0);
        assert!((down.pose.translation.vector - V3::new(0.0, 0.0, 0.5)).norm() < 1e-12);
    }
}
