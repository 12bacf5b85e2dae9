//! ORB features and PnP RANSAC through OpenCV
//! (features2d + calib3d from Debian's libopencv-dev).

use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{self, KeyPoint, Mat, Point2f, Point3f, Vector};
use opencv::features2d::{ORB_ScoreType, ORB};
use opencv::prelude::*;

use super::camera::Camera;
use super::descriptor_match::Descriptor;

pub type CvResult<T> = opencv::Result<T>;

/// Keeps OpenCV's parallel loops on the calling thread's core. Its thread count is
/// one process-wide setting (the TBB arena of Debian's build), and `setNumThreads`
/// tears that arena down and builds it again without a lock, so two threads setting
/// it at once, or one setting it while another tracker runs a parallel loop, race on
/// it: one call at a time, and none once it is 1.
pub fn opencv_on_one_thread() -> CvResult<()> {
    static SETTING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one_at_a_time = SETTING
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if core::get_num_threads()? != 1 {
        core::set_num_threads(1)?;
    }
    Ok(())
}

/// ORB keypoints (distorted pixel coordinates) and their descriptors.
#[derive(Clone)]
pub struct Features {
    pub keypoints: Vec<Point2<f64>>,
    /// Pyramid level of each keypoint (scale 1.2^level).
    pub levels: Vec<u8>,
    pub bits: Vec<Descriptor>,
}

impl Features {
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}

/// Scale between ORB pyramid levels (ORB-SLAM's 1.2).
pub const PYRAMID_SCALE: f64 = 1.2;

/// A keypoint's position uncertainty in pixels: its pyramid level's scale.
pub fn level_sigma(level: u8) -> f64 {
    PYRAMID_SCALE.powi(i32::from(level.min(16)))
}

pub struct OrbExtractor {
    orb: core::Ptr<ORB>,
}

impl OrbExtractor {
    pub fn new(n_features: i32) -> CvResult<Self> {
        // ORB-SLAM's settings: 8 levels at 1.2, FAST threshold 20.
        let orb = ORB::create(
            n_features,
            PYRAMID_SCALE as f32,
            8,
            31,
            0,
            2,
            ORB_ScoreType::HARRIS_SCORE,
            31,
            20,
        )?;
        Ok(Self { orb })
    }

    pub fn extract(&mut self, gray: &image::GrayImage) -> CvResult<Features> {
        let mat =
            Mat::new_rows_cols_with_data(gray.height() as i32, gray.width() as i32, gray.as_raw())?;
        let mut kps = Vector::<KeyPoint>::new();
        let mut descriptors = Mat::default();
        self.orb
            .detect_and_compute(&mat, &core::no_array(), &mut kps, &mut descriptors, false)?;
        let keypoints = kps
            .iter()
            .map(|k| Point2::new(f64::from(k.pt().x), f64::from(k.pt().y)))
            .collect();
        let levels = kps.iter().map(|k| k.octave().clamp(0, 255) as u8).collect();
        // One 32-byte row per keypoint; read as one slice (byte by byte through
        // `at_2d` it was 32 000 calls, ~1.5 ms a frame). No keypoints: no rows.
        let bits: Vec<Descriptor> = if descriptors.rows() == 0 {
            Vec::new()
        } else {
            if descriptors.typ() != core::CV_8UC1 || descriptors.cols() != 32 {
                return Err(opencv::Error::new(
                    core::StsUnmatchedFormats,
                    "ORB descriptors are not 32 bytes a row",
                ));
            }
            descriptors
                .data_bytes()?
                .chunks_exact(32)
                .filter_map(|row| row.try_into().ok())
                .collect()
        };
        if bits.len() != kps.len() {
            return Err(opencv::Error::new(
                core::StsUnmatchedSizes,
                format!("{} ORB descriptors for {} keypoints", bits.len(), kps.len()),
            ));
        }
        Ok(Features {
            keypoints,
            levels,
            bits,
        })
    }
}

pub struct PnpResult {
    /// Maps reference-frame points into the current camera frame.
    pub cur_from_ref: Isometry3<f64>,
    pub inliers: usize,
    /// Indices of the inlier correspondences.
    pub inlier_indices: Vec<usize>,
}

fn camera_matrix(cam: &Camera) -> CvResult<Mat> {
    Mat::from_slice_2d(&[
        [cam.fx, 0.0, cam.cx],
        [0.0, cam.fy, cam.cy],
        [0.0, 0.0, 1.0],
    ])
}

/// PnP RANSAC of reference 3D points against current pixels (no motion
/// prior: on fast rotations it pulled RANSAC into the wrong basin).
pub fn pnp_ransac(
    cam: &Camera,
    object: &[Point3<f64>],
    image: &[Point2<f64>],
) -> CvResult<Option<PnpResult>> {
    if object.len() < 6 {
        return Ok(None);
    }
    let obj: Vector<Point3f> = object
        .iter()
        .map(|p| Point3f::new(p.x as f32, p.y as f32, p.z as f32))
        .collect();
    let img: Vector<Point2f> = image
        .iter()
        .map(|p| Point2f::new(p.x as f32, p.y as f32))
        .collect();
    let k = camera_matrix(cam)?;
    let dist = Mat::from_slice(&cam.dist)?.try_clone()?;
    let (mut rvec, mut tvec) = (Mat::default(), Mat::default());
    let mut inliers = Vector::<i32>::new();
    let ok = opencv::calib3d::solve_pnp_ransac(
        &obj,
        &img,
        &k,
        &dist,
        &mut rvec,
        &mut tvec,
        false,
        200,
        // 2 px: measured on fr1/rpy, 2.6 cm ATE against 3.2 cm at 3 px.
        2.0,
        0.999,
        &mut inliers,
        opencv::calib3d::SOLVEPNP_ITERATIVE,
    )?;
    if !ok || inliers.len() < 6 {
        return Ok(None);
    }
    let r = |m: &Mat, i: i32| -> CvResult<f64> { m.at::<f64>(i).copied() };
    let axis = Vector3::new(r(&rvec, 0)?, r(&rvec, 1)?, r(&rvec, 2)?);
    let t = Vector3::new(r(&tvec, 0)?, r(&tvec, 1)?, r(&tvec, 2)?);
    if !axis.iter().chain(t.iter()).all(|v| v.is_finite()) {
        return Ok(None);
    }
    Ok(Some(PnpResult {
        cur_from_ref: Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_scaled_axis(axis),
        ),
        inliers: inliers.len(),
        inlier_indices: inliers
            .iter()
            .filter_map(|i| usize::try_from(i).ok())
            .filter(|&i| i < object.len())
            .collect(),
    }))
}
