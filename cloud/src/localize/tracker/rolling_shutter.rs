//! Rolling-shutter compensation: a rolling-shutter camera (Kinect v1's and
//! most USB cameras' colour sensors) exposes its rows one after another, so
//! in a fast turn each row sees the scene from another orientation. A pose
//! solved as if every row were seen at once trades the skew for a wrong
//! translation: on fr1/rpy (up to ~75 °/s) the frames of the fastest turns were
//! placed 5–8 cm off while the camera moved under 1 cm.
//!
//! Each keypoint's bearing (and its depth point) is turned into the camera
//! at the middle row's time, by the rotation the motion model says the camera
//! makes between the two: the motion model's angular rate times the row's
//! time offset. Only the rotation: at these rates the translation in half a
//! readout is under a millimetre. Written by hand: a rotation per keypoint, on
//! what the tracker already has.

use nalgebra::{Point2, Point3, UnitQuaternion, Vector3};

use crate::localize::camera::Pinhole;

/// Turns the keypoints (undistorted pixels, with the distorted pixel rows the
/// sensor read them at) and their 3D points into the camera at the middle row's
/// time. `rate` is the camera's angular velocity (rad/s, in the camera frame,
/// as the rotation vector of previous-from-current over the frame interval);
/// `readout_s` the time from the first row to the last of `height` rows.
pub fn to_middle_row(
    cam: &Pinhole,
    rows: impl Iterator<Item = f64>,
    undistorted: &mut [Point2<f64>],
    points: &mut [Option<Point3<f64>>],
    rate: Vector3<f64>,
    readout_s: f64,
    height: u32,
) {
    let h = f64::from(height.max(1));
    for ((row, px), point) in rows.zip(undistorted.iter_mut()).zip(points.iter_mut()) {
        // The camera at this row's time is the middle row's camera moved on by
        // `dt` of the same motion: middle-from-row is that rotation.
        let dt = (row - h / 2.0) / h * readout_s;
        let turn = UnitQuaternion::from_scaled_axis(rate * dt);
        let bearing = Vector3::new((px.x - cam.cx) / cam.fx, (px.y - cam.cy) / cam.fy, 1.0);
        let b = turn * bearing;
        if b.z > 1e-6 {
            *px = Point2::new(cam.fx * b.x / b.z + cam.cx, cam.fy * b.y / b.z + cam.cy);
        }
        if let Some(p) = point {
            *p = turn * *p;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each seen point's sensor row, pixel and 3D point.
    type View = (Vec<f64>, Vec<Point2<f64>>, Vec<Option<Point3<f64>>>);

    /// Points seen by a rolling-shutter camera turning at `rate` (rad/s): each
    /// row's camera is the middle row's turned on by that row's time.
    fn rolling_view(
        cam: &Pinhole,
        scene: &[Point3<f64>],
        rate: Vector3<f64>,
        readout_s: f64,
    ) -> View {
        let (mut rows, mut px, mut pts) = (Vec::new(), Vec::new(), Vec::new());
        for p in scene {
            // The row a point lands on depends on the row's own pose: a few
            // fixed-point rounds find it.
            let mut row = 240.0;
            let mut seen = *p;
            for _ in 0..20 {
                let dt = (row - 240.0) / 480.0 * readout_s;
                let middle_from_row = UnitQuaternion::from_scaled_axis(rate * dt);
                seen = middle_from_row.inverse() * p;
                row = cam.project(&seen).map_or(row, |q| q.y);
            }
            let Some(q) = cam.project(&seen) else {
                continue;
            };
            rows.push(q.y);
            px.push(q);
            pts.push(Some(seen));
        }
        (rows, px, pts)
    }

    #[test]
    fn a_turning_rolling_shutter_view_is_turned_back_to_the_middle_row() {
        let cam = Pinhole::test_vga();
        let scene: Vec<Point3<f64>> = (0..200)
            .map(|i| {
                let f = f64::from(i);
                Point3::new(
                    (f * 0.37).sin(),
                    (f * 0.71).cos() * 0.7,
                    1.5 + (f * 0.13).sin().abs(),
                )
            })
            .collect();
        // fr1/rpy's fastest: ~75 °/s, about the x and y axes.
        let rate = Vector3::new(0.9, 0.9, 0.2);
        let readout = 0.025;
        let (rows, mut px, mut pts) = rolling_view(&cam, &scene, rate, readout);
        let error = |px: &[Point2<f64>]| {
            px.iter()
                .zip(&scene)
                .filter_map(|(q, p)| Some((cam.project(p)? - q).norm()))
                .fold(0.0f64, f64::max)
        };
        let skewed = error(&px);
        assert!(skewed > 5.0, "the skew is {skewed} px");
        to_middle_row(
            &cam,
            rows.iter().copied(),
            &mut px,
            &mut pts,
            rate,
            readout,
            480,
        );
        let left = error(&px);
        assert!(left < 0.05, "{left} px left of {skewed}");
        for (q, p) in pts.iter().zip(&scene) {
            assert!((q.expect("a point") - p).norm() < 1e-4);
        }
        // A camera at rest, or a global shutter, is left as it is.
        let before = px.clone();
        to_middle_row(
            &cam,
            rows.iter().copied(),
            &mut px,
            &mut pts,
            Vector3::zeros(),
            readout,
            480,
        );
        to_middle_row(
            &cam,
            rows.iter().copied(),
            &mut px,
            &mut pts,
            rate,
            0.0,
            480,
        );
        let moved = px
            .iter()
            .zip(&before)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0f64, f64::max);
        assert!(moved < 1e-9, "moved {moved} px");
    }
}
