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

use nalgebra::{Isometry3, Point2, Point3, UnitQuaternion, Vector3};

use super::{FrameData, Located, Seed, TrackState, Tracker};
use crate::localize::camera::{Camera, Pinhole};
use crate::localize::tracker::guided_match::KeypointGrid;

/// The motion model's rate is the last frame's; in a turn that speeds up,
/// slows down or reverses (fr1/rpy's rocking) the frame's own rate, from the
/// pose it was located at, differs by more than this (rad/s), and the frame is
/// compensated again by its own rate and located again from that pose. On
/// TUM fr1/rpy (strides 1-4, raw and JPEG) the mean ATE was 2.13 cm without
/// the second pass, 1.54 above 0.3 rad/s and 1.46 above 0.1 (0.05 and 0 no
/// better than 0.1); at 0.1 it runs on 97 of stride 1's 99 tracked frames:
/// the rocking changes the rate all the time.
pub(super) const RECOMPENSATE_RATE_CHANGE_RAD_S: f64 = 0.1;

/// A frame's keypoints as the sensor read them (undistorted, not yet turned
/// to the middle row), so that a second compensation starts from them rather
/// than compounding the first.
pub(super) struct SensorKeypoints {
    pub undistorted: Vec<Point2<f64>>,
    pub points: Vec<Option<Point3<f64>>>,
}

impl Tracker {
    /// A rolling-shutter camera's keypoints turned to its middle row's time
    /// at `rate` (rad/s, camera frame); a global shutter's (no sensor copies)
    /// are left as they are.
    pub(super) fn to_middle_row(&self, camera: &Camera, data: &mut FrameData, rate: Vector3<f64>) {
        let Some(sensor) = &data.sensor else {
            return;
        };
        data.undistorted.clone_from(&sensor.undistorted);
        data.points.clone_from(&sensor.points);
        camera_to_middle_row(
            camera,
            &data.features.keypoints,
            &mut data.undistorted,
            &mut data.points,
            rate,
        );
        data.grid = KeypointGrid::new(&data.undistorted, camera.width, camera.height);
    }

    /// Keyframe 0, made before the tracker had a rate, compensated by the
    /// first rate found from its frame, and the map points it made with it.
    pub(super) fn compensate_first_keyframe(&mut self, camera: &Camera, rate: Vector3<f64>) {
        let Some(kf) = self.keyframes.first_mut() else {
            return;
        };
        camera_to_middle_row(
            camera,
            &kf.features.keypoints,
            &mut kf.undistorted,
            &mut kf.points,
            rate,
        );
        for (id, point) in kf.point_ids.iter().zip(&kf.points) {
            let (Some(id), Some(point)) = (id, point) else {
                continue;
            };
            if let Some(p) = self.map.points.get_mut(*id).filter(|p| p.anchor == 0) {
                p.position = kf.pose * point;
            }
        }
    }

    /// The frame's own rate, from the pose `found` and the last frame's;
    /// `None` when lost or relocalized.
    pub(super) fn own_rate(
        &self,
        stamp: u64,
        last_world: Isometry3<f64>,
        found: &Option<(Located, usize, TrackState)>,
    ) -> Option<Vector3<f64>> {
        angular_rate(
            &self.own_motion(last_world, found)?,
            self.last_stamp_ns?,
            stamp,
        )
    }

    /// The motion from the last frame to the pose `found`; `None` when lost or
    /// relocalized (a relocalized pose is not a motion from the last frame).
    fn own_motion(
        &self,
        last_world: Isometry3<f64>,
        found: &Option<(Located, usize, TrackState)>,
    ) -> Option<Isometry3<f64>> {
        let (located, _, state) = found.as_ref()?;
        if self.was_lost || *state == TrackState::Relocalized {
            return None;
        }
        Some(last_world.inverse() * located.world_from_camera)
    }

    /// The frame located again when its own rate, from the pose `found`,
    /// differs from the motion model's by more than
    /// [`RECOMPENSATE_RATE_CHANGE_RAD_S`]: its keypoints compensated by that
    /// rate, the prediction the pose found. `None` (and `data` as it was)
    /// when there is nothing to redo or the second try fails.
    pub(super) fn recompensated(
        &self,
        camera: &Camera,
        stamp: u64,
        data: &mut FrameData,
        last_world: Isometry3<f64>,
        found: &Option<(Located, usize, TrackState)>,
    ) -> Option<(Located, usize, TrackState)> {
        data.sensor.as_ref()?;
        let motion = self.own_motion(last_world, found)?;
        let own = angular_rate(&motion, self.last_stamp_ns?, stamp)?;
        // No rate yet (the first frame after the first keyframe, or after
        // a relocalization): the frame went uncompensated, as at rest.
        let used = self.angular_rate.unwrap_or_else(Vector3::zeros);
        let change = (own - used).norm();
        if change <= RECOMPENSATE_RATE_CHANGE_RAD_S {
            return None;
        }
        self.to_middle_row(camera, data, own);
        let again = self.locate(camera, data, last_world, Some(motion));
        tracing::trace!(
            change,
            located = again.is_some(),
            "compensated again by the frame's own rate"
        );
        if again.is_none() {
            self.to_middle_row(camera, data, used);
        }
        again
    }
}

