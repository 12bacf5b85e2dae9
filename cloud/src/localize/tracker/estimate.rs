//! Where the frame is: the local map matched by projection around the motion
//! model's prediction first; when that fails (the motion changed), PnP on
//! descriptor matches against the reference keyframe (first with
//! `--keyframe-first`); depth alone (ICP) when colour fails; relocalization
//! when everything fails.

use nalgebra::{Isometry3, Point2, Point3};

use super::guided_match::{match_by_projection, widened_if_missed, FrameKeypoints};
use super::pose_refine::{refine_from_prediction, PoseObservation};
use super::{FrameData, Keyframe, Located, TrackState, Tracker};
use crate::localize::camera::{Camera, Pinhole, VIRTUAL_BASELINE_M};
use crate::localize::descriptor_match::match_ratio;
use crate::localize::features::{pnp_ransac, Features, PnpResult};
use crate::localize::icp::{self, Surface};

/// How far the pose found in the local map may be from the motion model's
/// prediction `(m, deg)`: beyond it, a wrong basin RANSAC happened to support.
const MOTION_MODEL_JUMP: (f64, f64) = (0.10, 10.0);
/// Depth-only tracking against the last frame (not the keyframe) needs the
/// surfaces to fix every direction of the pose at least this well
/// ([`icp::IcpResult::min_information`]). Measured on `semlink-sim` (900-frame
/// shaken sequences, seeds 3 and 5, which got lost for good without the last
/// frame: 335 and 128 frames; seed 6, facing bare walls, where without a floor
/// frame-to-frame ICP slid 1.5 m): at 0.003 seed 6 101 cm ATE, at 0.005 7.5 cm
/// and none of seeds 3 and 5 lost, at 0.008 seed 5 lost 128 again.
const LAST_FRAME_MIN_INFORMATION: f64 = 0.005;
/// Farther keypoints count as mono in motion-only BA: their depth is too noisy
/// for a stereo term (ORB-SLAM's `ThDepth`, 40 virtual baselines, 3.2 m).
const STEREO_MAX_DEPTH_M: f64 = 40.0 * VIRTUAL_BASELINE_M;

impl Tracker {
    /// The frame's pose, its map-point matches, inliers and how it was found.
    /// `motion` is the camera's motion over the frame (previous camera from
    /// current) the prediction assumes: the motion model's, or `None` (a wider
    /// window around the last pose).
    pub(super) fn locate(
        &self,
        camera: &Camera,
        data: &FrameData,
        last_world: Isometry3<f64>,
        motion: Option<Isometry3<f64>>,
    ) -> Option<(Located, usize, TrackState)> {
        if self.was_lost {
            // Tracking from where the camera was before it got lost accepted
            // poses half a metre off on the shaken sim sequences.
            return self.relocalized(camera, data);
        }
        // Every local-map pass of this frame matches the same points: the map
        // does not change while the frame is located.
        let local = self.local_map_points();
        let radius = self.cfg.search_radius_px;
        // Without a velocity (just started or relocalized) the window is wider.
        let (predicted, window) = match motion {
            Some(v) => (last_world * v, radius),
            None => (last_world, 2.0 * radius),
        };
        let pose_only = |world_from_camera| Located {
            world_from_camera,
            matches: Vec::new(),
        };
        let by_local_map = || {
            self.track_local_map(camera, data, &local, predicted, window, true)
                .map(|l| {
                    let n = l.matches.len();
                    (l, n, TrackState::Tracked)
                })
        };
        if self.cfg.local_map_first {
            if let Some(t) = by_local_map() {
                return Some(t);
            }
        }
        // A pose found another way is then refined in the local map from
        // there (ORB-SLAM tracks the local map after every first estimate):
        // the frame's matches to map points are what a keyframe made from it
        // shares with the others, without which local BA cannot place it.
        let in_local_map = |world: Isometry3<f64>, inliers: usize, state: TrackState| match self
            .track_local_map(camera, data, &local, world, radius, false)
        {
            Some(l) => {
                let n = l.matches.len();
                (l, n, state)
            }
            None => (pose_only(world), inliers, state),
        };
        let reference = &self.keyframes[self.reference];
        if let Some((relative, inliers)) = self.pnp_pose(camera, reference, data) {
            let world = reference.pose * relative;
            return Some(in_local_map(world, inliers, TrackState::Tracked));
        }
        if !self.cfg.local_map_first {
            if let Some(t) = by_local_map() {
                tracing::trace!(
                    inliers = t.1,
                    "keyframe PnP failed: tracked in the local map"
                );
                return Some(t);
            }
        }
        let initial = reference.pose.inverse() * predicted;
        if let Some((relative, inliers)) =
            self.depth_only(camera, &reference.surface, data, initial, 0.0)
        {
            let world = reference.pose * relative;
            return Some(in_local_map(world, inliers, TrackState::TrackedDepthOnly));
        }
        // A fast turn leaves too little of the keyframe's view in the frame;
        // the last frame's is nearer, but chaining frame to frame drifts where
        // the surfaces leave a direction free, so only well-posed ones count.
        if let Some(last) = &self.last_surface {
            let initial = last_world.inverse() * predicted;
            if let Some((last_from_camera, inliers)) =
                self.depth_only(camera, last, data, initial, LAST_FRAME_MIN_INFORMATION)
            {
                let world = last_world * last_from_camera;
                return Some(in_local_map(world, inliers, TrackState::TrackedDepthOnly));
            }
        }
        self.relocalized(camera, data)
    }

