//! Points and normals from one depth image, in the depth camera's frame.

use nalgebra::Vector3;
use semlink_proto::Intrinsics;
use semlink_rgbd::DepthImage;

/// A back-projected pixel with its surface normal (unit, facing the camera).
#[derive(Debug, Clone, Copy)]
pub struct Surfel {
    pub u: u32,
    pub v: u32,
    pub point: Vector3<f64>,
    pub normal: Vector3<f64>,
}

/// Surfels on a `step`-pixel grid; the normal comes from the neighbours `reach` pixels
/// away, and pixels whose neighbourhood crosses a depth edge or a hole are left out:
/// those are where a normal means nothing.
pub fn surfels(depth: &DepthImage, k: &Intrinsics, step: u32, reach: u32) -> Vec<Surfel> {
    let (w, h) = depth.dimensions();
    let scale = if k.depth_scale > 0.0 {
        k.depth_scale
    } else {
        5000.0
    };
    let point = |u: u32, v: u32| -> Option<Vector3<f64>> {
        let raw = depth.get_pixel(u, v)[0];
        (raw > 0).then(|| {
            let z = raw as f64 / scale;
            Vector3::new(
                (u as f64 - k.cx) * z / k.fx,
                (v as f64 - k.cy) * z / k.fy,
                z,
            )
        })
    };
    let mut out = Vec::new();
    let step = step.max(1);
    for v in (reach..h.saturating_sub(reach)).step_by(step as usize) {
        for u in (reach..w.saturating_sub(reach)).step_by(step as usize) {
            let Some(p) = point(u, v) else { continue };
            let (Some(l), Some(r), Some(t), Some(b)) = (
                point(u - reach, v),
                point(u + reach, v),
                point(u, v - reach),
                point(u, v + reach),
            ) else {
                continue;
            };
            // Planarity, not equal depth: a floor seen at a grazing angle changes depth
            // fast but linearly; a depth edge or a corner between the neighbours does not.
            let tol = 0.02 * p.z + 0.005;
            if (l.z + r.z - 2.0 * p.z).abs() > tol || (t.z + b.z - 2.0 * p.z).abs() > tol {
                continue;
            }
            let Some(mut n) = (r - l).cross(&(b - t)).try_normalize(1e-12) else {
                continue;
            };
            if n.dot(&p) > 0.0 {
                n = -n;
            }
            out.push(Surfel {
                u,
                v,
                point: p,
                normal: n,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fronto_parallel_wall_faces_the_camera() {
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 32.0,
            cy: 24.0,
            distortion: vec![],
            depth_scale: 5000.0,
            rolling_shutter_s: 0.0,
        };
        let depth = DepthImage::from_pixel(64, 48, image::Luma([10_000]));
        let s = surfels(&depth, &k, 4, 2);
        assert!(!s.is_empty());
        for x in &s {
            assert!((x.point.z - 2.0).abs() < 1e-9);
            assert!((x.normal - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
        }
    }

    #[test]
    fn holes_and_edges_give_no_normal() {
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 32.0,
            cy: 24.0,
            distortion: vec![],
            depth_scale: 5000.0,
            rolling_shutter_s: 0.0,
        };
        let mut depth = DepthImage::from_pixel(64, 48, image::Luma([10_000]));
        for v in 0..48 {
            for u in 32..64 {
                depth.put_pixel(u, v, image::Luma([20_000]));
            }
            depth.put_pixel(10, v, image::Luma([0]));
        }
        let s = surfels(&depth, &k, 1, 2);
        // Reach 2: a normal at u needs u-2, u, u+2; the hole at 10 rules out 8, 10 and 12,
        // the step between 31 and 32 rules out 30..=33.
        assert!(s
            .iter()
            .all(|x| !(30..=33).contains(&x.u) && ![8, 10, 12].contains(&x.u)));
        assert!(s.iter().any(|x| x.u == 9) && s.iter().any(|x| x.u == 34));
    }
}
