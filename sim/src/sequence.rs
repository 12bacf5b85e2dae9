//! Sequences: one scene, the camera along its path at 30 fps, each frame
//! rendered, given Kinect-like depth and written with its labels and pose.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use image::RgbImage;
use semlink_rgbd::DepthImage;
use serde::Serialize;

use crate::camera::Camera;
use crate::depth_noise::KinectModel;
use crate::hash;
use crate::labels::{ClassCounts, LabelImage};
use crate::render::render;
use crate::scene::Scene;
use crate::shake::Shake;
use crate::writer::{SimDumpWriter, SimFrame};
use crate::{SimError, SimResult};

/// Stamp of frame 0: 1 000 000 000 s.
pub const START_STAMP_NS: u64 = 1_000_000_000 * 1_000_000_000;
pub const FPS: u64 = 30;

/// Stamp of frame `i`: 30 fps from [`START_STAMP_NS`], rounded down to whole
/// microseconds so that the lists print with TUM's 6 decimals.
pub fn stamp_ns(i: u64) -> u64 {
    START_STAMP_NS + i * 1_000_000 / FPS * 1000
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequenceConfig {
    pub width: u32,
    pub height: u32,
    pub frames: u64,
    pub seed: u64,
    /// Hand-held shake on top of the path: peak rate about each camera axis,
    /// milliradians per second (0: none).
    pub shake_mrad_s: u32,
}

/// A scene and camera ready to render any frame of its sequence.
#[derive(Debug, Clone)]
pub struct Simulator {
    pub scene: Scene,
    pub camera: Camera,
    pub depth_model: KinectModel,
    pub shake: Shake,
}

impl Simulator {
    pub fn new(width: u32, height: u32, seed: u64) -> SimResult<Self> {
        if !(16..=4096).contains(&width) || !(16..=4096).contains(&height) {
            return Err(SimError::Config(format!(
                "image size {width}x{height} must be within 16..=4096 per side"
            )));
        }
        Ok(Self {
            scene: Scene::generate(seed)?,
            camera: Camera::kinect(width, height),
            depth_model: KinectModel::default(),
            shake: Shake::new(0.0, seed),
        })
    }

    /// Frame `i` of the sequence.
    pub fn frame(&self, i: u64) -> (SimFrame, FrameTimes) {
        let stamp = stamp_ns(i);
        self.frame_at(stamp, (stamp - START_STAMP_NS) as f64 * 1e-9)
    }

    /// The view at `t_s` seconds along the path, stamped `stamp_ns`.
    pub fn frame_at(&self, stamp_ns: u64, t_s: f64) -> (SimFrame, FrameTimes) {
        let start = Instant::now();
        let pose = self.scene.path.world_from_camera(t_s) * self.shake.rotation(t_s);
        let key = hash::hash(&[self.scene.seed, stamp_ns]);
        let g = render(&self.scene, &self.camera, &pose, key);
        let rendered = Instant::now();
        let depth = self.depth_model.apply(&g, self.camera.fx, key);
        let times = FrameTimes {
            render_s: (rendered - start).as_secs_f64(),
            depth_s: rendered.elapsed().as_secs_f64(),
            write_s: 0.0,
        };
        let (w, h) = (g.width, g.height);
        let frame = SimFrame {
            stamp_ns,
            rgb: RgbImage::from_raw(w, h, g.rgb).unwrap_or_else(|| RgbImage::new(w, h)),
            depth: if depth.dimensions() == (w, h) {
                depth
            } else {
                DepthImage::new(w, h)
            },
            labels: LabelImage::from_raw(w, h, g.labels).unwrap_or_else(|| LabelImage::new(w, h)),
            world_from_camera: pose,
        };
        (frame, times)
    }
}

/// Seconds spent per stage of one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FrameTimes {
    pub render_s: f64,
    pub depth_s: f64,
    pub write_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct MsPerFrame {
    pub render: f64,
    pub depth: f64,
    pub write: f64,
}

/// What `generate` prints.
#[derive(Debug, Clone, Serialize)]
pub struct SequenceSummary {
    pub frames: u64,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
    /// Share of all label pixels per class name (plus `unlabelled` when any).
    pub class_pixel_share: BTreeMap<String, f64>,
    pub seconds: f64,
    /// Mean time per frame per stage.
    pub ms_per_frame: MsPerFrame,
    #[serde(skip)]
    pub counts: ClassCounts,
}

pub fn class_shares(counts: &ClassCounts) -> BTreeMap<String, f64> {
    let mut m: BTreeMap<String, f64> = counts
        .shares()
        .into_iter()
        .map(|(c, s)| (c.name().to_string(), s))
        .collect();
    if counts.unlabelled > 0 {
        m.insert(
            "unlabelled".into(),
            counts.unlabelled as f64 / counts.total() as f64,
        );
    }
    m
}

/// Writes one sequence into `dir`; `progress` is called after each frame.
pub fn generate_sequence(
    dir: &Path,
    cfg: &SequenceConfig,
    force: bool,
    mut progress: impl FnMut(u64),
) -> SimResult<SequenceSummary> {
    let start = Instant::now();
    let mut sim = Simulator::new(cfg.width, cfg.height, cfg.seed)?;
    sim.shake = Shake::new(f64::from(cfg.shake_mrad_s) * 1e-3, cfg.seed);
    let source = format!("semlink-sim seed {} {}x{}", cfg.seed, cfg.width, cfg.height);
    let mut writer = SimDumpWriter::create(dir, &sim.camera.intrinsics(), force, &source)?;
    writer.write_objects(&sim.scene.objects)?;
    let mut counts = ClassCounts::default();
    let mut total = FrameTimes::default();
    for i in 0..cfg.frames {
        let (frame, times) = sim.frame(i);
        counts.add(&ClassCounts::of(frame.labels.as_raw()));
        let before_write = Instant::now();
        writer.write(frame)?;
        total.render_s += times.render_s;
        total.depth_s += times.depth_s;
        total.write_s += before_write.elapsed().as_secs_f64();
        progress(i + 1);
    }
    let per = |s: f64| 1e3 * s / cfg.frames.max(1) as f64;
    tracing::debug!(dir = %dir.display(), frames = cfg.frames, "sequence written");
    Ok(SequenceSummary {
        frames: cfg.frames,
        width: cfg.width,
        height: cfg.height,
        seed: cfg.seed,
        class_pixel_share: class_shares(&counts),
        seconds: start.elapsed().as_secs_f64(),
        ms_per_frame: MsPerFrame {
            render: per(total.render_s),
            depth: per(total.depth_s),
            write: per(total.write_s),
        },
        counts,
    })
}

/// What `generate-set` prints.
#[derive(Debug, Clone, Serialize)]
pub struct SetSummary {
    pub sequences: Vec<SequenceSummary>,
    pub frames: u64,
    pub class_pixel_share: BTreeMap<String, f64>,
    pub seconds: f64,
}

/// The seed of sequence `k` of a set made with `seed` (32 bits, so that JSON
/// readers that parse numbers as doubles keep it exact).
pub fn set_member_seed(seed: u64, k: u64) -> u64 {
    hash::hash(&[seed, k, 0x5E7]) >> 32
}

/// Writes `DIR/seq-000`, `seq-001`, ...: one room each, seeds by [`set_member_seed`].
pub fn generate_set(
    dir: &Path,
    sequences: u64,
    cfg: &SequenceConfig,
    force: bool,
    mut progress: impl FnMut(u64),
) -> SimResult<SetSummary> {
    let start = Instant::now();
    crate::writer::check_output_dir(dir, force)?;
    let mut out = Vec::new();
    let mut counts = ClassCounts::default();
    let mut done = 0;
    for k in 0..sequences {
        let member = SequenceConfig {
            seed: set_member_seed(cfg.seed, k),
            ..*cfg
        };
        let sub = dir.join(format!("seq-{k:03}"));
        let summary = generate_sequence(&sub, &member, force, |_| {
            done += 1;
            progress(done);
        })?;
        counts.add(&summary.counts);
        out.push(summary);
    }
    Ok(SetSummary {
        frames: sequences * cfg.frames,
        sequences: out,
        class_pixel_share: class_shares(&counts),
        seconds: start.elapsed().as_secs_f64(),
    })
}
