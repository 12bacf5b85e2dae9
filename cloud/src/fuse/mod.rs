//! Fusion of labelled frames into the semantic map: [`scan`] back-projects a segmented frame,
//! [`mapper`] inserts scans at their poses and rebuilds after loop closure, [`accuracy`]
//! scores a map against ground-truth labels.

pub mod accuracy;
pub mod mapper;
pub mod scan;

pub use accuracy::{GroundTruthVoxels, MapAccuracy};
pub use mapper::{FramePose, MapUpdate, Mapper, MapperConfig};
pub use scan::CameraScan;
