//! Frame-to-keyframe RGB-D tracking with relocalization and loop closure
//! (ORB-SLAM's tracking and loop-closing roles, without its map):
//!
//! 1. ORB features of the frame, matched to the reference keyframe's, whose
//!    keypoints carry 3D points from its (bit-exact) depth;
//! 2. PnP RANSAC for the pose, then point-to-plane ICP on the depth images to
//!    refine it; when colour fails (soft decoded frames, no texture) ICP alone
//!    from the last motion;
//! 3. a new keyframe when the view has moved on, with an odometry edge;
//! 4. lost → relocalization against every keyframe, ranked by a global
//!    thumbnail descriptor; the frame is reported lost if none verifies;
//! 5. at each new keyframe, loop candidates (global descriptor, not recent)
//!    verified by PnP + ICP, then pose-graph optimization; frames are stored
//!    relative to their keyframe, so they move with it.

use std::sync::Arc;
use std::time::Instant;

use nalgebra::{Isometry3, Point2, Point3};
use opencv::prelude::MatTraitConst;
use semlink_proto::Intrinsics;
use semlink_rgbd::RgbdFrame;
use serde::Serialize;

mod loop_closer;
mod relocalize;

pub use loop_closer::{LoopCloser, LoopJob, LoopResult};
use relocalize::thumbnail;

use super::camera::Camera;
use super::features::{pnp_ransac, CvResult, Features, Matcher, OrbExtractor};
use super::graph::Edge;
use super::icp::{self, Surface, UndistortGrid};
use super::trajectory::StampedPose;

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
    pub loop_min_similarity: f32,
    pub max_depth_m: f64,
    pub loop_closure: bool,
    /// Also refine PnP poses by ICP on the depth images. Off by default:
    /// on fr1/rpy's fast rotations (up to 4 deg per frame, motion-blurred
    /// depth) it made ATE worse (4.3 cm against 2.6 cm). ICP alone still
    /// tracks the frames where colour gives too few matches.
    pub icp_refine: bool,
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
            // Set on 7-Scenes redkitchen (never on the TUM test excerpt): at
            // 0.85 its one revisit (frames 133/477) was missed, at 0.6 it closes.
            loop_min_similarity: 0.6,
            max_depth_m: 6.0,
            loop_closure: true,
            icp_refine: false,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackState {
    /// The first frame: it defines the world frame.
    Initialized,
    Tracked,
    /// Tracked from depth alone (too few colour matches).
    TrackedDepthOnly,
    NewKeyframe,
    Relocalized,
    Lost,
}

#[derive(Debug, Clone, Serialize)]
pub struct TrackOutput {
    pub stamp_ns: u64,
    /// Camera to world, `None` when lost.
    #[serde(skip)]
    pub world_from_camera: Option<Isometry3<f64>>,
    pub state: TrackState,
    /// Why the frame is lost, if it is.
    pub why: Option<String>,
    pub inliers: usize,
    pub keyframe: Option<usize>,
    /// The keyframe the pose hangs from and `keyframe_from_camera`: the frame moves with
    /// that keyframe when loop closure corrects it.
    #[serde(skip)]
    pub anchor: Option<(usize, Isometry3<f64>)>,
    /// Keyframe poses moved (a loop closed) just before this frame.
    pub loop_closed: bool,
    pub ms: f64,
}

struct Keyframe {
    stamp_ns: u64,
    pose: Isometry3<f64>,
    features: Features,
    /// 3D point (keyframe camera frame) per keypoint, where depth is valid.
    points: Vec<Option<Point3<f64>>>,
    surface: Surface,
    thumbnail: Vec<f32>,
    /// PnP inliers of the first frame tracked against it.
    reference_inliers: usize,
}

struct FrameRecord {
    stamp_ns: u64,
    keyframe: usize,
    relative: Isometry3<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct LostFrame {
    pub stamp_ns: u64,
    pub why: String,
}

pub struct Tracker {
    cfg: TrackerConfig,
    orb: OrbExtractor,
    matcher: Matcher,
    /// The stream's camera and its undistortion grid, from the first frame.
    camera: Option<(Camera, Arc<UndistortGrid>)>,
    keyframes: Vec<Keyframe>,
    /// Keyframes for the loop-closing thread, taken by [`Tracker::take_loop_jobs`].
    loop_jobs: Vec<LoopJob>,
    reference: usize,
    /// The last tracked frame relative to the reference keyframe.
    last_relative: Isometry3<f64>,
    frames: Vec<FrameRecord>,
    lost: Vec<LostFrame>,
    loops: usize,
}

/// Fewer ORB features than this make a poor keyframe.
const MIN_KEYFRAME_FEATURES: usize = 50;

/// What one frame brings to the tracker.
struct FrameData {
    features: Features,
    points: Vec<Option<Point3<f64>>>,
    surface: Surface,
    thumbnail: Vec<f32>,
}

impl Tracker {
    pub fn new(cfg: TrackerConfig) -> CvResult<Self> {
        // One core: the tracker owns its thread, OpenCV must not spread out.
        opencv::core::set_num_threads(1)?;
        Ok(Self {
            orb: OrbExtractor::new(cfg.orb_features)?,
            matcher: Matcher::new()?,
            cfg,
            camera: None,
            keyframes: Vec::new(),
            loop_jobs: Vec::new(),
            reference: 0,
            last_relative: Isometry3::identity(),
            frames: Vec::new(),
            lost: Vec::new(),
            loops: 0,
        })
    }

