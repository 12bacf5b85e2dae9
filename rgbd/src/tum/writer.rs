//! Writing a TUM-layout dump: lossless PNGs and the list files, flushed per frame
//! so that a dump cut short by a crash still reads back up to its last frame.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{DynamicImage, RgbImage};
use semlink_proto::Intrinsics;

use super::camera::camera_file_text;
use super::PoseStamped;
use crate::frame::{DepthImage, RgbdFrame};
use crate::stamp::format_seconds;
use crate::{RgbdError, RgbdResult};

pub struct TumDumpWriter {
    dir: PathBuf,
    rgb_list: BufWriter<File>,
    depth_list: BufWriter<File>,
    groundtruth: Option<BufWriter<File>>,
    frames: usize,
}

impl TumDumpWriter {
    /// Creates (or truncates) the dump at `dir`. `source` goes into the list headers.
    pub fn create(
        dir: impl AsRef<Path>,
        intrinsics: Option<&Intrinsics>,
        source: &str,
    ) -> RgbdResult<Self> {
        let dir = dir.as_ref().to_path_buf();
        for sub in ["rgb", "depth"] {
            let p = dir.join(sub);
            std::fs::create_dir_all(&p).map_err(|e| RgbdError::io(&p, e))?;
        }
        if let Some(k) = intrinsics {
            let p = dir.join("camera.txt");
            std::fs::write(&p, camera_file_text(k)).map_err(|e| RgbdError::io(&p, e))?;
        }
        let source = source.replace('\n', " ");
        let rgb_list = list_file(
            &dir.join("rgb.txt"),
            &format!("# color images\n# file: '{source}'\n# timestamp filename\n"),
        )?;
        let depth_list = list_file(
            &dir.join("depth.txt"),
            &format!("# depth maps\n# file: '{source}'\n# timestamp filename\n"),
        )?;
        Ok(Self {
            dir,
            rgb_list,
            depth_list,
            groundtruth: None,
            frames: 0,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn frames_written(&self) -> usize {
        self.frames
    }

    pub fn write(&mut self, frame: &RgbdFrame) -> RgbdResult<()> {
        self.write_rgb(frame.rgb_stamp_ns, &frame.rgb)?;
        self.write_depth(frame.depth_stamp_ns, &frame.depth)?;
        self.frames += 1;
        Ok(())
    }

    pub fn write_rgb(&mut self, stamp_ns: u64, rgb: &RgbImage) -> RgbdResult<()> {
        let stamp = format_seconds(stamp_ns);
        let rel = format!("rgb/{stamp}.png");
        write_png(&self.dir.join(&rel), DynamicImage::ImageRgb8(rgb.clone()))?;
        append_line(
            &mut self.rgb_list,
            &self.dir.join("rgb.txt"),
            &format!("{stamp} {rel}\n"),
        )
    }

    pub fn write_depth(&mut self, stamp_ns: u64, depth: &DepthImage) -> RgbdResult<()> {
        let stamp = format_seconds(stamp_ns);
        let rel = format!("depth/{stamp}.png");
        write_png(
            &self.dir.join(&rel),
            DynamicImage::ImageLuma16(depth.clone()),
        )?;
        append_line(
            &mut self.depth_list,
            &self.dir.join("depth.txt"),
            &format!("{stamp} {rel}\n"),
        )
    }

    pub fn write_pose(&mut self, pose: &PoseStamped) -> RgbdResult<()> {
        let path = self.dir.join("groundtruth.txt");
        if self.groundtruth.is_none() {
            self.groundtruth = Some(list_file(
                &path,
                "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n",
            )?);
        }
        let [tx, ty, tz] = pose.translation;
        let [qx, qy, qz, qw] = pose.quaternion_xyzw;
        let line = format!(
            "{} {tx} {ty} {tz} {qx} {qy} {qz} {qw}\n",
            format_seconds(pose.stamp_ns)
        );
        match self.groundtruth.as_mut() {
            Some(w) => append_line(w, &path, &line),
            None => Ok(()),
        }
    }
}

fn list_file(path: &Path, header: &str) -> RgbdResult<BufWriter<File>> {
    let file = File::create(path).map_err(|e| RgbdError::io(path, e))?;
    let mut w = BufWriter::new(file);
    append_line(&mut w, path, header)?;
    Ok(w)
}

fn append_line(w: &mut BufWriter<File>, path: &Path, line: &str) -> RgbdResult<()> {
    w.write_all(line.as_bytes())
        .and_then(|()| w.flush())
        .map_err(|e| RgbdError::io(path, e))
}

fn write_png(path: &Path, img: DynamicImage) -> RgbdResult<()> {
    let file = File::create(path).map_err(|e| RgbdError::io(path, e))?;
    let encoder = PngEncoder::new_with_quality(
        BufWriter::new(file),
        CompressionType::Fast,
        FilterType::Adaptive,
    );
    img.write_with_encoder(encoder)
        .map_err(|e| RgbdError::Image {
            path: path.to_path_buf(),
            why: e.to_string(),
        })
}
