//! Point-to-plane terms of one depth image against another's surface, for
//! [`refine_pose_with_depth`](super::pose_refine::refine_pose_with_depth):
//! the feature terms and the depth in one solve, where refining a feature pose
//! by ICP afterwards lets the depth alone decide the translation. A loop's
//! pose measured that way then disagrees with the feature geometry tracking
//! goes on from (README, localization: the 7-Scenes steps over 5 cm).

use nalgebra::{Isometry3, Matrix6, Vector6};

use crate::localize::camera::Camera;
use crate::localize::icp::{
    pairings, Surface, ASSOCIATION_MIN_M, ASSOCIATION_SHRINK, ASSOCIATION_START_M,
};

/// The frame's surface (`moving`, its camera frame) against `reference`
/// (the world of the pose being refined, seen by `camera`), each pairing
/// weighted `1 / sigma_m²` against the features' pixel terms.
pub struct DepthTerm<'a> {
    pub camera: &'a Camera,
    pub reference: &'a Surface,
    pub moving: &'a Surface,
    pub sigma_m: f64,
}

impl DepthTerm<'_> {
    /// `(H, g)` of the pairings at `camera_from_world` for a left
    /// perturbation `(ω, ν)` of it, as `pose_refine` orders it; `solve` is how
    /// many solves came before (the association tightens with it).
    pub fn normal_equations(
        &self,
        camera_from_world: &Isometry3<f64>,
        solve: usize,
    ) -> (Matrix6<f64>, Vector6<f64>) {
        let max_distance = (ASSOCIATION_START_M * ASSOCIATION_SHRINK.powi(solve.min(16) as i32))
            .max(ASSOCIATION_MIN_M);
        let info = self.sigma_m.powi(-2);
        let world_from_camera = camera_from_world.inverse();
        let rotation = camera_from_world.rotation;
        let mut h = Matrix6::zeros();
        let mut g = Vector6::zeros();
        let pairs = pairings(
            self.camera,
            self.reference,
            self.moving,
            world_from_camera,
            max_distance,
        );
        for pair in pairs {
            let w = info * pair.weight;
            // q = (T⁻¹ exp(-ξ)) p: d e / d(ω, ν) = [m × p, -m], m the normal
            // in the camera's frame.
            let m = rotation * pair.normal;
            let mxp = m.cross(&pair.moving.coords);
            let j = Vector6::new(mxp.x, mxp.y, mxp.z, -m.x, -m.y, -m.z);
            h += w * j * j.transpose();
            g += w * j * pair.distance;
        }
        (h, g)
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;
    use semlink_proto::Intrinsics;

    use super::*;
    use crate::localize::camera::{Pinhole, UndistortGrid};
    use crate::localize::icp::tests::render;
    use crate::localize::tracker::pose_refine::refine_pose_with_depth;

    #[test]
    fn the_depth_terms_alone_recover_a_small_motion() {
        let cam = Camera::new(&Intrinsics::tum_freiburg1(), 640, 480);
        let grid = UndistortGrid::new(&cam);
        // The second view's pose in the first's frame (the world here).
        let second = Isometry3::new(
            Vector3::new(0.03, -0.02, 0.04),
            Vector3::new(0.02, -0.03, 0.01),
        );
        let surface = |pose| Surface::from_depth(&cam, &grid, &render(&cam, pose), 8.0);
        let (reference, moving) = (surface(&Isometry3::identity()), surface(&second));
        let term = DepthTerm {
            camera: &cam,
            reference: &reference,
            moving: &moving,
            sigma_m: 0.01,
        };
        let (camera_from_world, _) = refine_pose_with_depth(
            &Pinhole::of(&cam),
            Isometry3::identity(),
            &[],
            0,
            Some(&term),
        )
        .expect("converges");
        let err = camera_from_world * second;
        assert!(err.translation.vector.norm() < 2e-3, "{err}");
        assert!(err.rotation.angle() < 2e-3, "{err}");
    }
}