    fn relocalized(
        &self,
        camera: &Camera,
        data: &FrameData,
    ) -> Option<(Located, usize, TrackState)> {
        let (kf, relative, inliers) = self.relocalize(camera, data)?;
        let located = Located {
            world_from_camera: self.keyframes[kf].pose * relative,
            matches: Vec::new(),
        };
        Some((located, inliers, TrackState::Relocalized))
    }

    /// Matches the local map's points by projection around `predicted`, then
    /// motion-only BA from the prediction (ORB-SLAM's TrackWithMotionModel). A
    /// window lets wrong matches through: when under half of the matches agree
    /// with that pose, another consensus could be larger, and PnP RANSAC on the
    /// matches gives the starting pose instead. With `widen`, a prediction the
    /// motion outran is matched in a wider window
    /// ([`widened_if_missed`]), and the pose found there is matched
    /// again in the usual one.
    fn track_local_map(
        &self,
        camera: &Camera,
        data: &FrameData,
        ids: &[usize],
        predicted: Isometry3<f64>,
        radius: f64,
        widen: bool,
    ) -> Option<Located> {
        let cam = Pinhole::of(camera);
        let frame = FrameKeypoints {
            undistorted: &data.undistorted,
            bits: &data.features.bits,
            levels: &data.features.levels,
            grid: &data.grid,
            width: camera.width,
            height: camera.height,
        };
        let started = std::time::Instant::now();
        let predicted_from_world = predicted.inverse();
        let match_in = |r| {
            match_by_projection(
                &cam,
                &predicted_from_world,
                &self.map.points,
                ids,
                &frame,
                r,
            )
        };
        let (found, widened) = if widen {
            widened_if_missed(radius, match_in)
        } else {
            (match_in(radius), false)
        };
        tracing::trace!(
            points = ids.len(),
            radius,
            matches = found.len(),
            ms = started.elapsed().as_secs_f64() * 1e3,
            "matched by projection"
        );
        if found.len() < self.cfg.min_inliers {
            return None;
        }
        let (world, matches) = if self.cfg.motion_only_ba {
            let observations: Vec<PoseObservation> = found
                .iter()
                .map(|&(id, k)| {
                    stereo_observation(
                        &cam,
                        self.map.points[id].position,
                        data.undistorted[k],
                        data.points[k],
                        data.features.levels[k],
                    )
                })
                .collect();
            let (camera_from_world, inlier) = refine_from_prediction(
                &cam,
                predicted_from_world,
                &observations,
                self.cfg.min_inliers,
                || Some(self.pnp_on_matches(camera, data, &found)?.cur_from_ref),
            )?;
            let matches = found
                .iter()
                .zip(&inlier)
                .filter(|(_, &i)| i)
                .map(|(m, _)| *m)
                .collect();
            (camera_from_world.inverse(), matches)
        } else {
            let ransac = self.pnp_on_matches(camera, data, &found)?;
            let matches: Vec<(usize, usize)> =
                ransac.inlier_indices.iter().map(|&i| found[i]).collect();
            (ransac.cur_from_ref.inverse(), matches)
        };
        let jump = predicted_from_world * world;
        let plausible = jump.translation.vector.norm() < MOTION_MODEL_JUMP.0
            && jump.rotation.angle().to_degrees() < MOTION_MODEL_JUMP.1;
        tracing::trace!(
            inliers = matches.len(),
            jump_m = jump.translation.vector.norm(),
            jump_deg = jump.rotation.angle().to_degrees(),
            ms = started.elapsed().as_secs_f64() * 1e3,
            "local map"
        );
        let located = (plausible && matches.len() >= self.cfg.min_inliers).then_some(Located {
            world_from_camera: world,
            matches,
        })?;
        if !widened {
            return Some(located);
        }
        // The wide window's matches were taken around a prediction that was
        // off, and its ratio test lost the ambiguous ones: matched again in
        // the usual window around the pose found.
        Some(
            self.track_local_map(camera, data, ids, world, radius, false)
                .unwrap_or(located),
        )
    }

