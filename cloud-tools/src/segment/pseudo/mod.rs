//! `semlink-cloud pseudo-label`: geometric labels for real RGB-D frames that have
//! ground-truth poses (7-Scenes): the floor, table tops and walls from planes fitted
//! over the whole sequence in the world frame, everything else unlabelled. Writes a
//! labelled dump in the simulator's layout (depth registered to colour), which
//! `train-seg` takes beside the simulated ones. On a dump that already has labels
//! (the simulator's), it also reports how often the pseudo-labels agree with them.

mod label;
mod register;
mod scene;
mod surface;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;
use semlink_nn::segment::dataset::{label_index, load_label};
use semlink_rgbd::tum::{PoseStamped, TumDump};
use semlink_rgbd::RgbdFrame;
use semlink_sim::prelude::{SimDumpWriter, SimFrame};
use semlink_sim::{SimClass, UNLABELLED};
use serde::Serialize;

pub use label::label_frame;
pub use register::{shift_image, PixelShift, ShiftEstimator};
pub use scene::{fit_scene, SceneGeometry, WallPlane, WorldSurfel};
pub use surface::{surfels, Surfel};

use semlink_cloud::localize::trajectory::StampedPose;
use semlink_cloud::{CloudError, CloudResult};

#[derive(Debug, Clone, clap::Args)]
pub struct PseudoLabelArgs {
    /// A TUM-layout dump with groundtruth.txt and camera.txt (e.g. 7scenes_redkitchen_even).
    #[arg(long)]
    pub dump: PathBuf,
    /// Where the labelled dump goes (must be empty or absent unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Only the first N frames.
    #[arg(long)]
    pub frames: Option<usize>,
    /// The dump's depth is registered to colour already (TUM): no shift is estimated.
    #[arg(long)]
    pub registered: bool,
    #[arg(long)]
    pub force: bool,
    #[arg(long)]
    pub json: bool,
}

/// Pseudo-labels against the dump's own labels, per pseudo-labelled class.
#[derive(Debug, Clone, Serialize)]
pub struct ClassAgreement {
    pub class: String,
    /// Share of the pixels given this pseudo-label whose true label is the same.
    pub precision: f64,
    /// Share of the pixels truly of this class that got the pseudo-label.
    pub coverage: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct PseudoLabelReport {
    pub frames: usize,
    pub frames_without_pose: usize,
    pub scene: SceneGeometry,
    pub depth_to_colour_shift: PixelShift,
    /// Share of all pixels labelled floor / wall / table.
    pub labelled_share: Vec<(String, f64)>,
    pub agreement: Option<Vec<ClassAgreement>>,
    pub out: String,
    pub preview: String,
    pub seconds: f64,
}

impl PseudoLabelReport {
    pub fn table(&self) -> String {
        let mut s = format!(
            "{} frames pseudo-labelled in {:.0} s ({} without a pose, skipped) -> {}\n",
            self.frames, self.seconds, self.frames_without_pose, self.out
        );
        let up = self.scene.up;
        s.push_str(&format!(
            "up ({:.3}, {:.3}, {:.3}), floor {}, table tops {:?}, {} walls, depth->colour shift ({}, {}) px\n",
            up[0],
            up[1],
            up[2],
            self.scene
                .floor_height
                .map_or("not seen".into(), |f| format!("at {f:.3} m")),
            self.scene
                .table_heights
                .iter()
                .map(|t| format!("{t:.3} m"))
                .collect::<Vec<_>>(),
            self.scene.walls.len(),
            self.depth_to_colour_shift.dx,
            self.depth_to_colour_shift.dy
        ));
        for (class, share) in &self.labelled_share {
            s.push_str(&format!("  {class:<6} {:5.1} % of pixels\n", share * 100.0));
        }
        if let Some(agreement) = &self.agreement {
            s.push_str("against the dump's labels:\n  class   precision  coverage\n");
            for a in agreement {
                s.push_str(&format!(
                    "  {:<6} {:9.1} % {:8.1} %\n",
                    a.class,
                    a.precision * 100.0,
                    a.coverage * 100.0
                ));
            }
        }
        s.push_str(&format!("preview: {}\n", self.preview));
        s
    }
}

const PSEUDO_CLASSES: [SimClass; 3] = [SimClass::Floor, SimClass::Wall, SimClass::Table];
/// Surfels for the scene fit: every 8th pixel of every frame.
const FIT_STEP: u32 = 8;
const SHIFT_FRAMES: usize = 12;
const POSE_MAX_DIFF_NS: u64 = 20_000_000;
const CHUNK: usize = 16;

fn data_err(dir: &Path, e: impl std::fmt::Display) -> CloudError {
    CloudError::Internal(format!("{}: {e}", dir.display()))
}

/// The ground-truth pose nearest in time, within 20 ms.
fn pose_at(gt: &[PoseStamped], stamp_ns: u64) -> Option<Isometry3<f64>> {
    let i = gt.partition_point(|p| p.stamp_ns < stamp_ns);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|j| gt.get(j))
        .min_by_key(|p| p.stamp_ns.abs_diff(stamp_ns))
        .filter(|p| p.stamp_ns.abs_diff(stamp_ns) <= POSE_MAX_DIFF_NS)
        .map(|p| StampedPose::from(p).world_from_camera)
}

