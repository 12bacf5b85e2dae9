//! Ray casting one view: per pixel the nearest surface (room or primitive), its
//! depth along the optical axis, class, incidence angle, and a Lambert-shaded
//! colour under ambient + point lights with hard shadows and a little sensor noise.
//! Work goes by 8x8 tiles, each with the primitives its rays and shadow rays may
//! meet ([`crate::cull`]); bands of tile rows run in parallel. Every random value
//! is a hash of the pixel, so the result does not depend on the thread count.

use nalgebra::Isometry3;
use rayon::prelude::*;

use crate::camera::Camera;
use crate::cull::{self, Cone, Frustum};
use crate::geometry::{Aabb, LocalHit, Primitive, Ray, P3, V3};
use crate::hash;
use crate::scene::Scene;
use crate::texture::Rgb;

/// Shadow rays start this far off the surface.
const SURFACE_EPS_M: f64 = 1e-4;
/// Standard deviation of the colour noise, in [0, 1] units.
const COLOUR_NOISE: f64 = 0.012;

/// What one view saw, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct GBuffer {
    pub width: u32,
    pub height: u32,
    /// RGB8, 3 bytes per pixel.
    pub rgb: Vec<u8>,
    /// True depth along the optical axis (m).
    pub depth_m: Vec<f32>,
    pub labels: Vec<u8>,
    /// |cos| of the angle between the ray and the surface normal.
    pub cos_incidence: Vec<f32>,
}

/// Pixels per tile side: culling works per tile.
const TILE: usize = 8;

/// Renders the view from `world_from_camera`; `noise_key` keys the colour noise.
pub fn render(
    scene: &Scene,
    camera: &Camera,
    world_from_camera: &Isometry3<f64>,
    noise_key: u64,
) -> GBuffer {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut g = GBuffer {
        width: camera.width,
        height: camera.height,
        rgb: vec![0; w * h * 3],
        depth_m: vec![0.0; w * h],
        labels: vec![0; w * h],
        cos_incidence: vec![0.0; w * h],
    };
    let view = View {
        scene,
        camera,
        pose: world_from_camera,
        noise_key,
    };
    g.rgb
        .par_chunks_mut(TILE * w * 3)
        .zip(g.depth_m.par_chunks_mut(TILE * w))
        .zip(g.labels.par_chunks_mut(TILE * w))
        .zip(g.cos_incidence.par_chunks_mut(TILE * w))
        .enumerate()
        .for_each(|(band, (((rgb, depth), labels), cos))| {
            let mut out = Band {
                v0: band * TILE,
                width: w,
                rgb,
                depth,
                labels,
                cos,
            };
            let mut scratch = Scratch::default();
            for u0 in (0..w).step_by(TILE) {
                view.tile(u0, (u0 + TILE).min(w), &mut out, &mut scratch);
            }
        });
    g
}

struct View<'a> {
    scene: &'a Scene,
    camera: &'a Camera,
    pose: &'a Isometry3<f64>,
    noise_key: u64,
}

/// A band of `TILE` rows of the output, starting at row `v0`.
struct Band<'a> {
    v0: usize,
    width: usize,
    rgb: &'a mut [u8],
    depth: &'a mut [f32],
    labels: &'a mut [u8],
    cos: &'a mut [f32],
}

/// Per-thread buffers reused from tile to tile.
#[derive(Default)]
struct Scratch {
    candidates: Vec<u32>,
    occluders: Vec<Occluders>,
    hits: Vec<SurfaceHit>,
}

/// What may shadow a tile from one light, and what last did (tried first:
/// neighbouring pixels are usually shadowed by the same primitive).
#[derive(Default)]
struct Occluders {
    candidates: Vec<u32>,
    last_hit: Option<u32>,
}

/// The surface a camera ray met.
struct SurfaceHit {
    u: usize,
    v: usize,
    /// Ray length and its z component (depth = t · z).
    t: f64,
    dir_z: f64,
    point: P3,
    /// Facing the camera.
    normal: V3,
    label: u8,
    material: u32,
    /// The primitive hit, `u32::MAX` for the room.
    prim: u32,
    albedo_at: (P3, V3),
    cos_incidence: f32,
}