    pub fn lost_frames(&self) -> &[LostFrame] {
        &self.lost
    }

    pub fn keyframe_count(&self) -> usize {
        self.keyframes.len()
    }

    pub fn loops_closed(&self) -> usize {
        self.loops
    }

    /// Camera-to-world keyframe poses (after the last optimization).
    pub fn keyframe_poses(&self) -> Vec<StampedPose> {
        self.keyframes
            .iter()
            .map(|k| StampedPose {
                stamp_ns: k.stamp_ns,
                world_from_camera: k.pose,
            })
            .collect()
    }

    /// Every tracked frame, through its keyframe's current pose.
    pub fn trajectory(&self) -> Vec<StampedPose> {
        self.frames
            .iter()
            .map(|f| StampedPose {
                stamp_ns: f.stamp_ns,
                world_from_camera: self.keyframes[f.keyframe].pose * f.relative,
            })
            .collect()
    }

    fn lose(&mut self, stamp_ns: u64, why: String, started: Instant) -> TrackOutput {
        self.lost.push(LostFrame {
            stamp_ns,
            why: why.clone(),
        });
        TrackOutput {
            stamp_ns,
            world_from_camera: None,
            state: TrackState::Lost,
            why: Some(why),
            inliers: 0,
            keyframe: None,
            anchor: None,
            loop_closed: false,
            ms: started.elapsed().as_secs_f64() * 1e3,
        }
    }

    /// Tracks one aligned frame.
    pub fn track(&mut self, frame: &RgbdFrame, intrinsics: &Intrinsics) -> TrackOutput {
        let started = Instant::now();
        let stamp = frame.rgb_stamp_ns;
        if frame.depth.dimensions() != frame.rgb.dimensions() {
            return self.lose(stamp, "colour and depth sizes differ".into(), started);
        }
        let (camera, grid) = self.camera_for(intrinsics, frame);
        let valid = frame.depth.as_raw().iter().filter(|&&d| d != 0).count();
        if valid * 20 < frame.depth.as_raw().len() {
            return self.lose(stamp, format!("no depth ({valid} valid pixels)"), started);
        }
        let data = match self.frame_data(&camera, &grid, frame) {
            Ok(d) => d,
            Err(e) => return self.lose(stamp, format!("feature extraction failed: {e}"), started),
        };
        if self.keyframes.is_empty() {
            self.initialize(stamp, data, started)
        } else {
            self.track_frame(&camera, stamp, data, started)
        }
    }

    /// The camera of the first frame (a stream keeps its intrinsics).
    fn camera_for(
        &mut self,
        intrinsics: &Intrinsics,
        frame: &RgbdFrame,
    ) -> (Camera, Arc<UndistortGrid>) {
        let (camera, grid) = self.camera.get_or_insert_with(|| {
            let c = Camera::new(intrinsics, frame.width(), frame.height());
            let grid = Arc::new(UndistortGrid::new(&c));
            (c, grid)
        });
        (camera.clone(), Arc::clone(grid))
    }

    /// The first frame with enough texture becomes keyframe 0 and the world frame.
    fn initialize(&mut self, stamp: u64, data: FrameData, started: Instant) -> TrackOutput {
        if data.features.len() < MIN_KEYFRAME_FEATURES {
            let n = data.features.len();
            return self.lose(stamp, format!("too few features to start ({n})"), started);
        }
        self.add_keyframe(stamp, Isometry3::identity(), data, None);
        self.frames.push(FrameRecord {
            stamp_ns: stamp,
            keyframe: 0,
            relative: Isometry3::identity(),
        });
        TrackOutput {
            stamp_ns: stamp,
            world_from_camera: Some(Isometry3::identity()),
            state: TrackState::Initialized,
            why: None,
            inliers: 0,
            keyframe: Some(0),
            anchor: Some((0, Isometry3::identity())),
            loop_closed: false,
            ms: started.elapsed().as_secs_f64() * 1e3,
        }
    }