    /// The ids of the points the reference keyframe's local keyframes see.
    fn local_map_points(&self) -> Vec<usize> {
        let refs: Vec<&[Option<usize>]> = self
            .keyframes
            .iter()
            .map(|k| k.point_ids.as_slice())
            .collect();
        let local = self
            .map
            .local_keyframes(&refs, self.reference, &self.loop_links);
        self.map.seen_by(&refs, &local)
    }

    /// PnP RANSAC on `(map point, keypoint)` matches, in undistorted pixels
    /// (the projection of each RANSAC round is then a pinhole's).
    fn pnp_on_matches(
        &self,
        camera: &Camera,
        data: &FrameData,
        found: &[(usize, usize)],
    ) -> Option<PnpResult> {
        let object: Vec<Point3<f64>> = found
            .iter()
            .map(|&(id, _)| self.map.points[id].position)
            .collect();
        let image: Vec<Point2<f64>> = found.iter().map(|&(_, k)| data.undistorted[k]).collect();
        let started = std::time::Instant::now();
        let r = pnp_ransac(&camera.without_distortion(), &object, &image).ok()?;
        tracing::trace!(
            matches = found.len(),
            inliers = r.as_ref().map_or(0, |r| r.inliers),
            ms = started.elapsed().as_secs_f64() * 1e3,
            "PnP RANSAC on the local map's matches"
        );
        r
    }

    /// PnP on ORB matches against keyframe `key`, optionally refined by ICP:
    /// `(keyframe from camera, inliers)`.
    fn pnp_pose(
        &self,
        camera: &Camera,
        key: &Keyframe,
        data: &FrameData,
    ) -> Option<(Isometry3<f64>, usize)> {
        // A camera on a robot does not jump: a PnP pose far from the
        // keyframe is a wrong model that RANSAC happened to support.
        let plausible = |p: &Isometry3<f64>| {
            p.translation.vector.norm() < 0.5 && p.rotation.angle().to_degrees() < 45.0
        };
        let (cur_from_ref, inliers) = self
            .pnp_against(camera, key, data, self.cfg.min_inliers)
            .filter(|(p, _)| plausible(p))?;
        let initial = cur_from_ref.inverse();
        if !self.cfg.icp_refine {
            return Some((initial, inliers));
        }
        let refined = icp::align(camera, &key.surface, &data.surface, initial, 8)
            .filter(|r| {
                let d = r.pose.inverse() * initial;
                r.rmse_m < 0.03
                    && d.translation.vector.norm() < 0.05
                    && d.rotation.angle().to_degrees() < 5.0
            })
            .map_or(initial, |r| r.pose);
        Some((refined, inliers))
    }