impl View<'_> {
    fn ray(&self, u: usize, v: usize) -> (Ray, f64) {
        let d = self.camera.ray_camera(u as f64, v as f64);
        let norm = d.norm();
        let ray = Ray {
            origin: P3::from(self.pose.translation.vector),
            dir: self.pose.rotation * (d / norm),
        };
        (ray, 1.0 / norm)
    }

    fn tile(&self, u0: usize, u1: usize, out: &mut Band, s: &mut Scratch) {
        let rows = out.depth.len() / out.width;
        let (v0, v1) = (out.v0, out.v0 + rows);
        let corner = |u: usize, v: usize| self.ray(u, v).0.dir;
        let frustum = Frustum::through(
            P3::from(self.pose.translation.vector),
            [
                corner(u0, v0),
                corner(u1 - 1, v0),
                corner(u1 - 1, v1 - 1),
                corner(u0, v1 - 1),
            ],
        );
        let prims = self.scene.bvh.prims();
        cull::collect(&self.scene.bvh, |b| frustum.may_touch(b), &mut s.candidates);
        s.hits.clear();
        let mut receivers = Aabb::EMPTY;
        for v in v0..v1 {
            for u in u0..u1 {
                let (ray, dir_z) = self.ray(u, v);
                let hit = self.trace(&ray, dir_z, &s.candidates, prims);
                receivers = receivers.union(&Aabb::around(hit.point, V3::repeat(SURFACE_EPS_M)));
                s.hits.push(SurfaceHit { u, v, ..hit });
            }
        }
        s.occluders
            .resize_with(self.scene.lights.len(), Occluders::default);
        for (light, occ) in self.scene.lights.iter().zip(s.occluders.iter_mut()) {
            occ.last_hit = None;
            let list = &mut occ.candidates;
            match Cone::around(light.position, &receivers) {
                Some(cone) => cull::collect(&self.scene.bvh, |b| cone.may_touch(b), list),
                None => {
                    list.clear();
                    list.extend(0..prims.len() as u32);
                }
            }
        }
        for hit in &s.hits {
            let colour = self.colour(hit, &mut s.occluders);
            let i = (hit.v - out.v0) * out.width + hit.u;
            out.depth[i] = (hit.t * hit.dir_z) as f32;
            out.labels[i] = hit.label;
            out.cos[i] = hit.cos_incidence;
            out.rgb[3 * i..3 * i + 3].copy_from_slice(&self.sensor_rgb(hit.u, hit.v, colour));
        }
    }

    /// What the colour sensor reads for linear `colour` at pixel `(u, v)`:
    /// exposure, tone curve, vignetting, noise, 8 bits.
    fn sensor_rgb(&self, u: usize, v: usize, colour: Rgb) -> [u8; 3] {
        let pixel = (v * self.camera.width as usize + u) as u64;
        let (du, dv) = (
            (u as f64 - self.camera.cx) / self.camera.cx,
            (v as f64 - self.camera.cy) / self.camera.cx,
        );
        let vignette = 1.0 - 0.18 * (du * du + dv * dv);
        let base = hash::hash(&[self.noise_key, pixel]);
        std::array::from_fn(|c| {
            let n = hash::approx_gaussian(hash::mix64(base ^ c as u64));
            let x = f64::from(tone(colour[c] * self.scene.exposure)) * vignette + COLOUR_NOISE * n;
            (x.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
        })
    }

    /// The nearest of the room and the candidate primitives.
    fn trace(&self, ray: &Ray, dir_z: f64, candidates: &[u32], prims: &[Primitive]) -> SurfaceHit {
        let room = self.scene.room.exit(ray);
        let mut best: Option<(u32, LocalHit)> = None;
        let mut limit = room.t;
        for &c in candidates {
            if let Some(h) = prims[c as usize].intersect(ray, 0.0, limit) {
                limit = h.t;
                best = Some((c, h));
            }
        }
        let (t, normal, label, material, albedo_at) = match best {
            Some((c, h)) => {
                let prim = &prims[c as usize];
                let n = prim.normal_to_world(&h.normal_local);
                (
                    h.t,
                    n,
                    prim.class.id(),
                    prim.material,
                    (h.point_local, h.normal_local),
                )
            }
            None => {
                let p = ray.at(room.t);
                let m = self.scene.room.material(room.surface);
                (
                    room.t,
                    room.normal,
                    room.surface.class().id(),
                    m,
                    (p, room.normal),
                )
            }
        };
        let prim = best.map_or(u32::MAX, |(c, _)| c);
        let normal = if normal.dot(&ray.dir) > 0.0 {
            -normal
        } else {
            normal
        };
        SurfaceHit {
            u: 0,
            v: 0,
            t,
            dir_z,
            point: ray.at(t) + normal * SURFACE_EPS_M,
            normal,
            label,
            material,
            prim,
            albedo_at,
            cos_incidence: (-normal.dot(&ray.dir)) as f32,
        }
    }

    fn colour(&self, hit: &SurfaceHit, occluders: &mut [Occluders]) -> Rgb {
        let material = &self.scene.materials[hit.material as usize];
        let albedo = material.albedo(&hit.albedo_at.0, &hit.albedo_at.1);
        if material.emissive {
            return albedo;
        }
        let light = self.irradiance(hit, occluders);
        [
            albedo[0] * light[0],
            albedo[1] * light[1],
            albedo[2] * light[2],
        ]
    }

    /// Ambient plus each unshadowed light's Lambert term with soft falloff. A
    /// convex primitive cannot shadow its own lit side, so the hit one is skipped.
    fn irradiance(&self, hit: &SurfaceHit, occluders: &mut [Occluders]) -> Rgb {
        let (p, normal) = (&hit.point, &hit.normal);
        let prims = self.scene.bvh.prims();
        let mut e = [self.scene.ambient; 3];
        for (light, occ) in self.scene.lights.iter().zip(occluders) {
            let to_light = light.position - p;
            let dist = to_light.norm();
            let dir = to_light / dist;
            let cos = normal.dot(&dir);
            if cos <= 0.0 {
                continue;
            }
            let shadow_ray = Ray { origin: *p, dir };
            let blocks = |c: u32| {
                c != hit.prim
                    && prims[c as usize]
                        .intersect(&shadow_ray, 0.0, dist)
                        .is_some()
            };
            let blocked = occ.last_hit.is_some_and(blocks) || {
                let found = occ.candidates.iter().copied().find(|&c| blocks(c));
                occ.last_hit = found.or(occ.last_hit);
                found.is_some()
            };
            if blocked {
                continue;
            }
            let k = (cos / (1.0 + (dist / light.falloff_m).powi(2))) as f32;
            for (e, c) in e.iter_mut().zip(light.colour) {
                *e += k * c;
            }
        }
        e
    }
}

