//! The segmentation stage the pipeline runs: a thread that labels each frame it is
//! given with the run's segmenter ([`super::SegmenterChoice`]) and back-projects the
//! labels into a scan for the mapping step (`fuse`). Which frames it gets, and which
//! it skips, is the composition's business (`pipeline::stages`).

use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

use semlink_nn::segment::Segmenter;
use semlink_proto::Intrinsics;
use semlink_rgbd::RgbdFrame;
use tokio::sync::mpsc::{self, Receiver};

use crate::fuse::CameraScan;
use crate::localize::camera::{Camera, UndistortGrid};
use crate::{CloudError, CloudResult};

pub struct SegmentInput {
    pub frame: Arc<RgbdFrame>,
    pub intrinsics: Intrinsics,
    /// When the frame was received (decoded), for the mapping update time.
    pub received: Instant,
}

pub struct SegmentedFrame {
    pub stamp_ns: u64,
    pub scan: CameraScan,
    /// Most likely class per grid cell (row-major, grid size), for evaluation.
    pub labels: Vec<u8>,
    pub grid: (u32, u32),
    pub segment_ms: f64,
    /// Frame received → its labelled scan ready (queueing + segmentation).
    pub labelled_after_ms: f64,
    pub received: Instant,
}

/// The segmentation thread over any source of frames (a channel, the live slot); it
/// ends when the source does. `background`: below tracking's priority (live service).
pub fn spawn_segmentation_from(
    segmenter: Box<dyn Segmenter>,
    max_depth_m: f64,
    voxel_m: f64,
    frames: impl Iterator<Item = SegmentInput> + Send + 'static,
    capacity: usize,
    background: bool,
) -> std::io::Result<(Receiver<CloudResult<SegmentedFrame>>, JoinHandle<()>)> {
    let (tx, output) = mpsc::channel(capacity.max(1));
    let thread = std::thread::Builder::new()
        .name("segmentation".into())
        .spawn(move || {
            if background {
                crate::pipeline::priority::background_thread();
            }
            // OpenMP's thread count is per thread: set it here, where libtorch runs, or
            // its two spinning OpenMP workers take the tracker's core.
            tch::set_num_threads(1);
            let mut camera = None;
            for job in frames {
                let result =
                    segment_frame(segmenter.as_ref(), &mut camera, &job, max_depth_m, voxel_m);
                // A thread of its own, outside the stage pools: it may block.
                if tx.blocking_send(result).is_err() {
                    return;
                }
            }
        })?;
    Ok((output, thread))
}

/// The camera a stream's frames were last segmented with (undistortion grid included),
/// rebuilt when the intrinsics or the frame size change.
pub type CameraCache = Option<(Camera, UndistortGrid, Intrinsics)>;

/// Labels one frame and back-projects the labels into a scan.
pub fn segment_frame(
    segmenter: &dyn Segmenter,
    camera: &mut CameraCache,
    job: &SegmentInput,
    max_depth_m: f64,
    voxel_m: f64,
) -> CloudResult<SegmentedFrame> {
    let frame = &job.frame;
    let (cam, grid, _) = match camera.take() {
        Some(cached)
            if cached.2 == job.intrinsics
                && cached.0.width == frame.width()
                && cached.0.height == frame.height() =>
        {
            camera.insert(cached)
        }
        _ => {
            let c = Camera::new(&job.intrinsics, frame.width(), frame.height());
            let g = UndistortGrid::new(&c);
            camera.insert((c, g, job.intrinsics.clone()))
        }
    };
    let started = Instant::now();
    let (cols, rows) = grid.size();
    let labels = segmenter
        .segment(
            &frame.rgb,
            Some((&frame.depth, cam.depth_scale as f32)),
            cols,
            rows,
        )
        .map_err(|e| CloudError::Internal(format!("segmentation: {e}")))?;
    let segment_ms = started.elapsed().as_secs_f64() * 1e3;
    let scan = CameraScan::from_frame(
        frame.rgb_stamp_ns,
        cam,
        grid,
        &frame.depth,
        &labels,
        max_depth_m,
        voxel_m,
    );
    Ok(SegmentedFrame {
        stamp_ns: frame.rgb_stamp_ns,
        scan,
        labels: labels.labels(),
        grid: (cols, rows),
        segment_ms,
        labelled_after_ms: job.received.elapsed().as_secs_f64() * 1e3,
        received: job.received,
    })
}
