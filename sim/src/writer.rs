//! Writing a simulated sequence: the TUM-layout dump (rgb/, depth/, rgb.txt,
//! depth.txt, camera.txt, groundtruth.txt, by `semlink_rgbd`'s writer) plus
//! label/ + label.txt, classes.txt and objects.txt.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use image::RgbImage;
use nalgebra::Isometry3;
use semlink_proto::Intrinsics;
use semlink_rgbd::stamp::format_seconds;
use semlink_rgbd::tum::{PoseStamped, TumDumpWriter};
use semlink_rgbd::{DepthImage, RgbdFrame};

use crate::builder::SceneObject;
use crate::classes::classes_file_text;
use crate::labels::{write_label_png, LabelImage, LABEL_DIR, LABEL_LIST};
use crate::{SimError, SimResult};

/// One rendered frame with its ground truth.
#[derive(Debug, Clone)]
pub struct SimFrame {
    pub stamp_ns: u64,
    pub rgb: RgbImage,
    pub depth: DepthImage,
    pub labels: LabelImage,
    pub world_from_camera: Isometry3<f64>,
}

pub struct SimDumpWriter {
    dir: PathBuf,
    tum: TumDumpWriter,
    label_list: BufWriter<File>,
}

/// Refuses an output directory that exists and is not empty, unless `force`.
pub fn check_output_dir(dir: &Path, force: bool) -> SimResult<()> {
    if !dir.exists() {
        return Ok(());
    }
    let mut entries = std::fs::read_dir(dir).map_err(|e| SimError::io(dir, e))?;
    if entries.next().is_some() && !force {
        return Err(SimError::NotEmpty {
            path: dir.to_path_buf(),
        });
    }
    Ok(())
}

impl SimDumpWriter {
    /// Creates the dump at `dir` (see [`check_output_dir`]); `source` goes into the list headers.
    pub fn create(
        dir: &Path,
        intrinsics: &Intrinsics,
        force: bool,
        source: &str,
    ) -> SimResult<Self> {
        check_output_dir(dir, force)?;
        let tum = TumDumpWriter::create(dir, Some(intrinsics), source)?;
        let classes = dir.join("classes.txt");
        std::fs::write(&classes, classes_file_text()).map_err(|e| SimError::io(&classes, e))?;
        let labels = dir.join(LABEL_DIR);
        std::fs::create_dir_all(&labels).map_err(|e| SimError::io(&labels, e))?;
        let list = dir.join(LABEL_LIST);
        let file = File::create(&list).map_err(|e| SimError::io(&list, e))?;
        let mut label_list = BufWriter::new(file);
        let header = format!(
            "# semantic labels (8-bit class ids, 255 = none; see classes.txt)\n# file: '{}'\n# timestamp filename\n",
            source.replace('\n', " ")
        );
        append(&mut label_list, &list, &header)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            tum,
            label_list,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn write(&mut self, frame: SimFrame) -> SimResult<()> {
        let stamp = format_seconds(frame.stamp_ns);
        let rel = format!("{LABEL_DIR}/{stamp}.png");
        write_label_png(&self.dir.join(&rel), &frame.labels)?;
        let pose = pose_stamped(frame.stamp_ns, &frame.world_from_camera);
        self.tum.write(&RgbdFrame {
            rgb_stamp_ns: frame.stamp_ns,
            depth_stamp_ns: frame.stamp_ns,
            rgb: frame.rgb,
            depth: frame.depth,
        })?;
        self.tum.write_pose(&pose)?;
        let list = self.dir.join(LABEL_LIST);
        append(&mut self.label_list, &list, &format!("{stamp} {rel}\n"))
    }

    /// `objects.txt`: one world-aligned box per object, for map evaluation.
    pub fn write_objects(&self, objects: &[SceneObject]) -> SimResult<()> {
        let mut s = String::from(
            "# objects: class_id class_name min_x min_y min_z max_x max_y max_z (world frame, m)\n",
        );
        for o in objects {
            let (a, b) = (o.aabb.min, o.aabb.max);
            s.push_str(&format!(
                "{} {} {:.4} {:.4} {:.4} {:.4} {:.4} {:.4}\n",
                o.class.id(),
                o.class.name(),
                a.x,
                a.y,
                a.z,
                b.x,
                b.y,
                b.z
            ));
        }
        let path = self.dir.join("objects.txt");
        std::fs::write(&path, s).map_err(|e| SimError::io(&path, e))
    }
}

/// TUM ground truth: camera-to-world translation and quaternion (x y z w).
pub fn pose_stamped(stamp_ns: u64, world_from_camera: &Isometry3<f64>) -> PoseStamped {
    let t = world_from_camera.translation.vector;
    let q = world_from_camera.rotation.coords;
    // Print precision is enough; rounding keeps the files short and stable.
    let r = |x: f64| (x * 1e9).round() / 1e9;
    PoseStamped {
        stamp_ns,
        translation: [r(t.x), r(t.y), r(t.z)],
        quaternion_xyzw: [r(q.x), r(q.y), r(q.z), r(q.w)],
    }
}

fn append(w: &mut BufWriter<File>, path: &Path, line: &str) -> SimResult<()> {
    w.write_all(line.as_bytes())
        .and_then(|()| w.flush())
        .map_err(|e| SimError::io(path, e))
}
