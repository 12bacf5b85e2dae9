use image::{Luma, Rgb};

use super::*;

const SCALE: f64 = 5000.0;

fn depth_camera() -> Intrinsics {
    Intrinsics {
        fx: 292.5,
        fy: 292.5,
        cx: 160.0,
        cy: 120.0,
        distortion: Vec::new(),
        depth_scale: SCALE,
        rolling_shutter_s: 0.0,
    }
}

/// Fronto-parallel boards `(x0, x1, y0, y1, z, grey)` before a wall at 3 m: the
/// same scene seen by the depth camera and by a colour camera beside it.
fn boards(frame: usize) -> Vec<[f64; 6]> {
    let s = frame as f64 * 0.13;
    vec![
        [-0.9 + s, -0.3 + s, -0.5, 0.2, 1.1, 200.0],
        [0.1 - s, 0.7 - s, -0.2 + s, 0.6, 1.6, 60.0],
        [-0.4, 0.3, 0.4 - s, 0.9, 2.2 - s, 150.0],
        [0.5, 1.2, -0.9, -0.3 + s, 0.8 + s, 20.0],
    ]
}

/// What a pinhole at `centre` (depth-camera coordinates) sees: the nearest
/// board's grey (the wall's is 100) and its depth.
fn render(camera: &ColourCamera, centre: [f64; 3], frame: usize) -> (RgbImage, DepthImage) {
    let (w, h) = (320, 240);
    let mut rgb = RgbImage::new(w, h);
    let mut depth = DepthImage::new(w, h);
    let scene = boards(frame);
    for v in 0..h {
        for u in 0..w {
            let dx = (f64::from(u) - camera.cx) / camera.fx;
            let dy = (f64::from(v) - camera.cy) / camera.fy;
            let (mut z, mut grey) = (3.0, 100.0);
            for &[x0, x1, y0, y1, zb, g] in &scene {
                let s = zb - centre[2];
                let (x, y) = (centre[0] + s * dx, centre[1] + s * dy);
                if zb < z && (x0..x1).contains(&x) && (y0..y1).contains(&y) {
                    (z, grey) = (zb, g);
                }
            }
            rgb.put_pixel(u, v, Rgb([grey as u8, (255.0 - grey) as u8, 128]));
            depth.put_pixel(u, v, Luma([(z * SCALE) as u16]));
        }
    }
    (rgb, depth)
}

fn kinect_like() -> ColourCamera {
    ColourCamera {
        fx: 263.0,
        fy: 263.0,
        cx: 162.0,
        cy: 117.5,
        offset_m: [-0.032, 0.005, 0.0],
    }
}

/// Depth from the depth camera, colour from `colour` beside it.
fn unregistered_frames(colour: &ColourCamera, n: usize) -> Vec<(RgbImage, DepthImage)> {
    let k = depth_camera();
    let centre = colour.offset_m.map(|o| -o);
    (0..n)
        .map(|i| {
            let (_, depth) = render(&ColourCamera::same_as(&k), [0.0; 3], i);
            let (rgb, _) = render(colour, centre, i);
            (rgb, depth)
        })
        .collect()
}

#[test]
fn the_colour_camera_beside_the_depth_camera_is_found_from_the_edges() {
    let truth = kinect_like();
    let est = estimate_colour_camera(&unregistered_frames(&truth, 4), &depth_camera()).unwrap();
    let c = est.colour;
    assert!((c.fx - truth.fx).abs() < 0.02 * truth.fx, "{c:?}");
    assert!(
        (c.cx - truth.cx).abs() < 2.0 && (c.cy - truth.cy).abs() < 2.0,
        "{c:?}"
    );
    assert!((c.offset_m[0] - truth.offset_m[0]).abs() < 0.006, "{c:?}");
    assert!((c.offset_m[1] - truth.offset_m[1]).abs() < 0.006, "{c:?}");
    assert!(est.worth_registering(), "gain {}", est.gain());
}

#[test]
fn registered_frames_are_left_as_they_are() {
    let k = depth_camera();
    let frames = unregistered_frames(&ColourCamera::same_as(&k), 4);
    let est = estimate_colour_camera(&frames, &k).unwrap();
    assert!(
        !est.worth_registering(),
        "gain {} for registered frames",
        est.gain()
    );
}

#[test]
fn registered_colour_is_what_the_depth_camera_would_have_seen() {
    let k = depth_camera();
    let colour = kinect_like();
    let (rgb, depth) = unregistered_frames(&colour, 1).remove(0);
    let (seen, _) = render(&ColourCamera::same_as(&k), [0.0; 3], 0);
    let registered = colour.register_to_depth(&rgb, &depth, &k).unwrap();
    let agree = |img: &RgbImage| {
        img.pixels()
            .zip(seen.pixels())
            .filter(|(a, b)| a[0].abs_diff(b[0]) <= 2)
            .count() as f64
            / seen.len() as f64
            * 3.0
    };
    // Edges and the strip the colour camera does not see differ; the rest agrees.
    let (registered, unregistered) = (agree(&registered), agree(&rgb));
    assert!(registered > 0.97, "registered: {registered}");
    assert!(
        1.0 - registered < (1.0 - unregistered) / 3.0,
        "registered {registered}, unregistered {unregistered}"
    );
}

#[test]
fn a_hole_in_depth_takes_its_nearest_reading_along_the_row() {
    let mut depth = DepthImage::new(7, 2);
    for (u, d) in [(1, 5000), (5, 10000)] {
        depth.put_pixel(u, 0, Luma([d]));
    }
    let mut k = depth_camera();
    (k.cx, k.cy) = (3.0, 0.5);
    let warp = Warp::new(&ColourCamera::same_as(&k), &k, 7, 2);
    let mut row = vec![-1.0; 7];
    warp.inverse_depth_along_row(&depth, 0, &mut row);
    assert_eq!(row, [1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5]);
    warp.inverse_depth_along_row(&depth, 1, &mut row);
    assert_eq!(row, [0.0; 7], "a row with no reading looks at infinity");
}
