//! TUM RGB-D dump layout: `rgb.txt`, `depth.txt` (and `groundtruth.txt`) listing
//! `timestamp filename` lines, with the images under `rgb/` and `depth/`.
//!
//! [`TumDump`] reads one, [`associate`] pairs colour with depth as TUM's
//! `associate.py` does, [`TumDumpWriter`] writes one.

mod associate;
mod camera;
mod index;
mod reader;
mod writer;

pub use associate::{associate, Association, DEFAULT_MAX_DIFF_NS};
pub use camera::{colour_camera_text, read_camera_file, CameraFile};
pub use index::{read_groundtruth, read_index, IndexEntry, PoseStamped};
pub use reader::{load_depth, load_rgb, TumDump};
pub use writer::TumDumpWriter;