/// The longest gap between two stored poses a seed's rate is taken over: a
/// rocking camera's rate changes within a few frames (fr1/rpy's reverses in
/// about 0.3 s), so over a longer gap the mean is no rate at all.
pub const MAX_SEED_RATE_GAP_S: f64 = 0.15;

/// The angular velocity (rad/s, camera frame) of `motion` (previous camera
/// from current) between the two colour stamps; `None` when they are not in
/// order.
pub(super) fn angular_rate(
    motion: &Isometry3<f64>,
    from_ns: u64,
    to_ns: u64,
) -> Option<Vector3<f64>> {
    let dt = to_ns.checked_sub(from_ns)? as f64 * 1e-9;
    (dt > 0.0).then(|| motion.rotation.scaled_axis() / dt)
}

impl Seed {
    /// The camera's rate when the seed frame was taken, from the stored pose
    /// before it (at most [`MAX_SEED_RATE_GAP_S`] before).
    pub(super) fn rate(&self, stamp_ns: u64) -> Option<Vector3<f64>> {
        let previous = self.previous?;
        let gap_s = stamp_ns.checked_sub(previous.stamp_ns)? as f64 * 1e-9;
        if gap_s > MAX_SEED_RATE_GAP_S {
            return None;
        }
        let motion = previous.world_from_camera.inverse() * self.world_from_camera;
        angular_rate(&motion, previous.stamp_ns, stamp_ns)
    }
}

