//! A random furnished room, fully determined by a seed: room, camera loop,
//! furniture, figures, clutter, lights; primitives gathered in a BVH.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::aim::Target;
use crate::arrange;
use crate::builder::{SceneBuilder, SceneObject};
use crate::bvh::Bvh;
use crate::geometry::{P3, V3};
use crate::hash;
use crate::layout::Layout;
use crate::path::CameraPath;
use crate::room::Room;
use crate::texture::{hsv, Material, Rgb};
use crate::{SimError, SimResult};

/// A point light with a soft distance falloff `1 / (1 + (d / falloff_m)²)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Light {
    pub position: P3,
    pub colour: Rgb,
    pub falloff_m: f64,
}

#[derive(Debug, Clone)]
pub struct Scene {
    pub seed: u64,
    pub room: Room,
    pub materials: Vec<Material>,
    pub bvh: Bvh,
    pub objects: Vec<SceneObject>,
    pub lights: Vec<Light>,
    pub ambient: f32,
    /// Colour gain, set so that views along the path are neither dark nor washed out.
    pub exposure: f32,
    pub path: CameraPath,
}

/// How many redraws a seed gets before generation gives up.
const ATTEMPTS: u64 = 12;

impl Scene {
    /// The room for `seed`; every class of `SimClass::ALL` is in it.
    pub fn generate(seed: u64) -> SimResult<Self> {
        for attempt in 0..ATTEMPTS {
            let mut rng = ChaCha8Rng::seed_from_u64(hash::hash(&[seed, attempt]));
            if let Some(mut scene) = try_generate(&mut rng, seed) {
                scene.exposure = crate::render::auto_exposure(&scene);
                let size = scene.room.size;
                tracing::debug!(
                    seed,
                    attempt,
                    room_m = ?[size.x, size.y, size.z],
                    objects = scene.objects.len(),
                    primitives = scene.bvh.prims().len(),
                    lights = scene.lights.len(),
                    exposure = scene.exposure,
                    "scene generated"
                );
                return Ok(scene);
            }
        }
        Err(SimError::Placement(format!(
            "seed {seed}: no room in {ATTEMPTS} draws fitted every class"
        )))
    }
}

fn try_generate(rng: &mut ChaCha8Rng, seed: u64) -> Option<Scene> {
    let size = V3::new(
        rng.random_range(3.0..8.0),
        rng.random_range(3.0..8.0),
        rng.random_range(2.5..3.0),
    );
    let mut b = SceneBuilder::default();
    let room = room_materials(rng, &mut b, size);
    let mut path = CameraPath::random(rng, size.x, size.y);
    let mut layout = Layout::new(size.x, size.y, path.corridor(0.05));
    let area = size.x * size.y;
    let sit_p = rng.random_range(0.2..0.6);

    let mut total = arrange::table_group(rng, &mut b, &mut layout, true, sit_p)?;
    for _ in 1..rng.random_range(1..=(1 + (area / 16.0) as usize).min(3)) {
        total += arrange::table_group(rng, &mut b, &mut layout, false, sit_p);
    }
    for _ in 0..rng.random_range(0..=2) {
        total += arrange::free_chair(rng, &mut b, &mut layout, sit_p);
    }
    for _ in 0..rng.random_range(1..=3) {
        total += arrange::standing_person(rng, &mut b, &mut layout);
    }
    // The classes a random draw may have missed, with the rest of the room's space.
    for _ in 0..5 {
        if total.chairs > 0 && total.persons > 0 {
            break;
        }
        if total.chairs == 0 {
            total += arrange::free_chair(rng, &mut b, &mut layout, 0.0);
        }
        if total.persons == 0 {
            total += arrange::standing_person(rng, &mut b, &mut layout);
        }
    }
    if total.chairs == 0 || total.persons == 0 || total.monitors == 0 {
        return None;
    }
    let mut clutter = 0;
    for _ in 0..rng.random_range(1..=3) {
        let n = rng.random_range(3..=8);
        let spread = rng.random_range(0.3..0.7);
        clutter += arrange::clutter(rng, &mut b, &mut layout, n, spread);
    }
    let singles = rng.random_range(3..=(3 + (area * 0.6) as usize));
    clutter += arrange::clutter(rng, &mut b, &mut layout, singles, 0.0);
    if clutter < 3 {
        return None;
    }
    let targets: Vec<Target> = b
        .objects
        .iter()
        .map(|o| {
            let (c, d) = (o.aabb.center(), o.aabb.max - o.aabb.min);
            Target {
                xy: [c.x, c.y],
                weight: (d.x * d.y * d.z).cbrt().max(0.1),
            }
        })
        .collect();
    path.aim_at(&targets);
    let lights = lights(rng, &size);
    Some(Scene {
        seed,
        room,
        materials: b.materials,
        bvh: Bvh::build(b.prims),
        objects: b.objects,
        lights,
        ambient: rng.random_range(0.15..0.35),
        exposure: 1.0,
        path,
    })
}

