//! Colour images for training and testing the codec: every JPEG/PNG under the given
//! directories, as u8 `[3, H, W]` tensors, large photos scaled down so that their short
//! side is at most 480 px (the camera's scale).

use std::path::{Path, PathBuf};

use image::imageops::FilterType;
use tch::Tensor;

use crate::segment::input::rgb_u8_tensor;
use crate::{NnError, NnResult};

const MAX_SHORT_SIDE: u32 = 480;

#[derive(Debug)]
pub struct ImageSet {
    pub images: Vec<Tensor>,
    pub files: Vec<PathBuf>,
}

fn is_image(p: &Path) -> bool {
    matches!(
        p.extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref(),
        Some("jpg" | "jpeg" | "png")
    )
}

/// Image files under `dir`, sorted, recursively. A TUM-layout dump (a run the
/// cloud recorded: `rgb.txt` beside `rgb/` and `depth/`) gives its colour
/// frames only, never its 16-bit depth PNGs.
pub fn image_files(dir: &Path) -> NnResult<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(mut d) = stack.pop() {
        if d.join("rgb.txt").is_file() && d.join("rgb").is_dir() {
            d = d.join("rgb");
        }
        let entries = std::fs::read_dir(&d).map_err(|e| NnError::io(&d, e))?;
        for e in entries {
            let p = e.map_err(|e| NnError::io(&d, e))?.path();
            if p.is_dir() {
                stack.push(p);
            } else if is_image(&p) {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

impl ImageSet {
    pub fn len(&self) -> usize {
        self.images.len()
    }

    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// Loads `files`; images smaller than `min_side` are skipped (they cannot be cropped).
    pub fn load(
        files: &[PathBuf],
        min_side: u32,
        progress: &indicatif::ProgressBar,
    ) -> NnResult<Self> {
        let mut images = Vec::new();
        let mut kept = Vec::new();
        progress.set_length(files.len() as u64);
        for f in files {
            progress.inc(1);
            let img = image::open(f)
                .map_err(|e| NnError::invalid(f, format!("cannot decode image: {e}")))?
                .to_rgb8();
            let short = img.width().min(img.height());
            let img = if short > MAX_SHORT_SIDE {
                let s = MAX_SHORT_SIDE as f64 / short as f64;
                image::imageops::resize(
                    &img,
                    (img.width() as f64 * s).round() as u32,
                    (img.height() as f64 * s).round() as u32,
                    FilterType::Triangle,
                )
            } else {
                img
            };
            if img.width().min(img.height()) < min_side {
                continue;
            }
            images.push(rgb_u8_tensor(&img));
            kept.push(f.clone());
        }
        if images.is_empty() {
            return Err(NnError::Data(format!(
                "no usable images (JPEG/PNG, at least {min_side} px) in {} files",
                files.len()
            )));
        }
        Ok(Self {
            images,
            files: kept,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recorded_run_gives_its_colour_frames_not_its_depth() {
        let tmp = tempfile::tempdir().expect("tmp");
        let run = tmp.path().join("robot/run-1");
        for sub in ["rgb", "depth"] {
            std::fs::create_dir_all(run.join(sub)).expect("mkdir");
            std::fs::write(run.join(sub).join("1.png"), b"png").expect("write");
        }
        std::fs::write(run.join("rgb.txt"), "1 rgb/1.png\n").expect("write");
        let photos = tmp.path().join("photos");
        std::fs::create_dir_all(&photos).expect("mkdir");
        std::fs::write(photos.join("a.jpg"), b"jpg").expect("write");
        let files = image_files(tmp.path()).expect("files");
        assert_eq!(files, vec![photos.join("a.jpg"), run.join("rgb/1.png")]);
    }
}
