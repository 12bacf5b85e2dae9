//! RGB-D tracking against a local map, with local bundle adjustment,
//! relocalization and loop closure (ORB-SLAM's tracking, local mapping and
//! loop-closing roles):
//!
//! 1. ORB features of the frame; keypoints with depth carry 3D points;
//! 2. the motion model (constant velocity) predicts the pose, the local map's
//!    points (those of the reference keyframe and its covisible keyframes)
//!    are matched by projection around the prediction, and the pose is
//!    refined against them (motion-only BA, Huber, outlier rounds);
//! 3. when that fails: PnP RANSAC against the reference keyframe's keypoints
//!    as the prediction instead; when colour fails (soft decoded frames, no
//!    texture) point-to-plane ICP on the depth images alone;
//! 4. a new keyframe when the view has moved on: its matched keypoints join
//!    their map points, the others with depth make new points; a local BA job
//!    for the window of newest keyframes goes to its own thread;
//! 5. lost → relocalization against every keyframe, ranked by a global
//!    thumbnail descriptor, verified by PnP and the local map;
//! 6. at each new keyframe, loop candidates verified by PnP + ICP, accepted
//!    only when consistent and plausible, then pose-graph optimization with a
//!    robust kernel; frames and points are stored relative to their keyframe,
//!    so they move with it.

use std::sync::Arc;
use std::time::Instant;

use nalgebra::{Isometry3, Point2, Point3, Vector3};
use semlink_proto::Intrinsics;
use semlink_rgbd::RgbdFrame;
use serde::Serialize;

mod config;
mod depth_term;
mod estimate;
pub mod guided_match;
mod keyframe_link;
mod keyframes;
pub mod local_ba;
mod loop_closer;
pub mod map_points;
mod pose_refine;
mod relocalize;
pub mod rolling_shutter;

pub use config::{LoopMeasure, TrackerConfig};
pub use local_ba::{BaJob, BaResult};
pub use loop_closer::{LoopCloser, LoopInput, LoopJob, LoopResult};
use relocalize::Thumbnail;

use super::camera::{Camera, UndistortGrid};
use super::features::{CvResult, Features, OrbExtractor};
use super::icp::Surface;
use super::trajectory::StampedPose;
use guided_match::KeypointGrid;
use map_points::MapPoints;
use rolling_shutter::SensorKeypoints;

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
    undistorted: Vec<Point2<f64>>,
    /// 3D point (keyframe camera frame) per keypoint, where depth is valid.
    points: Vec<Option<Point3<f64>>>,
    /// The map point each keypoint sees.
    point_ids: Vec<Option<usize>>,
    /// Shared with loop closing's copy of the keyframe: at 160x120 points and
    /// normals it is most of a keyframe's memory (1.2 MB).
    surface: Arc<Surface>,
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
    /// The stream's camera and its undistortion grid, from the first frame.
    camera: Option<(Camera, Arc<UndistortGrid>)>,
    keyframes: Vec<Keyframe>,
    map: MapPoints,
    /// Keyframes for the loop-closing thread, taken by [`Tracker::take_loop_jobs`].
    loop_jobs: Vec<LoopInput>,
    /// A keyframe was made since the last [`Tracker::take_ba_job`].
    ba_wanted: bool,
    reference: usize,
    /// The last tracked frame relative to the reference keyframe.
    last_relative: Isometry3<f64>,
    /// The camera's motion over the last frame (previous camera from current),
    /// `None` after a lost frame.
    velocity: Option<Isometry3<f64>>,
    /// The camera's angular velocity over the last frame (rad/s, camera
    /// frame), with `velocity`: rolling-shutter compensation's rate.
    angular_rate: Option<Vector3<f64>>,
    /// The last tracked (or seed) frame's colour stamp.
    last_stamp_ns: Option<u64>,
    /// The last tracked frame's depth surface: depth-only tracking's second
    /// reference, nearer than the keyframe's after a fast turn.
    last_surface: Option<Arc<Surface>>,
    /// Keyframe 0 was made with no rate to compensate its rolling shutter
    /// by: it is, at the first rate the tracker finds.
    first_keyframe_at_rest: bool,
    /// The last frame was lost: the camera may be anywhere now, so only
    /// relocalization (against every keyframe) may place the next one.
    was_lost: bool,
    frames: Vec<FrameRecord>,
    lost: Vec<LostFrame>,
    /// `(old, new)` keyframes of each loop closed (their count is the loops
    /// closed): the local map joins them.
    loop_links: Vec<(usize, usize)>,
}

/// A frame tracked before, where a resumed run's tracker continues its world
/// frame ([`Tracker::seed`]).
#[derive(Debug, Clone, Copy)]
pub struct Seed {
    pub world_from_camera: Isometry3<f64>,
    /// The stored pose before it: the camera's rate then, which a rolling
    /// shutter's keypoints are compensated by.
    pub previous: Option<StampedPose>,
}

/// Fewer ORB features than this make a poor keyframe.
const MIN_KEYFRAME_FEATURES: usize = 50;