/// [`to_middle_row`] for `camera`'s readout and rows; `keypoints` are the
/// sensor's (distorted) pixels, whose rows the readout went by.
fn camera_to_middle_row(
    camera: &Camera,
    keypoints: &[Point2<f64>],
    undistorted: &mut [Point2<f64>],
    points: &mut [Option<Point3<f64>>],
    rate: Vector3<f64>,
) {
    to_middle_row(
        &Pinhole::of(camera),
        keypoints.iter().map(|k| k.y),
        undistorted,
        points,
        rate,
        camera.rolling_shutter_s,
        camera.height,
    );
}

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

    /// 200 points 1.5–2.5 m in front of the camera.
    fn scene() -> Vec<Point3<f64>> {
        (0..200)
            .map(|i| {
                let f = f64::from(i);
                Point3::new(
                    (f * 0.37).sin(),
                    (f * 0.71).cos() * 0.7,
                    1.5 + (f * 0.13).sin().abs(),
                )
            })
            .collect()
    }

    /// The largest distance (px) of `px` from where `scene` projects.
    fn largest_error(cam: &Pinhole, px: &[Point2<f64>], scene: &[Point3<f64>]) -> f64 {
        px.iter()
            .zip(scene)
            .filter_map(|(q, p)| Some((cam.project(p)? - q).norm()))
            .fold(0.0f64, f64::max)
    }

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
        let scene = scene();
        // fr1/rpy's fastest: ~75 °/s, about the x and y axes.
        let rate = Vector3::new(0.9, 0.9, 0.2);
        let readout = 0.025;
        let (rows, mut px, mut pts) = rolling_view(&cam, &scene, rate, readout);
        let error = |px: &[Point2<f64>]| largest_error(&cam, px, &scene);
        let skewed = error(&px);
        assert!(skewed > 5.0, "the skew is {skewed} px");
        let turn = |px: &mut [Point2<f64>], pts: &mut [Option<Point3<f64>>], rate, readout| {
            to_middle_row(&cam, rows.iter().copied(), px, pts, rate, readout, 480);
        };
        turn(&mut px, &mut pts, rate, readout);
        let left = error(&px);
        assert!(left < 0.05, "{left} px left of {skewed}");
        for (q, p) in pts.iter().zip(&scene) {
            assert!((q.expect("a point") - p).norm() < 1e-4);
        }
        // A camera at rest, or a global shutter, is left as it is.
        let before = px.clone();
        turn(&mut px, &mut pts, Vector3::zeros(), readout);
        turn(&mut px, &mut pts, rate, 0.0);
        let moved = px
            .iter()
            .zip(&before)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0f64, f64::max);
        assert!(moved < 1e-9, "moved {moved} px");
    }

    /// A resumed run's seed frame is compensated at the rate its stored
    /// trajectory had: from the pose before it, when that is near enough.
    #[test]
    fn a_seeds_rate_comes_from_the_stored_pose_before_it() {
        use crate::localize::trajectory::StampedPose;

        let start = 1_000_000_000u64;
        let frame_ns = 33_333_333u64;
        let before = Isometry3::new(Vector3::new(0.5, 0.1, 1.0), Vector3::new(0.2, -0.1, 0.3));
        // Turning at (0.3, -0.9, 0.1) rad/s in the camera frame for one frame.
        let rate = Vector3::new(0.3, -0.9, 0.1);
        let motion = Isometry3::new(
            Vector3::new(0.01, 0.0, 0.002),
            rate * (frame_ns as f64 * 1e-9),
        );
        let seed = |previous_ns: u64| Seed {
            world_from_camera: before * motion,
            previous: Some(StampedPose {
                stamp_ns: previous_ns,
                world_from_camera: before,
            }),
        };
        let found = seed(start).rate(start + frame_ns).expect("a rate");
        assert!((found - rate).norm() < 1e-9, "{found:?}");
        // Too long before, after it, or none: no rate, the seed left as it is.
        let far = (MAX_SEED_RATE_GAP_S * 1e9) as u64 + 1;
        assert!(seed(start).rate(start + far).is_none());
        assert!(seed(start + frame_ns).rate(start).is_none());
        assert!(seed(start).rate(start).is_none());
        let alone = Seed {
            previous: None,
            ..seed(start)
        };
        assert!(alone.rate(start + frame_ns).is_none());
    }

    /// A frame compensated by the motion model's rate, then again by its own:
    /// the second starts from the sensor's keypoints, so it ends where one
    /// compensation by the right rate would, not compounded with the first.
    #[test]
    fn a_second_compensation_starts_from_the_sensor_keypoints() {
        use std::sync::Arc;

        use semlink_proto::Intrinsics;
        use semlink_rgbd::DepthImage;

        use crate::localize::camera::UndistortGrid;
        use crate::localize::features::Features;
        use crate::localize::icp::Surface;
        use crate::localize::tracker::TrackerConfig;

        let camera = Camera::new(&Intrinsics::tum_freiburg1(), 640, 480).without_distortion();
        assert!(camera.rolling_shutter_s > 0.0);
        let cam = Pinhole::of(&camera);
        let scene = scene();
        let rate = Vector3::new(-0.6, 1.1, 0.1);
        let (_, px, pts) = rolling_view(&cam, &scene, rate, camera.rolling_shutter_s);
        let n = px.len();
        let frame = |sensor: Option<SensorKeypoints>| FrameData {
            features: Features {
                keypoints: px.clone(),
                levels: vec![0; n],
                bits: vec![[0; 32]; n],
            },
            sensor,
            undistorted: px.clone(),
            grid: KeypointGrid::new(&px, 640, 480),
            points: pts.clone(),
            surface: Arc::new(Surface::from_depth(
                &camera,
                &UndistortGrid::new(&camera),
                &DepthImage::new(640, 480),
                4.0,
            )),
            thumbnail: super::super::Thumbnail::made(Vec::new()),
        };
        let tracker = Tracker::new(TrackerConfig::default()).expect("a tracker");
        let mut data = frame(Some(SensorKeypoints {
            undistorted: px.clone(),
            points: pts.clone(),
        }));
        // The last frame's rate: the turn has since reversed about x.
        tracker.to_middle_row(&camera, &mut data, Vector3::new(0.6, 0.8, 0.1));
        let error = |data: &FrameData| largest_error(&cam, &data.undistorted, &scene);
        let first = error(&data);
        assert!(first > 2.0, "the wrong rate left {first} px");
        tracker.to_middle_row(&camera, &mut data, rate);
        let second = error(&data);
        assert!(second < 0.05, "{second} px left of {first}");
        for (q, p) in data.points.iter().zip(&scene) {
            assert!((q.expect("a point") - p).norm() < 1e-4);
        }
        // A global shutter's frame (no sensor copies) is left as it is.
        let mut global = frame(None);
        tracker.to_middle_row(&camera, &mut global, rate);
        assert_eq!(global.undistorted, px);
    }
}
