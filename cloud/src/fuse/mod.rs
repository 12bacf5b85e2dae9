//! The mapping step, labelled frames into the semantic map (the [`crate::octree`]):
//! [`scan`] back-projects a segmented frame, [`mapper`] inserts scans at their poses and
//! corrects the map after loop closure, [`accuracy`] scores a map against ground-truth
//! labels.

pub mod accuracy;
pub mod mapper;
pub mod scan;

pub use accuracy::{GroundTruthVoxels, MapAccuracy};
pub use mapper::{FramePose, MapUpdate, Mapper, MapperConfig};
pub use scan::CameraScan;
