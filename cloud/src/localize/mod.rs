//! Localization: RGB-D tracking, keyframes, relocalization and
//! loop closure on decoded frames ([`tracker`]), trajectories as TUM files
//! ([`trajectory`]) and their evaluation against ground truth ([`evaluate`]).

pub mod camera;
pub mod descriptor_match;
pub mod evaluate;
pub mod features;
pub mod graph;
pub mod icp;
pub mod tracker;
pub mod trajectory;

pub use evaluate::{evaluate, TrajectoryError};
pub use tracker::{LoopMeasure, TrackOutput, TrackState, Tracker, TrackerConfig};
pub use trajectory::{read_tum, write_tum, StampedPose};