/// What one frame brings to the tracker.
struct FrameData {
    features: Features,
    /// The keypoints as the sensor read them, kept for a camera with a
    /// rolling shutter: `undistorted` and `points` are them compensated.
    sensor: Option<SensorKeypoints>,
    undistorted: Vec<Point2<f64>>,
    grid: KeypointGrid,
    points: Vec<Option<Point3<f64>>>,
    surface: Arc<Surface>,
    thumbnail: Thumbnail,
}

/// A frame's pose and the map points its keypoints matched (inliers only).
struct Located {
    world_from_camera: Isometry3<f64>,
    /// `(point id, keypoint)`.
    matches: Vec<(usize, usize)>,
}

/// The pose with its rotation's quaternion scaled back to unit length. A
/// pose that goes world → keyframe-relative → world at every frame squares
/// the rounding error of its quaternion's norm each time round: without
/// this, 7-Scenes' rotations collapsed to zero after ~40 keyframes.
fn renormalized(p: Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        p.translation,
        nalgebra::UnitQuaternion::new_normalize(*p.rotation.quaternion()),
    )
}

impl Tracker {
    pub fn new(cfg: TrackerConfig) -> CvResult<Self> {
        // One core: OpenCV must not spread out (the stage pools see to it too,
        // `pipeline::stage_pool`).
        crate::localize::features::opencv_on_one_thread()?;
        Ok(Self {
            orb: OrbExtractor::new(cfg.orb_features)?,
            cfg,
            camera: None,
            keyframes: Vec::new(),
            map: MapPoints::default(),
            loop_jobs: Vec::new(),
            ba_wanted: false,
            reference: 0,
            last_relative: Isometry3::identity(),
            velocity: None,
            angular_rate: None,
            last_stamp_ns: None,
            last_surface: None,
            first_keyframe_at_rest: false,
            was_lost: false,
            frames: Vec::new(),
            lost: Vec::new(),
            loop_links: Vec::new(),
        })
    }

    pub fn lost_frames(&self) -> &[LostFrame] {
        &self.lost
    }

    pub fn keyframe_count(&self) -> usize {
        self.keyframes.len()
    }

    pub fn map_point_count(&self) -> usize {
        self.map.points.len()
    }

