//! The tracker's settings, with the defaults measured on the dumps the README's
//! localization table names.

/// How a loop's relative pose is refined after PnP RANSAC on the two
/// keyframes' matches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LoopMeasure {
    /// ICP on the depth alone (the tracker before 2026-12-25)
    PnpThenIcp,
    /// Motion-only BA, the tracker's own refinement (stereo terms from the
    /// newer keyframe's depth)
    Features,
    /// Motion-only BA and point-to-plane terms of the two depth images in
    /// one solve
    FeaturesAndDepth,
}

#[derive(Debug, Clone)]
pub struct TrackerConfig {
    pub orb_features: i32,
    /// PnP inliers needed to accept a pose.
    pub min_inliers: usize,
    /// New keyframe when inliers fall below this share of the keyframe's.
    pub keyframe_inlier_ratio: f64,
    pub keyframe_max_translation_m: f64,
    pub keyframe_max_rotation_deg: f64,
    /// Loop candidates must be at least this many keyframes older.
    pub loop_min_gap: usize,
    pub loop_min_inliers: usize,
    /// PnP inliers over descriptor matches a loop candidate needs.
    pub loop_min_inlier_ratio: f64,
    /// Thumbnail similarity below which a candidate is not verified; at 0 only
    /// anti-correlated thumbnails are skipped: the thumbnail ranks the
    /// candidates and the geometric checks (inliers, their ratio, a confirming
    /// keyframe, a plausible correction) decide.
    pub loop_min_similarity: f32,
    /// A loop must be seen again by one of the next keyframes, near the same
    /// old keyframe, before it is accepted...
    pub loop_consistency: bool,
    /// ...unless its PnP has this many inliers (a revisit at the end of a
    /// recording has no next keyframes to confirm it).
    pub loop_confident_inliers: usize,
    /// Largest loop correction accepted, as a share of the path travelled
    /// between the two keyframes (plus `loop_max_correction_m`).
    pub loop_max_correction_ratio: f64,
    pub loop_max_correction_m: f64,
    pub loop_max_correction_deg: f64,
    /// How a verified loop candidate's relative pose is measured.
    pub loop_measure: LoopMeasure,
    /// A new keyframe sharing at least this many map points with an older one
    /// (besides the one it was tracked against) gets a pose-graph edge to it
    /// too, ORB-SLAM's essential graph: a loop's correction then bends the
    /// graph where the keyframes share little, not evenly along the path.
    /// 0: odometry and loop edges only.
    pub covisibility_edge_min_shared: usize,
    /// Window half-size for matching by projection with the motion model, pixels.
    pub search_radius_px: f64,
    /// Local bundle adjustment after each keyframe (on its own thread). Off
    /// by default: it halves ATE on the simulated sequences but is still
    /// slightly worse on fr1/rpy and 7-Scenes (README, localization).
    pub local_ba: bool,
    /// Track against the local map first (motion model, matching by
    /// projection), PnP against the reference keyframe as the fallback
    /// (ORB-SLAM's order). Off: the other way round, for comparison.
    pub local_map_first: bool,
    pub max_depth_m: f64,
    /// Refine the local map's PnP pose by motion-only BA (stereo terms from
    /// the frame's depth, level weights, Huber, outlier rounds: ORB-SLAM's
    /// `PoseOptimization`); off: OpenCV's PnP refinement on its inliers.
    pub motion_only_ba: bool,
    pub loop_closure: bool,
    /// Also refine PnP poses by ICP on the depth images. Off by default:
    /// on fr1/rpy's fast rotations (up to 4 deg per frame, motion-blurred
    /// depth) it made ATE worse (4.3 cm against 2.6 cm). ICP alone still
    /// tracks the frames where colour gives too few matches.
    pub icp_refine: bool,
    /// The colour camera's row readout time, seconds, instead of the one its
    /// intrinsics declare (`Some(0.0)`: track it as a global shutter).
    pub rolling_shutter_s: Option<f64>,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            orb_features: 1000,
            min_inliers: 25,
            keyframe_inlier_ratio: 0.5,
            keyframe_max_translation_m: 0.10,
            keyframe_max_rotation_deg: 10.0,
            loop_min_gap: 15,
            loop_min_inliers: 60,
            loop_min_inlier_ratio: 0.4,
            // At 0.6 (7-Scenes' one closed revisit, frames 133/477) two of its
            // three revisits went unverified: their keyframes scored 0.44-0.59
            // with PnP at 57-66 % inliers (README, "Loop candidates").
            loop_min_similarity: 0.0,
            loop_consistency: true,
            loop_confident_inliers: 100,
            loop_max_correction_ratio: 0.5,
            loop_max_correction_m: 0.1,
            loop_max_correction_deg: 15.0,
            loop_measure: LoopMeasure::Features,
            covisibility_edge_min_shared: 100,
            search_radius_px: 15.0,
            local_ba: false,
            local_map_first: true,
            max_depth_m: 6.0,
            motion_only_ba: true,
            loop_closure: true,
            icp_refine: false,
            rolling_shutter_s: None,
        }
    }
}
