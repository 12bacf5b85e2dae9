//! Reading a TUM-layout dump.

use std::path::{Path, PathBuf};

use image::{DynamicImage, RgbImage};
use semlink_proto::Intrinsics;

use super::{associate, read_camera_file, read_groundtruth, read_index};
use super::{Association, IndexEntry, PoseStamped, DEFAULT_MAX_DIFF_NS};
use crate::frame::{check_depth_matches, DepthImage, RgbdFrame};
use crate::registration::ColourCamera;
use crate::{RgbdError, RgbdResult};

/// An opened dump: lists parsed, colour and depth associated, every associated
/// image file checked to exist (so a broken dump fails at open, naming the file,
/// rather than half-way through a stream). Images load lazily.
#[derive(Debug, Clone)]
pub struct TumDump {
    dir: PathBuf,
    rgb: Vec<IndexEntry>,
    depth: Vec<IndexEntry>,
    pairs: Vec<Association>,
    groundtruth: Option<Vec<PoseStamped>>,
    intrinsics: Option<Intrinsics>,
    /// Where depth is not registered to colour: each frame's colour is registered
    /// to its depth as it loads.
    colour_camera: Option<ColourCamera>,
}

impl TumDump {
    pub fn open(dir: impl AsRef<Path>) -> RgbdResult<Self> {
        Self::open_with_max_diff(dir, DEFAULT_MAX_DIFF_NS)
    }

    pub fn open_with_max_diff(dir: impl AsRef<Path>, max_diff_ns: u64) -> RgbdResult<Self> {
        let dir = dir.as_ref().to_path_buf();
        if !dir.is_dir() {
            return Err(RgbdError::io(
                &dir,
                std::io::Error::new(std::io::ErrorKind::NotFound, "dump directory not found"),
            ));
        }
        let rgb_list = dir.join("rgb.txt");
        let rgb = read_index(&rgb_list)?;
        let depth = read_index(&dir.join("depth.txt"))?;
        let gt_path = dir.join("groundtruth.txt");
        let groundtruth = gt_path
            .is_file()
            .then(|| read_groundtruth(&gt_path))
            .transpose()?;
        let camera = dir.join("camera.txt");
        let (intrinsics, colour_camera) = if camera.is_file() {
            let file = read_camera_file(&camera)?;
            (Some(file.intrinsics), file.colour)
        } else {
            (known_camera_from_header(&rgb_list), None)
        };
        let pairs = associate(&rgb, &depth, max_diff_ns);
        for pair in &pairs {
            for file in [&rgb[pair.rgb].file, &depth[pair.depth].file] {
                let path = dir.join(file);
                if !path.is_file() {
                    return Err(RgbdError::io(
                        path,
                        std::io::Error::new(
                            std::io::ErrorKind::NotFound,
                            "listed image is missing",
                        ),
                    ));
                }
            }
        }
        Ok(Self {
            dir,
            rgb,
            depth,
            pairs,
            groundtruth,
            intrinsics,
            colour_camera,
        })
    }

    /// Reads the camera from `path` instead of the dump's own `camera.txt`.
    pub fn with_camera_file(self, path: &Path) -> RgbdResult<Self> {
        let file = read_camera_file(path)?;
        Ok(Self {
            intrinsics: Some(file.intrinsics),
            colour_camera: file.colour,
            ..self
        })
    }

    /// The colour camera frames are registered from (`None`: depth is registered).
    pub fn colour_camera(&self) -> Option<&ColourCamera> {
        self.colour_camera.as_ref()
    }

    /// Registers every frame loaded from now on by `colour` (`None`: no longer).
    pub fn set_colour_camera(&mut self, colour: Option<ColourCamera>) {
        self.colour_camera = colour;
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Number of associated colour–depth pairs.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    pub fn associations(&self) -> &[Association] {
        &self.pairs
    }

    pub fn rgb_entries(&self) -> &[IndexEntry] {
        &self.rgb
    }

    pub fn depth_entries(&self) -> &[IndexEntry] {
        &self.depth
    }

    /// `(rgb_stamp_ns, depth_stamp_ns)` of each associated pair, in colour-time order.
    pub fn associated_stamps(&self) -> Vec<(u64, u64)> {
        self.pairs
            .iter()
            .map(|a| (self.rgb[a.rgb].stamp_ns, self.depth[a.depth].stamp_ns))
            .collect()
    }

    pub fn groundtruth(&self) -> Option<&[PoseStamped]> {
        self.groundtruth.as_deref()
    }

    /// From `camera.txt`, or recognised from the `rgb.txt` header of a TUM sequence.
    pub fn intrinsics(&self) -> Option<&Intrinsics> {
        self.intrinsics.as_ref()
    }

    /// Loads the `i`-th associated pair.
    pub fn load(&self, i: usize) -> RgbdResult<RgbdFrame> {
        let pair = self.pairs.get(i).ok_or_else(|| {
            RgbdError::Unsupported(format!("frame {i} out of range ({} frames)", self.len()))
        })?;
        let (r, d) = (&self.rgb[pair.rgb], &self.depth[pair.depth]);
        let rgb_path = self.dir.join(&r.file);
        let depth_path = self.dir.join(&d.file);
        let rgb = load_rgb(&rgb_path)?;
        let depth = load_depth(&depth_path)?;
        check_depth_matches(&rgb, &depth)?;
        let rgb = match (&self.colour_camera, &self.intrinsics) {
            (Some(colour), Some(k)) => colour.register_to_depth(&rgb, &depth, k)?,
            _ => rgb,
        };
        Ok(RgbdFrame {
            rgb_stamp_ns: r.stamp_ns,
            depth_stamp_ns: d.stamp_ns,
            rgb,
            depth,
        })
    }

    pub fn frames(&self) -> impl Iterator<Item = RgbdResult<RgbdFrame>> + '_ {
        (0..self.len()).map(|i| self.load(i))
    }
}