    pub fn loops_closed(&self) -> usize {
        self.loop_links.len()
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
        self.velocity = None;
        self.angular_rate = None;
        self.last_surface = None;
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
        let mut data = match self.frame_data(&camera, &grid, frame) {
            Ok(d) => d,
            Err(e) => return self.lose(stamp, format!("feature extraction failed: {e}"), started),
        };
        if let Some(rate) = self.angular_rate.filter(|_| !self.was_lost) {
            self.to_middle_row(&camera, &mut data, rate);
        }
        tracing::trace!(
            keypoints = data.undistorted.len(),
            ms = started.elapsed().as_secs_f64() * 1e3,
            "features and depth surface"
        );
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
        let readout = self.cfg.rolling_shutter_s;
        let (camera, grid) = self.camera.get_or_insert_with(|| {
            let mut c = Camera::new(intrinsics, frame.width(), frame.height());
            if let Some(s) = readout {
                c.rolling_shutter_s = s;
            }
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
        self.first_keyframe_at_rest = data.sensor.is_some();
        self.add_keyframe(stamp, Isometry3::identity(), data, &[], None);
        self.last_stamp_ns = Some(stamp);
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

    /// Starts the world frame at a frame tracked before, at the pose it had then (a
    /// run resumed from disk: its stored map and trajectory are in that frame), instead
    /// of at the first new frame: the frame becomes keyframe 0 at `world_from_camera`.
    /// It is not a frame of this tracker's trajectory. `false`, and nothing changes,
    /// when the tracker has started already or the frame cannot be a keyframe.
    pub fn seed(&mut self, frame: &RgbdFrame, intrinsics: &Intrinsics, seed: Seed) -> bool {
        if !self.keyframes.is_empty() || frame.depth.dimensions() != frame.rgb.dimensions() {
            return false;
        }
        let (camera, grid) = self.camera_for(intrinsics, frame);
        let mut data = match self.frame_data(&camera, &grid, frame) {
            Ok(d) if d.features.len() >= MIN_KEYFRAME_FEATURES => d,
            _ => return false,
        };
        let pose = renormalized(seed.world_from_camera);
        // The stored pose was solved from keypoints compensated at the rate
        // then: the seed keyframe's points must be too, or they are skewed
        // against the pose they hang from.
        self.angular_rate = seed.rate(frame.rgb_stamp_ns);
        match self.angular_rate {
            Some(rate) => self.to_middle_row(&camera, &mut data, rate),
            None => self.first_keyframe_at_rest = data.sensor.is_some(),
        }
        self.add_keyframe(frame.rgb_stamp_ns, pose, data, &[], None);
        self.last_stamp_ns = Some(frame.rgb_stamp_ns);
        self.reference = 0;
        self.last_relative = Isometry3::identity();
        true
    }

    fn track_frame(
        &mut self,
        camera: &Camera,
        stamp: u64,
        mut data: FrameData,
        started: Instant,
    ) -> TrackOutput {
        let last_world = self.keyframes[self.reference].pose * self.last_relative;
        let mut found = self.locate(camera, &data, last_world, self.velocity);
        // Keyframe 0 compensated at the rate found from its own frame, before
        // the frame is compensated and located again at that rate: both then
        // agree, and the frame is placed against the compensated points.
        let from_first = self.last_stamp_ns == Some(self.keyframes[0].stamp_ns);
        if found.is_some() && std::mem::take(&mut self.first_keyframe_at_rest) && from_first {
            if let Some(rate) = self.own_rate(stamp, last_world, &found) {
                self.compensate_first_keyframe(camera, rate);
            }
        }
        if let Some(again) = self.recompensated(camera, stamp, &mut data, last_world, &found) {
            found = Some(again);
        }
        let Some((located, inliers, state)) = found else {
            let n = data.features.len();
            let why = format!("tracking lost ({n} features; no keyframe verifies)");
            // A frame refused for its input (no depth) says nothing of where
            // the camera went; one that no keyframe verifies does.
            self.was_lost = true;
            return self.lose(stamp, why, started);
        };
        self.last_surface = Some(Arc::clone(&data.surface));
        let world = renormalized(located.world_from_camera);
        self.velocity = (state != TrackState::Relocalized).then(|| last_world.inverse() * world);
        self.angular_rate = self
            .velocity
            .zip(self.last_stamp_ns)
            .and_then(|(v, last)| rolling_shutter::angular_rate(&v, last, stamp));
        self.last_stamp_ns = Some(stamp);
        self.was_lost = false;
        let reference = self.reference_for(&located.matches);
        self.reference = reference;
        let relative = renormalized(self.keyframes[reference].pose.inverse() * world);
        if state == TrackState::Tracked && self.keyframes[reference].reference_inliers == 0 {
            self.keyframes[reference].reference_inliers = inliers;
        }
        let (record_kf, record_rel, keyframe, state) = if self
            .needs_keyframe(relative, inliers, state)
            && data.features.len() >= MIN_KEYFRAME_FEATURES
        {
            let id = self.insert_keyframe(stamp, reference, relative, data, &located.matches);
            let state = if state == TrackState::Tracked {
                TrackState::NewKeyframe
            } else {
                state
            };
            // Loop closing and local BA see the keyframe through take_loop_jobs / take_ba_job.
            (id, Isometry3::identity(), Some(id), state)
        } else {
            self.last_relative = relative;
            (reference, relative, None, state)
        };
        self.frames.push(FrameRecord {
            stamp_ns: stamp,
            keyframe: record_kf,
            relative: record_rel,
        });
        let ms = started.elapsed().as_secs_f64() * 1e3;
        tracing::debug!(
            frame = self.frames.len() - 1,
            ?state,
            inliers,
            reference,
            ms,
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
            loop_closed: false,
            ms,
        }
    }

    /// The keyframe that sees most of the frame's matched points (ORB-SLAM's
    /// reference keyframe), the current one when nothing matched.
    fn reference_for(&self, matches: &[(usize, usize)]) -> usize {
        let mut votes = std::collections::HashMap::<usize, usize>::new();
        for &(id, _) in matches {
            for &(kf, _) in &self.map.points[id].observations {
                *votes.entry(kf).or_default() += 1;
            }
        }
        votes
            .into_iter()
            .max_by(|a, b| a.1.cmp(&b.1).then(a.0.cmp(&b.0)))
            .map_or(self.reference, |(kf, _)| kf)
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

    fn frame_data(
        &mut self,
        camera: &Camera,
        grid: &UndistortGrid,
        frame: &RgbdFrame,
    ) -> CvResult<FrameData> {
        let gray = semlink_rgbd::frame::luma(&frame.rgb);
        let features = self.orb.extract(&gray)?;
        let points: Vec<Option<Point3<f64>>> = features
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
        let undistorted: Vec<Point2<f64>> = features
            .keypoints
            .iter()
            .map(|k| camera.undistort_pixel(k))
            .collect();
        let sensor = (camera.rolling_shutter_s > 0.0).then(|| SensorKeypoints {
            undistorted: undistorted.clone(),
            points: points.clone(),
        });
        Ok(FrameData {
            sensor,
            grid: KeypointGrid::new(&undistorted, frame.width(), frame.height()),
            undistorted,
            features,
            points,
            surface: Arc::new(Surface::from_depth(
                camera,
                grid,
                &frame.depth,
                self.cfg.max_depth_m,
            )),
            thumbnail: Thumbnail::of(gray),
        })
    }

    /// New keyframes (and refined poses) since the last call, for the loop-closing thread.
    pub fn take_loop_jobs(&mut self) -> Vec<LoopInput> {
        std::mem::take(&mut self.loop_jobs)
    }

    /// Whether a keyframe was made that local BA has not seen.
    pub fn wants_ba(&self) -> bool {
        self.ba_wanted
    }

    /// The local BA window of the newest keyframe, as the map is now, for the
    /// local mapping thread; `None` when no keyframe was made since the last call.
    pub fn take_ba_job(&mut self) -> Option<BaJob> {
        std::mem::take(&mut self.ba_wanted)
            .then(|| self.ba_window())
            .flatten()
    }
}
