//! Writing a TUM-layout dump: lossless PNGs and the list files, flushed per frame
//! so that a dump cut short by a crash still reads back up to its last frame. A
//! durable writer also fsyncs each frame's files (and their directories) before
//! `write` returns, so that a frame written is a frame kept through a power cut.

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
    durable: bool,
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
            durable: false,
        })
    }

    /// Appends to the dump at `dir` (its rgb.txt and depth.txt must exist): a run
    /// continued after a restart keeps what was written before.
    pub fn append(dir: impl AsRef<Path>) -> RgbdResult<Self> {
        let dir = dir.as_ref().to_path_buf();
        let open = |name: &str| {
            let p = dir.join(name);
            std::fs::OpenOptions::new()
                .append(true)
                .open(&p)
                .map(BufWriter::new)
                .map_err(|e| RgbdError::io(&p, e))
        };
        let (rgb_list, depth_list) = (open("rgb.txt")?, open("depth.txt")?);
        let p = dir.join("rgb.txt");
        let listed = std::fs::read_to_string(&p).map_err(|e| RgbdError::io(&p, e))?;
        let frames = listed
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
            .count();
        Ok(Self {
            dir,
            rgb_list,
            depth_list,
            groundtruth: None,
            frames,
            durable: false,
        })
    }

    /// fsync every frame's files before `write` returns (the cloud acknowledges a
    /// frame only once it is on disk).
    pub fn durable(mut self, on: bool) -> Self {
        self.durable = on;
        self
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
        if self.durable {
            self.sync()?;
        }
        self.frames += 1;
        Ok(())
    }

    /// The list files and the image directories to disk.
    pub fn sync(&mut self) -> RgbdResult<()> {
        for (list, name) in [(&self.rgb_list, "rgb.txt"), (&self.depth_list, "depth.txt")] {
            let p = self.dir.join(name);
            list.get_ref()
                .sync_data()
                .map_err(|e| RgbdError::io(&p, e))?;
        }
        for sub in ["rgb", "depth"] {
            let p = self.dir.join(sub);
            File::open(&p)
                .and_then(|d| d.sync_all())
                .map_err(|e| RgbdError::io(&p, e))?;
        }
        Ok(())
    }

    pub fn write_rgb(&mut self, stamp_ns: u64, rgb: &RgbImage) -> RgbdResult<()> {
        let stamp = format_seconds(stamp_ns);
        let rel = format!("rgb/{stamp}.png");
        write_png(
            &self.dir.join(&rel),
            DynamicImage::ImageRgb8(rgb.clone()),
            self.durable,
        )?;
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
            self.durable,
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

fn write_png(path: &Path, img: DynamicImage, sync: bool) -> RgbdResult<()> {
    let file = File::create(path).map_err(|e| RgbdError::io(path, e))?;
    let mut w = BufWriter::new(file);
    let encoder = PngEncoder::new_with_quality(&mut w, CompressionType::Fast, FilterType::Adaptive);
    img.write_with_encoder(encoder)
        .map_err(|e| RgbdError::Image {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?;
    let file = w
        .into_inner()
        .map_err(|e| RgbdError::io(path, e.into_error()))?;
    if sync {
        file.sync_data().map_err(|e| RgbdError::io(path, e))?;
    }
    Ok(())
}