    /// ICP alone from `initial` (reference from camera: the motion model's
    /// prediction), when colour gives too little: `(reference from camera,
    /// inliers)` if a third of the frame's surface fits the reference's and
    /// every direction of the pose has `min_information`.
    fn depth_only(
        &self,
        camera: &Camera,
        reference: &Surface,
        data: &FrameData,
        initial: Isometry3<f64>,
        min_information: f64,
    ) -> Option<(Isometry3<f64>, usize)> {
        let r = icp::align(camera, reference, &data.surface, initial, 15)?;
        if r.min_information < min_information {
            return None;
        }
        let enough = r.inliers * 3 >= data.surface.points.iter().filter(|p| p.is_some()).count();
        (enough && r.rmse_m < 0.015).then_some((r.pose, r.inliers))
    }

    /// [`pnp_verify`] of the frame against keyframe `key`: `(current from
    /// keyframe, inliers)` with at least `min_inliers`.
    pub(super) fn pnp_against(
        &self,
        camera: &Camera,
        key: &Keyframe,
        data: &FrameData,
        min_inliers: usize,
    ) -> Option<(Isometry3<f64>, usize)> {
        pnp_verify(
            &camera.without_distortion(),
            &key.features,
            &key.points,
            &data.features,
            &data.undistorted,
            min_inliers,
        )
        .map(|(pose, inliers, _)| (pose, inliers))
    }
}

/// A match of `point` at the undistorted pixel `px`, a stereo one where
/// the keypoint's own 3D point (`depth`) is near enough, mono where not.
pub(super) fn stereo_observation(
    cam: &Pinhole,
    point: Point3<f64>,
    px: Point2<f64>,
    depth: Option<Point3<f64>>,
    level: u8,
) -> PoseObservation {
    PoseObservation {
        point,
        u: px.x,
        v: px.y,
        right: depth
            .filter(|p| p.z < STEREO_MAX_DEPTH_M)
            .map(|p| cam.right(px.x, p.z)),
        level,
    }
}

/// PnP of a frame's keypoints against a keyframe's 3D points:
/// `(current from keyframe, inliers, descriptor matches with a 3D point)`,
/// with at least `min_inliers` inliers. `pixels` are the frame's keypoints as
/// `camera` sees them (undistorted with [`Camera::without_distortion`]:
/// RANSAC's rounds project faster).
pub(super) fn pnp_verify(
    camera: &Camera,
    key_features: &Features,
    key_points: &[Option<Point3<f64>>],
    features: &Features,
    pixels: &[Point2<f64>],
    min_inliers: usize,
) -> Option<(Isometry3<f64>, usize, usize)> {
    let matches = keyframe_matches(features, key_features);
    pnp_on_keyframe_matches(camera, key_points, pixels, &matches, min_inliers)
}

/// Lowe's ratio of a frame's descriptor matches against a keyframe's.
const KEYFRAME_MATCH_RATIO: f32 = 0.8;

/// `(frame keypoint, keyframe keypoint)` descriptor matches.
pub(super) fn keyframe_matches(
    features: &Features,
    key_features: &Features,
) -> Vec<(usize, usize)> {
    let started = std::time::Instant::now();
    let matches = match_ratio(&features.bits, &key_features.bits, KEYFRAME_MATCH_RATIO);
    tracing::trace!(
        matches = matches.len(),
        ms = started.elapsed().as_secs_f64() * 1e3,
        "descriptor matches against a keyframe"
    );
    matches
}