/// TUM sequences name their bag in the `rgb.txt` header (`# file:
/// 'rgbd_dataset_freiburg2_xyz.bag'`); each freiburg camera's intrinsics are
/// the ones TUM publishes for it.
fn known_camera_from_header(rgb_list: &Path) -> Option<Intrinsics> {
    let text = std::fs::read_to_string(rgb_list).ok()?;
    let header: String = text
        .lines()
        .take_while(|l| l.starts_with('#'))
        .collect::<Vec<_>>()
        .join("\n");
    [
        ("freiburg1", Intrinsics::tum_freiburg1 as fn() -> Intrinsics),
        ("freiburg2", Intrinsics::tum_freiburg2),
        ("freiburg3", Intrinsics::tum_freiburg3),
    ]
    .into_iter()
    .find(|(name, _)| header.contains(name))
    .map(|(_, camera)| camera())
}

/// 8-bit colour: PNG (RGB or RGBA) or JPEG.
pub fn load_rgb(path: &Path) -> RgbdResult<RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| RgbdError::io(path, e))?;
    if bytes.starts_with(&[0xFF, 0xD8]) {
        return crate::color::decode_jpeg(&bytes).map_err(|e| RgbdError::Image {
            path: path.to_path_buf(),
            why: e.to_string(),
        });
    }
    match decode_image(path, &bytes)? {
        DynamicImage::ImageRgb8(img) => Ok(img),
        DynamicImage::ImageRgba8(img) => Ok(DynamicImage::ImageRgba8(img).to_rgb8()),
        other => Err(RgbdError::PixelFormat {
            path: path.to_path_buf(),
            expected: "8-bit RGB colour image",
            found: format!("{:?}", other.color()),
        }),
    }
}

/// 16-bit greyscale PNG depth.
pub fn load_depth(path: &Path) -> RgbdResult<DepthImage> {
    let bytes = std::fs::read(path).map_err(|e| RgbdError::io(path, e))?;
    match decode_image(path, &bytes)? {
        DynamicImage::ImageLuma16(img) => Ok(img),
        other => Err(RgbdError::PixelFormat {
            path: path.to_path_buf(),
            expected: "16-bit greyscale depth PNG",
            found: format!("{:?}", other.color()),
        }),
    }
}

fn decode_image(path: &Path, bytes: &[u8]) -> RgbdResult<DynamicImage> {
    image::load_from_memory(bytes).map_err(|e| RgbdError::Image {
        path: path.to_path_buf(),
        why: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_freiburg_camera_is_recognised_from_its_bag_name() {
        let dir = tempfile::tempdir().unwrap();
        let list = dir.path().join("rgb.txt");
        let with_bag = |bag: &str| {
            let text =
                format!("# color images\n# file: '{bag}'\n# timestamp filename\n1.0 rgb/1.png\n");
            std::fs::write(&list, text).unwrap();
            known_camera_from_header(&list)
        };
        let fr1 = with_bag("rgbd_dataset_freiburg1_rpy.bag").expect("fr1");
        assert_eq!(fr1, Intrinsics::tum_freiburg1());
        assert!(fr1.rolling_shutter_s > 0.0, "a Kinect v1 rolls");
        let fr2 = with_bag("rgbd_dataset_freiburg2_xyz.bag").expect("fr2");
        assert_eq!((fr2.fx, fr2.cy), (520.9, 249.7));
        assert_eq!(fr2.rolling_shutter_s, fr1.rolling_shutter_s);
        let fr3 = with_bag("rgbd_dataset_freiburg3_long_office_household.bag").expect("fr3");
        assert_eq!((fr3.fx, fr3.distortion.len()), (535.4, 0));
        assert!(with_bag("my_robot.bag").is_none());
    }
}
