//! One frame's pseudo-labels from the scene's planes: floor, wall and table where the
//! depth says so, unlabelled elsewhere.

use image::GrayImage;
use nalgebra::{Isometry3, Vector3};
use semlink_proto::Intrinsics;
use semlink_rgbd::DepthImage;
use semlink_sim::{SimClass, UNLABELLED};

use super::register::{shift_image, PixelShift};
use super::scene::SceneGeometry;
use super::surface::surfels;

const NORMAL_TOL_DEG: f64 = 20.0;
const HEIGHT_TOL_M: f64 = 0.05;
const WALL_DISTANCE_M: f64 = 0.06;
const WALL_NORMAL_TOL_DEG: f64 = 25.0;
/// Labels are computed on a 2-px grid and filled in 2x2.
const STEP: u32 = 2;
/// Kinect depth is noisy at the pixel scale: normals over ~3 cm at 1 m (10 px at 640 wide).
pub fn normal_reach(width: u32) -> u32 {
    (width / 64).max(3)
}
/// Boundaries between classes, where registration and normals are least sure, are left
/// unlabelled this far on either side.
const ERODE_PX: i32 = 3;

/// Labels in colour-image coordinates.
pub fn label_frame(
    depth: &DepthImage,
    k: &Intrinsics,
    world_from_camera: &Isometry3<f64>,
    scene: &SceneGeometry,
    shift: PixelShift,
) -> GrayImage {
    let (w, h) = depth.dimensions();
    let mut labels = GrayImage::from_pixel(w, h, image::Luma([UNLABELLED]));
    let up = Vector3::from(scene.up);
    let (cos_n, sin_n) = (
        NORMAL_TOL_DEG.to_radians().cos(),
        NORMAL_TOL_DEG.to_radians().sin(),
    );
    let cos_wall = WALL_NORMAL_TOL_DEG.to_radians().cos();
    for s in surfels(depth, k, STEP, normal_reach(w)) {
        let p = world_from_camera * nalgebra::Point3::from(s.point);
        let n = world_from_camera.rotation * s.normal;
        let height = p.coords.dot(&up);
        let facing_up = n.dot(&up);
        let class = if facing_up > cos_n {
            if scene
                .floor_height
                .is_some_and(|f| (height - f).abs() < HEIGHT_TOL_M)
            {
                Some(SimClass::Floor)
            } else if scene
                .table_heights
                .iter()
                .any(|t| (height - t).abs() < HEIGHT_TOL_M)
            {
                Some(SimClass::Table)
            } else {
                None
            }
        } else if facing_up.abs() < sin_n
            && scene.walls.iter().any(|wall| {
                let wn = Vector3::from(wall.normal);
                (wn.dot(&p.coords) - wall.offset).abs() < WALL_DISTANCE_M && wn.dot(&n) > cos_wall
            })
        {
            Some(SimClass::Wall)
        } else {
            None
        };
        if let Some(c) = class {
            for v in s.v..(s.v + STEP).min(h) {
                for u in s.u..(s.u + STEP).min(w) {
                    labels.put_pixel(u, v, image::Luma([c.id()]));
                }
            }
        }
    }
    erode(&shift_image(&labels, shift, image::Luma([UNLABELLED])))
}

/// Keeps a label only where the pixels `ERODE_PX` away in the 8 directions agree.
fn erode(labels: &GrayImage) -> GrayImage {
    let (w, h) = (labels.width() as i32, labels.height() as i32);
    GrayImage::from_fn(w as u32, h as u32, |u, v| {
        let c = labels.get_pixel(u, v)[0];
        if c == UNLABELLED {
            return image::Luma([c]);
        }
        let r = ERODE_PX;
        let same = [
            (-r, 0),
            (r, 0),
            (0, -r),
            (0, r),
            (-r, -r),
            (r, r),
            (-r, r),
            (r, -r),
        ]
        .iter()
        .all(|&(du, dv)| {
            let (x, y) = (u as i32 + du, v as i32 + dv);
            x >= 0 && y >= 0 && x < w && y < h && labels.get_pixel(x as u32, y as u32)[0] == c
        });
        image::Luma([if same { c } else { UNLABELLED }])
    })
}
