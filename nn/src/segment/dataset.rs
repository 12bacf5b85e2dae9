//! Labelled RGB-D frames for training and evaluation: dumps that carry `label.txt` (the
//! simulator's), loaded into memory at one resolution.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use image::imageops::FilterType;
use semlink_rgbd::tum::TumDump;
use tch::{Kind, Tensor};

use super::input::{depth_tensor, rgb_u8_tensor};
use crate::classes::ClassList;
use crate::{NnError, NnResult};

pub use semlink_rgbd::labels::LABEL_LIST as LABEL_INDEX;
pub const CLASSES_FILE: &str = "classes.txt";

/// Frames of one or more labelled dumps: `rgb` u8 `[N, 3, H, W]`, `depth` half `[N, 1, H, W]`
/// (metres / 5), `labels` u8 `[N, H, W]`.
#[derive(Debug)]
pub struct LabelledFrames {
    pub rgb: Tensor,
    pub depth: Tensor,
    pub labels: Tensor,
    pub classes: ClassList,
    pub sources: Vec<PathBuf>,
}

impl LabelledFrames {
    pub fn len(&self) -> usize {
        self.rgb.size()[0] as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Every `stride`-th frame of each dump (`dirs`), resized to `width` x `height`; all
    /// dumps must have the same class list.
    pub fn load(
        dirs: &[PathBuf],
        stride: usize,
        width: u32,
        height: u32,
        progress: &indicatif::ProgressBar,
    ) -> NnResult<Self> {
        let mut classes: Option<ClassList> = None;
        let (mut rgb, mut depth, mut labels) = (Vec::new(), Vec::new(), Vec::new());
        for dir in dirs {
            let list = ClassList::read(&dir.join(CLASSES_FILE))?;
            match &classes {
                Some(c) if *c != list => {
                    return Err(NnError::invalid(
                        dir,
                        "its classes.txt differs from the first dump's",
                    ))
                }
                _ => classes = Some(list),
            }
            let dump = TumDump::open(dir).map_err(|e| NnError::Data(e.to_string()))?;
            let scale = dump
                .intrinsics()
                .map(|k| k.depth_scale as f32)
                .unwrap_or(5000.0);
            let label_files = label_index(dir)?;
            progress
                .set_length(progress.length().unwrap_or(0) + dump.len().div_ceil(stride) as u64);
            for i in (0..dump.len()).step_by(stride.max(1)) {
                let frame = dump.load(i).map_err(|e| NnError::Data(e.to_string()))?;
                let file = label_files.get(&frame.rgb_stamp_ns).ok_or_else(|| {
                    NnError::invalid(
                        dir,
                        format!("no label for rgb stamp {} ns", frame.rgb_stamp_ns),
                    )
                })?;
                let label = load_label(&dir.join(file), frame.width(), frame.height())?;
                let rgb_small =
                    image::imageops::resize(&frame.rgb, width, height, FilterType::Triangle);
                // Nearest for depth and labels: no blending across edges or with holes.
                let depth_small =
                    image::imageops::resize(&frame.depth, width, height, FilterType::Nearest);
                let label_small =
                    image::imageops::resize(&label, width, height, FilterType::Nearest);
                rgb.push(rgb_u8_tensor(&rgb_small));
                depth.push(depth_tensor(&depth_small, scale).to_kind(Kind::Half));
                labels.push(
                    Tensor::from_slice(label_small.as_raw()).view([height as i64, width as i64]),
                );
                progress.inc(1);
            }
        }
        let classes = classes.ok_or_else(|| NnError::Data("no labelled dumps given".into()))?;
        if rgb.is_empty() {
            return Err(NnError::Data("the labelled dumps hold no frames".into()));
        }
        Ok(Self {
            rgb: Tensor::stack(&rgb, 0),
            depth: Tensor::stack(&depth, 0),
            labels: Tensor::stack(&labels, 0),
            classes,
            sources: dirs.to_vec(),
        })
    }

    /// Share of labelled pixels per class.
    pub fn class_frequencies(&self) -> Vec<f64> {
        let n = self.classes.len() as i64;
        let flat = self.labels.flatten(0, -1).to_kind(Kind::Int64);
        let valid = flat.lt(n);
        let counts = flat.masked_select(&valid).bincount::<Tensor>(None, n);
        let counts = Vec::<i64>::try_from(counts).unwrap_or_default();
        let total: i64 = counts.iter().sum::<i64>().max(1);
        counts.iter().map(|&c| c as f64 / total as f64).collect()
    }
}

/// `label.txt` (stamp → file), as `rgb.txt`.
pub fn label_index(dir: &Path) -> NnResult<HashMap<u64, PathBuf>> {
    let path = dir.join(LABEL_INDEX);
    if !path.exists() {
        return Err(NnError::invalid(
            dir,
            "no label.txt: not a labelled dump (semlink-sim writes them)",
        ));
    }
    Ok(semlink_rgbd::labels::read_label_index(dir)
        .map_err(|e| NnError::Data(e.to_string()))?
        .into_iter()
        .map(|e| (e.stamp_ns, e.file))
        .collect())
}

/// An 8-bit label PNG of the frame's size (class id per pixel, 255 = unlabelled).
pub fn load_label(path: &Path, width: u32, height: u32) -> NnResult<image::GrayImage> {
    let img = image::open(path).map_err(|e| NnError::invalid(path, e.to_string()))?;
    let img = match img {
        image::DynamicImage::ImageLuma8(g) => g,
        other => {
            return Err(NnError::invalid(
                path,
                format!("label PNG must be 8-bit grey, is {:?}", other.color()),
            ))
        }
    };
    if img.dimensions() != (width, height) {
        return Err(NnError::invalid(
            path,
            format!("label is {:?}, frame is {width}x{height}", img.dimensions()),
        ));
    }
    Ok(img)
}