    fn track_frame(
        &mut self,
        camera: &Camera,
        stamp: u64,
        data: FrameData,
        started: Instant,
    ) -> TrackOutput {
        let tracked = self.estimate(camera, self.reference, &data, Some(self.last_relative));
        let (reference, relative, inliers, state) = match tracked {
            Some((rel, inl, depth_only)) => {
                let state = if depth_only {
                    TrackState::TrackedDepthOnly
                } else {
                    TrackState::Tracked
                };
                (self.reference, rel, inl, state)
            }
            None => match self.relocalize(camera, &data) {
                Some((kf, rel, inl)) => (kf, rel, inl, TrackState::Relocalized),
                None => {
                    let n = data.features.len();
                    let why = format!("tracking lost ({n} features; no keyframe verifies)");
                    return self.lose(stamp, why, started);
                }
            },
        };
        self.reference = reference;
        if state == TrackState::Tracked && self.keyframes[reference].reference_inliers == 0 {
            self.keyframes[reference].reference_inliers = inliers;
        }
        let (record_kf, record_rel, keyframe, state, loop_closed) = if self
            .needs_keyframe(relative, inliers, state)
            && data.features.len() >= MIN_KEYFRAME_FEATURES
        {
            let id = self.insert_keyframe(stamp, reference, relative, data);
            let state = if state == TrackState::Tracked {
                TrackState::NewKeyframe
            } else {
                state
            };
            // Loop closing sees the keyframe through take_loop_jobs.
            (id, Isometry3::identity(), Some(id), state, false)
        } else {
            self.last_relative = relative;
            (reference, relative, None, state, false)
        };
        self.frames.push(FrameRecord {
            stamp_ns: stamp,
            keyframe: record_kf,
            relative: record_rel,
        });
        tracing::debug!(
            frame = self.frames.len() - 1,
            ?state,
            inliers,
            reference,
            "tracked"
        );
        TrackOutput {
            stamp_ns: stamp,
            world_from_camera: Some(self.keyframes[record_kf].pose * record_rel),
            state,
            why: None,
            inliers,
            keyframe,
            anchor: Some((record_kf, record_rel)),
            loop_closed,
            ms: started.elapsed().as_secs_f64() * 1e3,
        }
    }

    /// The view has moved on from the reference keyframe, or is about to lose it.
    fn needs_keyframe(&self, relative: Isometry3<f64>, inliers: usize, state: TrackState) -> bool {
        let kf = &self.keyframes[self.reference];
        let moved = relative.translation.vector.norm() > self.cfg.keyframe_max_translation_m
            || relative.rotation.angle().to_degrees() > self.cfg.keyframe_max_rotation_deg;
        let weak = state == TrackState::Tracked
            && (inliers as f64)
                < self.cfg.keyframe_inlier_ratio * kf.reference_inliers.max(1) as f64;
        moved || weak
    }

    /// A new keyframe at the frame, with its odometry edge; it becomes the reference.
    fn insert_keyframe(
        &mut self,
        stamp: u64,
        reference: usize,
        relative: Isometry3<f64>,
        data: FrameData,
    ) -> usize {
        let pose = self.keyframes[reference].pose * relative;
        let odometry = Edge {
            from: reference,
            to: self.keyframes.len(),
            relative,
            is_loop: false,
        };
        let id = self.add_keyframe(stamp, pose, data, Some(odometry));
        self.reference = id;
        self.last_relative = Isometry3::identity();
        id
    }

    fn frame_data(
        &mut self,
        camera: &Camera,
        grid: &UndistortGrid,
        frame: &RgbdFrame,
    ) -> CvResult<FrameData> {
        let gray = image::imageops::grayscale(&frame.rgb);
        let features = self.orb.extract(&gray)?;
        let points = features
            .keypoints
            .iter()
            .map(|k| {
                let (u, v) = (k.x.round() as u32, k.y.round() as u32);
                if u >= frame.width() || v >= frame.height() {
                    return None;
                }
                camera
                    .backproject(k.x, k.y, frame.depth.get_pixel(u, v).0[0])
                    .filter(|p| p.z < self.cfg.max_depth_m)
            })
            .collect();
        Ok(FrameData {
            features,
            points,
            surface: Surface::from_depth(camera, grid, &frame.depth, self.cfg.max_depth_m),
            thumbnail: thumbnail(&gray),
        })
    }