fn room_materials(rng: &mut impl Rng, b: &mut SceneBuilder, size: V3) -> Room {
    let floor_material = b.random_material(rng);
    let wall = b.random_material(rng);
    // One wall in four is an accent wall; the ceiling is pale.
    let accent = if rng.random_bool(0.4) {
        b.random_material(rng)
    } else {
        wall
    };
    let mut wall_materials = [wall; 4];
    wall_materials[rng.random_range(0..4)] = accent;
    let pale = rng.random_range(0.6f32..0.95);
    let ceiling = if rng.random_bool(0.7) {
        Material::solid(hsv(
            rng.random_range(0.0..1.0),
            rng.random_range(0.0..0.1),
            pale,
        ))
    } else {
        Material::random(rng)
    };
    Room {
        size,
        floor_material,
        ceiling_material: b.material(ceiling),
        wall_materials,
    }
}

fn lights(rng: &mut impl Rng, size: &V3) -> Vec<Light> {
    let n = rng.random_range(1..=3);
    let total = rng.random_range(1.0f32..1.6);
    (0..n)
        .map(|_| {
            let tint = hsv(rng.random_range(0.05..0.6), rng.random_range(0.0..0.2), 1.0);
            Light {
                position: P3::new(
                    rng.random_range(0.4..size.x - 0.4),
                    rng.random_range(0.4..size.y - 0.4),
                    size.z - rng.random_range(0.15..0.4),
                ),
                colour: tint.map(|c| c * total / n as f32),
                falloff_m: rng.random_range(2.0..3.5),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::classes::SimClass;

    #[test]
    fn every_seed_gets_every_object_class() {
        for seed in 0..12 {
            let scene = Scene::generate(seed).unwrap();
            for class in &SimClass::ALL[2..] {
                assert!(
                    scene.objects.iter().any(|o| o.class == *class),
                    "seed {seed}: no {}",
                    class.name()
                );
            }
            // Everything stays inside the room.
            for o in &scene.objects {
                assert!(
                    o.aabb.min.x > 0.0 && o.aabb.min.y > 0.0 && o.aabb.min.z >= -1e-9,
                    "seed {seed}: {o:?}"
                );
                assert!(o.aabb.max.x < scene.room.size.x && o.aabb.max.y < scene.room.size.y);
                assert!(o.aabb.max.z < scene.room.size.z);
            }
        }
    }

    #[test]
    fn aimed_camera_turns_no_faster_than_60_degrees_per_second() {
        for seed in 0..6 {
            let scene = Scene::generate(seed).unwrap();
            let dt = 1.0 / 30.0;
            let mut prev = scene.path.world_from_camera(0.0);
            for k in 1..(30.0 / dt) as usize {
                let pose = scene.path.world_from_camera(k as f64 * dt);
                let rate = pose.rotation.angle_to(&prev.rotation).to_degrees() / dt;
                assert!(rate < 60.0, "seed {seed}: {rate} deg/s at frame {k}");
                prev = pose;
            }
            assert!((0.7..=3.0).contains(&scene.exposure));
        }
    }

    #[test]
    fn same_seed_same_scene() {
        let (a, b) = (Scene::generate(5).unwrap(), Scene::generate(5).unwrap());
        assert_eq!(a.objects, b.objects);
        assert_eq!(a.materials, b.materials);
        assert_ne!(Scene::generate(6).unwrap().objects, a.objects);
    }
}
