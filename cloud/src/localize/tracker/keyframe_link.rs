//! The pose of one keyframe in another's frame measured from the two views
//! alone: PnP RANSAC on their descriptor matches, refined by motion-only BA
//! with the newer keyframe's depth (the tracker's own refinement). It does not
//! go through the map, so it holds where the map's two sides disagree.
//!
//! Loop closing measures a loop this way (the measurement tracking goes on
//! from: README, "Loops measured as tracking measures"), and links a keyframe
//! to the one made before it this way when the tracker hung it from another
//! (an old keyframe whose points it matched after a loop): the edge as tracked
//! then carries the jump the tracker made onto the old points, and the pose
//! graph would keep it.

use nalgebra::{Isometry3, Point3};

use super::depth_term::DepthTerm;
use super::estimate::{keyframe_matches, pnp_on_keyframe_matches, stereo_observation};
use super::pose_refine::{refine_pose_with_depth, PoseObservation};
use crate::localize::camera::{Camera, Pinhole};
use crate::localize::features::Features;
use crate::localize::icp::Surface;

/// One keyframe's view: its ORB features (as detected) and a 3D point (its
/// camera frame) per keypoint with depth.
pub struct View<'a> {
    pub features: &'a Features,
    pub points: &'a [Option<Point3<f64>>],
    pub surface: &'a Surface,
}

/// A relative pose measured from two views, with its PnP's support.
pub struct Measured {
    /// The pose of the newer view in the older's camera frame.
    pub newer_in_older: Isometry3<f64>,
    /// The same from PnP RANSAC alone, before the refinement.
    pub pnp_newer_in_older: Isometry3<f64>,
    /// PnP RANSAC's inliers, of `matched` descriptor matches with a 3D point.
    pub inliers: usize,
    pub matched: usize,
}

/// The pose of `newer` in `older`'s camera frame, with at least
/// `min_inliers` matches agreeing; `None` when the views share too little.
/// With `depth_sigma_m`, the refinement also fits `newer`'s surface to
/// `older`'s ([`DepthTerm`]), each point-to-plane pairing weighted as a pixel
/// residual of that many metres.
pub fn measured_relative(
    camera: &Camera,
    older: &View,
    newer: &View,
    min_inliers: usize,
    depth_sigma_m: Option<f64>,
) -> Option<Measured> {
    // One set of matches for both RANSAC and the refinement.
    let matches = keyframe_matches(newer.features, older.features);
    let (newer_from_older, inliers, matched) = pnp_on_keyframe_matches(
        camera,
        older.points,
        &newer.features.keypoints,
        &matches,
        min_inliers,
    )?;
    let cam = Pinhole::of(camera);
    let observations: Vec<PoseObservation> = matches
        .iter()
        .filter_map(|&(q, t)| {
            Some(stereo_observation(
                &cam,
                older.points.get(t).copied().flatten()?,
                camera.undistort_pixel(newer.features.keypoints.get(q)?),
                newer.points.get(q).copied().flatten(),
                newer.features.levels.get(q).copied().unwrap_or(0),
            ))
        })
        .collect();
    let depth = depth_sigma_m.map(|sigma_m| DepthTerm {
        camera,
        reference: older.surface,
        moving: newer.surface,
        sigma_m,
    });
    let refined = refine_pose_with_depth(
        &cam,
        newer_from_older,
        &observations,
        min_inliers,
        depth.as_ref(),
    )
    .map_or(newer_from_older, |(pose, _)| pose);
    Some(Measured {
        newer_in_older: refined.inverse(),
        pnp_newer_in_older: newer_from_older.inverse(),
        inliers,
        matched,
    })
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::localize::descriptor_match::Descriptor;
    use rand::{Rng, SeedableRng};
    use semlink_proto::Intrinsics;

    pub(in crate::localize::tracker) struct TwoViews {
        pub camera: Camera,
        pub features: [Features; 2],
        pub points: [Vec<Option<Point3<f64>>>; 2],
        pub newer_in_older: Isometry3<f64>,
    }

    /// Two views of `n` random points 1.5–3 m away, 6 cm and ~3 degrees
    /// apart, both with depth; the second's descriptors are the first's when
    /// `same_place`, fresh ones (another place) when not.
    pub(in crate::localize::tracker) fn two_views(n: usize, same_place: bool) -> TwoViews {
        let camera = Camera::new(&Intrinsics::tum_freiburg1(), 640, 480).without_distortion();
        let cam = Pinhole::of(&camera);
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let newer_in_older = Isometry3::new(
            nalgebra::Vector3::new(0.05, -0.02, 0.03),
            nalgebra::Vector3::new(0.01, 0.05, -0.02),
        );
        let newer_from_older = newer_in_older.inverse();
        let (mut px, mut pts) = ([Vec::new(), Vec::new()], [Vec::new(), Vec::new()]);
        let mut bits = [Vec::new(), Vec::new()];
        while pts[0].len() < n {
            let p = Point3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.7..0.7),
                rng.random_range(1.5..3.0),
            );
            let q = newer_from_older * p;
            let (Some(a), Some(b)) = (cam.project(&p), cam.project(&q)) else {
                continue;
            };
            let d = rng.random::<Descriptor>();
            px[0].push(a);
            px[1].push(b);
            pts[0].push(Some(p));
            pts[1].push(Some(q));
            bits[0].push(d);
            bits[1].push(if same_place { d } else { rng.random() });
        }
        let [px0, px1] = px;
        let [b0, b1] = bits;
        let features = |keypoints: Vec<_>, bits| Features {
            levels: vec![0; n],
            keypoints,
            bits,
        };
        TwoViews {
            camera,
            features: [features(px0, b0), features(px1, b1)],
            points: pts,
            newer_in_older,
        }
    }

    impl TwoViews {
        fn measured(&self, min_inliers: usize) -> Option<Isometry3<f64>> {
            let no_depth = Surface {
                cols: 0,
                rows: 0,
                points: Vec::new(),
                normals: Vec::new(),
            };
            let view = |i: usize| View {
                features: &self.features[i],
                points: &self.points[i],
                surface: &no_depth,
            };
            measured_relative(&self.camera, &view(0), &view(1), min_inliers, None)
                .map(|m| m.newer_in_older)
        }
    }

    #[test]
    fn two_views_of_one_place_give_their_relative_pose() {
        let views = two_views(120, true);
        let pose = views.measured(60).expect("a pose");
        let d = views.newer_in_older.inverse() * pose;
        assert!(d.translation.vector.norm() < 1e-3, "{d}");
        assert!(d.rotation.angle() < 1e-3, "{d}");
    }

    #[test]
    fn views_of_two_places_give_no_pose() {
        assert!(two_views(120, false).measured(60).is_none());
    }
}