    fn add_keyframe(
        &mut self,
        stamp_ns: u64,
        pose: Isometry3<f64>,
        data: FrameData,
        odometry: Option<Edge>,
    ) -> usize {
        let id = self.keyframes.len();
        if self.cfg.loop_closure {
            if let (Some((camera, _)), Ok(descriptors)) =
                (&self.camera, data.features.descriptors.try_clone())
            {
                self.loop_jobs.push(LoopJob {
                    id,
                    camera: camera.clone(),
                    features: Features {
                        keypoints: data.features.keypoints.clone(),
                        descriptors,
                    },
                    points: data.points.clone(),
                    surface: data.surface.clone(),
                    thumbnail: data.thumbnail.clone(),
                    odometry,
                });
            }
        }
        self.keyframes.push(Keyframe {
            stamp_ns,
            pose,
            features: data.features,
            points: data.points,
            surface: data.surface,
            thumbnail: data.thumbnail,
            reference_inliers: 0,
        });
        id
    }

    /// New keyframes since the last call, for the loop-closing thread.
    pub fn take_loop_jobs(&mut self) -> Vec<LoopJob> {
        std::mem::take(&mut self.loop_jobs)
    }

    /// Takes the loop closer's optimized keyframe poses; keyframes made since
    /// it started move with the last one it optimized.
    pub fn apply_loop(&mut self, result: LoopResult) {
        let n = result.corrected.len().min(self.keyframes.len());
        if n == 0 {
            return;
        }
        let old_last = self.keyframes[n - 1].pose;
        for (k, p) in self.keyframes.iter_mut().zip(&result.corrected) {
            k.pose = *p;
        }
        let shift = self.keyframes[n - 1].pose * old_last.inverse();
        for k in &mut self.keyframes[n..] {
            k.pose = shift * k.pose;
        }
        self.loops += 1;
        tracing::info!(
            keyframe = result.to,
            with = result.from,
            "loop closed: keyframe poses updated"
        );
    }

    /// The frame's pose relative to keyframe `kf`: PnP on ORB matches refined
    /// by ICP, or ICP alone from `guess` when colour gives too little.
    /// Returns `(relative, inliers, depth_only)`.
    fn estimate(
        &self,
        camera: &Camera,
        kf: usize,
        data: &FrameData,
        guess: Option<Isometry3<f64>>,
    ) -> Option<(Isometry3<f64>, usize, bool)> {
        let key = &self.keyframes[kf];
        // A camera on a robot does not jump: a PnP pose far from the
        // keyframe is a wrong model that RANSAC happened to support.
        let plausible = |p: &Isometry3<f64>| {
            p.translation.vector.norm() < 0.5 && p.rotation.angle().to_degrees() < 45.0
        };
        let pnp = self
            .pnp_against(camera, key, data)
            .filter(|(p, _)| plausible(p));
        match pnp {
            Some((cur_from_ref, inliers)) if inliers >= self.cfg.min_inliers => {
                let initial = cur_from_ref.inverse();
                let refined = icp::align(camera, &key.surface, &data.surface, initial, 8)
                    .filter(|_| self.cfg.icp_refine)
                    .filter(|r| {
                        let d = r.pose.inverse() * initial;
                        r.rmse_m < 0.03
                            && d.translation.vector.norm() < 0.05
                            && d.rotation.angle().to_degrees() < 5.0
                    })
                    .map_or(initial, |r| r.pose);
                Some((refined, inliers, false))
            }
            _ => {
                let start = guess?;
                let r = icp::align(camera, &key.surface, &data.surface, start, 15)?;
                let enough =
                    r.inliers * 3 >= data.surface.points.iter().filter(|p| p.is_some()).count();
                (enough && r.rmse_m < 0.015).then_some((r.pose, r.inliers, true))
            }
        }
    }

    fn pnp_against(
        &self,
        camera: &Camera,
        key: &Keyframe,
        data: &FrameData,
    ) -> Option<(Isometry3<f64>, usize)> {
        pnp_verify(
            &self.matcher,
            camera,
            &key.features,
            &key.points,
            &data.features,
        )
    }
}

/// PnP of a frame's keypoints against a keyframe's 3D points:
/// `(current from keyframe, inliers)`.
fn pnp_verify(
    matcher: &Matcher,
    camera: &Camera,
    key_features: &Features,
    key_points: &[Option<Point3<f64>>],
    features: &Features,
) -> Option<(Isometry3<f64>, usize)> {
    let matches = matcher.match_ratio(features, key_features, 0.8).ok()?;
    let mut object = Vec::with_capacity(matches.len());
    let mut image: Vec<Point2<f64>> = Vec::with_capacity(matches.len());
    for (q, t) in matches {
        if let Some(p) = key_points.get(t).copied().flatten() {
            object.push(p);
            image.push(features.keypoints[q]);
        }
    }
    // Measured on fr1/rpy without loop closure: 9.0 cm ATE with the last
    // motion as PnP prior, 5.2 cm without.
    let r = pnp_ransac(camera, &object, &image).ok()??;
    Some((r.cur_from_ref, r.inliers))
}