/// A gentle shoulder so that bright spots do not clip flat.
fn tone(x: f32) -> f32 {
    let x = x.max(0.0);
    x / (1.0 + 0.25 * x) * 1.25
}

/// Mean brightness in [0, 1] that [`auto_exposure`] aims at.
const TARGET_BRIGHTNESS: f32 = 0.42;

/// The exposure that brings the mean brightness of eight small views around the
/// camera loop to [`TARGET_BRIGHTNESS`], within [0.7, 3]. Renders with the
/// scene's current exposure, which it assumes to be 1.
pub fn auto_exposure(scene: &Scene) -> f32 {
    let probe = Camera::kinect(80, 60);
    let lap = scene.path.lap_seconds();
    let views = 8;
    let mut sum = 0.0f64;
    for k in 0..views {
        let pose = scene.path.world_from_camera(lap * k as f64 / views as f64);
        let g = render(scene, &probe, &pose, 0);
        sum += g.rgb.iter().map(|&c| f64::from(c)).sum::<f64>() / (255.0 * g.rgb.len() as f64);
    }
    let mean = (sum / views as f64) as f32;
    // Undo the tone curve: t = 1.25x / (1 + 0.25x)  ⇔  x = t / (1.25 − 0.25t).
    let linear = |t: f32| t / (1.25 - 0.25 * t.min(0.99));
    (linear(TARGET_BRIGHTNESS) / linear(mean.max(0.02))).clamp(0.7, 3.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn culled_tiles_render_exactly_what_a_full_search_gives() {
        let scene = Scene::generate(2).unwrap();
        let camera = Camera::kinect(48, 36);
        let prims = scene.bvh.prims();
        let all: Vec<u32> = (0..prims.len() as u32).collect();
        for k in 0..6 {
            let pose = scene.path.world_from_camera(k as f64 * 2.5);
            let g = render(&scene, &camera, &pose, 9);
            let view = View {
                scene: &scene,
                camera: &camera,
                pose: &pose,
                noise_key: 9,
            };
            for v in 0..36 {
                for u in 0..48 {
                    let (ray, dir_z) = view.ray(u, v);
                    let hit = SurfaceHit {
                        u,
                        v,
                        ..view.trace(&ray, dir_z, &all, prims)
                    };
                    let mut occ: Vec<Occluders> = scene
                        .lights
                        .iter()
                        .map(|_| Occluders {
                            candidates: all.clone(),
                            last_hit: None,
                        })
                        .collect();
                    let rgb = view.sensor_rgb(u, v, view.colour(&hit, &mut occ));
                    let i = v * 48 + u;
                    assert_eq!(g.labels[i], hit.label, "view {k} pixel {u},{v}");
                    assert_eq!(g.depth_m[i], (hit.t * hit.dir_z) as f32);
                    assert_eq!(&g.rgb[3 * i..3 * i + 3], &rgb[..], "view {k} pixel {u},{v}");
                }
            }
        }
    }
}