pub fn pseudo_label(args: &PseudoLabelArgs, progress: bool) -> CloudResult<PseudoLabelReport> {
    let started = std::time::Instant::now();
    let dump = TumDump::open(&args.dump).map_err(|e| data_err(&args.dump, e))?;
    let k = dump
        .intrinsics()
        .cloned()
        .ok_or_else(|| data_err(&args.dump, "no camera.txt: the intrinsics are needed"))?;
    let mut gt: Vec<PoseStamped> = dump
        .groundtruth()
        .ok_or_else(|| data_err(&args.dump, "no groundtruth.txt: the poses are needed"))?
        .to_vec();
    gt.sort_by_key(|p| p.stamp_ns);
    let n = args.frames.unwrap_or(usize::MAX).min(dump.len());
    if n == 0 {
        return Err(data_err(&args.dump, "the dump has no frames"));
    }
    let truth = args
        .dump
        .join(semlink_nn::segment::dataset::LABEL_INDEX)
        .exists()
        .then(|| label_index(&args.dump))
        .transpose()?;
    let bar = |len: usize, what: &str| {
        semlink_cloud::pipeline::replay::frame_bar(progress, len, what)
            .unwrap_or_else(indicatif::ProgressBar::hidden)
    };

    // Pass 1: the scene's planes from surfels of every frame, and the registration.
    let fit_bar = bar(n, "frames fitted");
    let mut samples = Vec::new();
    let mut centres = Vec::new();
    let mut camera_up = Vector3::zeros();
    let mut shift = ShiftEstimator::default();
    let shift_every = (n / SHIFT_FRAMES).max(1);
    let mut without_pose = 0;
    for chunk in (0..n).collect::<Vec<_>>().chunks(CHUNK) {
        let loaded: Vec<(usize, RgbdFrame, Option<Isometry3<f64>>)> = chunk
            .par_iter()
            .map(|&i| {
                let f = dump.load(i).map_err(|e| data_err(&args.dump, e))?;
                let pose = pose_at(&gt, f.rgb_stamp_ns);
                Ok((i, f, pose))
            })
            .collect::<CloudResult<_>>()?;
        for (i, frame, pose) in &loaded {
            fit_bar.inc(1);
            let Some(pose) = pose else {
                without_pose += 1;
                continue;
            };
            if i % shift_every == 0 {
                shift.add(&frame.rgb, &frame.depth);
            }
            centres.push(pose.translation.vector);
            camera_up += pose.rotation * Vector3::new(0.0, -1.0, 0.0);
            samples.extend(
                surfels(
                    &frame.depth,
                    &k,
                    FIT_STEP,
                    label::normal_reach(frame.width()),
                )
                .into_iter()
                .map(|s| WorldSurfel {
                    point: (pose * nalgebra::Point3::from(s.point)).coords,
                    normal: pose.rotation * s.normal,
                }),
            );
        }
    }
    fit_bar.finish_and_clear();
    if centres.is_empty() {
        return Err(data_err(
            &args.dump,
            "no frame has a ground-truth pose within 20 ms",
        ));
    }
    tracing::debug!(samples = samples.len(), ?camera_up, "fitting the scene");
    let scene = fit_scene(&samples, camera_up, &centres, 1);
    let shift = if args.registered {
        PixelShift::default()
    } else {
        shift.best()
    };
    tracing::info!(?scene, ?shift, "scene fitted");

    // Pass 2: label every frame and write the labelled dump.
    let mut writer = SimDumpWriter::create(
        &args.out,
        &k,
        args.force,
        &format!(
            "pseudo-labels (semlink-cloud pseudo-label) of {}",
            args.dump.display()
        ),
    )
    .map_err(|e| data_err(&args.out, e))?;
    let label_bar = bar(n, "frames labelled");
    let mut counts = [0u64; SimClass::COUNT];
    let mut pixels = 0u64;
    // [pseudo class][0: pseudo-labelled, 1: of which true, 2: truly of the class]
    let mut agree = [[0u64; 3]; SimClass::COUNT];
    let mut previews = Vec::new();
    let preview_every = (n / 4).max(1);
    let mut written = 0;
    for chunk in (0..n).collect::<Vec<_>>().chunks(CHUNK) {
        let labelled: Vec<Option<(usize, SimFrame, Option<image::GrayImage>)>> = chunk
            .par_iter()
            .map(|&i| {
                let f = dump.load(i).map_err(|e| data_err(&args.dump, e))?;
                let Some(pose) = pose_at(&gt, f.rgb_stamp_ns) else {
                    return Ok(None);
                };
                let labels = label_frame(&f.depth, &k, &pose, &scene, shift);
                let true_labels = match &truth {
                    Some(index) => Some(
                        index
                            .get(&f.rgb_stamp_ns)
                            .map(|file| load_label(&args.dump.join(file), f.width(), f.height()))
                            .transpose()?
                            .ok_or_else(|| {
                                data_err(&args.dump, format!("no label for {}", f.rgb_stamp_ns))
                            })?,
                    ),
                    None => None,
                };
                Ok(Some((
                    i,
                    SimFrame {
                        stamp_ns: f.rgb_stamp_ns,
                        depth: shift_image(&f.depth, shift, image::Luma([0])),
                        rgb: f.rgb,
                        labels,
                        world_from_camera: pose,
                    },
                    true_labels,
                )))
            })
            .collect::<CloudResult<_>>()?;
        for (i, frame, true_labels) in labelled.into_iter().flatten() {
            for p in frame.labels.pixels() {
                if p[0] != UNLABELLED {
                    counts[p[0] as usize] += 1;
                }
            }
            pixels += frame.labels.len() as u64;
            if let Some(t) = &true_labels {
                for (p, t) in frame.labels.pixels().zip(t.pixels()) {
                    let (p, t) = (p[0] as usize, t[0] as usize);
                    if p < SimClass::COUNT {
                        agree[p][0] += 1;
                        agree[p][1] += (p == t) as u64;
                    }
                    if t < SimClass::COUNT {
                        agree[t][2] += 1;
                    }
                }
            }
            if i % preview_every == 0 && previews.len() < 4 {
                previews.push(overlay(&frame.rgb, &frame.labels));
            }
            writer.write(frame).map_err(|e| data_err(&args.out, e))?;
            written += 1;
            label_bar.inc(1);
        }
    }
    label_bar.finish_and_clear();
    let preview = args.out.join("preview.png");
    write_preview(&previews, &preview)?;
    let share = |c: SimClass| counts[c.id() as usize] as f64 / pixels.max(1) as f64;
    Ok(PseudoLabelReport {
        frames: written,
        frames_without_pose: without_pose,
        scene,
        depth_to_colour_shift: shift,
        labelled_share: PSEUDO_CLASSES
            .iter()
            .map(|&c| (c.name().to_string(), share(c)))
            .collect(),
        agreement: truth.map(|_| {
            PSEUDO_CLASSES
                .iter()
                .map(|&c| {
                    let [labelled, right, truly] = agree[c.id() as usize];
                    ClassAgreement {
                        class: c.name().into(),
                        precision: right as f64 / labelled.max(1) as f64,
                        coverage: right as f64 / truly.max(1) as f64,
                    }
                })
                .collect()
        }),
        out: args.out.display().to_string(),
        preview: preview.display().to_string(),
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The frame with its labelled pixels tinted in the class colours.
fn overlay(rgb: &image::RgbImage, labels: &image::GrayImage) -> image::RgbImage {
    image::RgbImage::from_fn(rgb.width(), rgb.height(), |u, v| {
        let p = rgb.get_pixel(u, v).0;
        let l = labels.get_pixel(u, v)[0];
        match SimClass::ALL.get(l as usize) {
            Some(c) => {
                let col = c.display_rgb();
                image::Rgb(std::array::from_fn(|i| {
                    ((p[i] as u16 * 2 + col[i] as u16 * 3) / 5) as u8
                }))
            }
            None => image::Rgb(p.map(|x| x / 2)),
        }
    })
}

/// Up to four overlays in a 2x2 grid at half size.
fn write_preview(tiles: &[image::RgbImage], path: &Path) -> CloudResult<()> {
    let Some(first) = tiles.first() else {
        return Ok(());
    };
    let (w, h) = (first.width() / 2, first.height() / 2);
    let mut grid = image::RgbImage::new(w * 2, h * tiles.len().div_ceil(2) as u32);
    for (i, t) in tiles.iter().enumerate() {
        let small = image::imageops::resize(t, w, h, image::imageops::FilterType::Triangle);
        image::imageops::replace(
            &mut grid,
            &small,
            (i as i64 % 2) * w as i64,
            (i as i64 / 2) * h as i64,
        );
    }
    grid.save(path).map_err(|e| data_err(path, e))
}