/// [`pnp_verify`] on matches already made ([`keyframe_matches`]).
pub(super) fn pnp_on_keyframe_matches(
    camera: &Camera,
    key_points: &[Option<Point3<f64>>],
    pixels: &[Point2<f64>],
    matches: &[(usize, usize)],
    min_inliers: usize,
) -> Option<(Isometry3<f64>, usize, usize)> {
    let mut object = Vec::with_capacity(matches.len());
    let mut image: Vec<Point2<f64>> = Vec::with_capacity(matches.len());
    for &(q, t) in matches {
        if let (Some(p), Some(&px)) = (key_points.get(t).copied().flatten(), pixels.get(q)) {
            object.push(p);
            image.push(px);
        }
    }
    // Measured on fr1/rpy without loop closure: 9.0 cm ATE with the last
    // motion as PnP prior, 5.2 cm without.
    // Fewer matches than the inliers asked for cannot pass: RANSAC (~10 ms at
    // its 200 rounds) is not run for them. Relocalization tries five
    // keyframes a lost frame, most of them with a few dozen matches.
    if object.len() < min_inliers {
        return None;
    }
    let started = std::time::Instant::now();
    let r = pnp_ransac(camera, &object, &image).ok()?;
    tracing::trace!(
        matches = object.len(),
        inliers = r.as_ref().map_or(0, |r| r.inliers),
        ms = started.elapsed().as_secs_f64() * 1e3,
        "PnP RANSAC against a keyframe"
    );
    let r = r.filter(|r| r.inliers >= min_inliers)?;
    Some((r.cur_from_ref, r.inliers, object.len()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::localize::descriptor_match::Descriptor;
    use rand::{Rng, SeedableRng};
    use semlink_proto::Intrinsics;

    fn camera() -> Camera {
        Camera::new(&Intrinsics::tum_freiburg1(), 640, 480).without_distortion()
    }

    /// A keyframe's `n` points 1.5–3 m in front, seen again from a camera
    /// 4 cm and ~2 degrees away, with the same (random) descriptors.
    fn keyframe_and_frame(
        n: usize,
    ) -> (Features, Vec<Option<Point3<f64>>>, Features, Isometry3<f64>) {
        let cam = Pinhole::of(&camera());
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let cur_from_key = Isometry3::new(
            nalgebra::Vector3::new(0.04, -0.01, 0.0),
            nalgebra::Vector3::new(0.0, 0.035, 0.01),
        );
        let (mut key, mut frame) = (Vec::new(), Vec::new());
        let (mut points, mut bits) = (Vec::new(), Vec::new());
        while points.len() < n {
            let p = Point3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.7..0.7),
                rng.random_range(1.5..3.0),
            );
            let (Some(a), Some(b)) = (cam.project(&p), cam.project(&(cur_from_key * p))) else {
                continue;
            };
            key.push(a);
            frame.push(b);
            points.push(Some(p));
            bits.push(rng.random::<Descriptor>());
        }
        let features = |keypoints: Vec<Point2<f64>>| Features {
            levels: vec![0; keypoints.len()],
            keypoints,
            bits: bits.clone(),
        };
        (features(key), points, features(frame), cur_from_key)
    }

    #[test]
    fn pnp_against_a_keyframe_needs_its_inliers_and_finds_the_pose() {
        let (key, points, frame, truth) = keyframe_and_frame(40);
        let cam = camera();
        let (pose, inliers, matched) =
            pnp_verify(&cam, &key, &points, &frame, &frame.keypoints, 25).expect("a pose");
        assert_eq!(matched, 40);
        assert!(inliers >= 38, "{inliers} inliers");
        let d = truth.inverse() * pose;
        assert!(d.translation.vector.norm() < 1e-3, "{d}");
        // More inliers asked for than there are matches: no pose.
        assert!(pnp_verify(&cam, &key, &points, &frame, &frame.keypoints, 41).is_none());
    }
}
