//! The semantic octree, the map's data structure (the [`crate::fuse`] step writes
//! into it): OctoMap's structure and scan insertion (keys, ray casting, log-odds
//! occupancy, pruning) with a class distribution per occupied leaf, fused by Bayes' rule.
//!
//! - [`key`]: `VoxelKey`, coordinates ↔ keys; [`ray`]: `computeRayKeys`, and
//!   [`raycast`], the same for many rays at once, four per step.
//! - [`tree`]: `Octree<P: Payload>`, an arena octree; [`tree_update`]: its
//!   batched, sorted updates and pruning; [`occupancy`]: log-odds.
//! - [`update`] + [`keyset`]: phase one of insertion (which cells a scan
//!   updates); [`insert`]: `OccupancyOctree::insert_point_cloud`.
//! - [`semantic`]: class distributions and their fusion; [`semantic_map`]:
//!   `SemanticOctree::insert_scan`; [`palette`]: class colours.
//! - Output: [`io_ot`] (OctoMap `.ot`), [`io_ply`], [`render`] (top-down PNG),
//!   [`persist`] (save / load).
//! - `semlink-cloud bench-octree` (in `semlink-cloud-tools`) times it against liboctomap.

pub mod insert;
pub mod io_ot;
pub mod io_ply;
pub mod key;
pub mod keyset;
pub mod occupancy;
pub mod palette;
pub mod persist;
pub mod ray;
pub mod raycast;
pub mod render;
pub mod scan;
pub mod semantic;
pub mod semantic_map;
pub mod tree;
pub mod tree_update;
pub mod update;

#[cfg(test)]
mod test_rand;

pub use insert::OccupancyOctree;
pub use key::{KeyCoder, VoxelKey};
pub use occupancy::{Occupancy, OccupancyModel, OccupancyParams};
pub use palette::Palette;
pub use render::{RenderConfig, UpAxis};
pub use scan::{InsertConfig, InsertStats, LabelledScan};
pub use semantic::{FusionConfig, SemanticCell};
pub use semantic_map::{MapCheckpoint, SemanticMapConfig, SemanticOctree, VoxelInfo};
pub use tree::{Leaf, NodeId, Octree, Payload};
