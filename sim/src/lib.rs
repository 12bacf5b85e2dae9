//! Procedural RGB-D indoor scenes with semantic labels and ground-truth poses,
//! written as TUM-layout dumps that `semlink_rgbd::tum::TumDump` opens.
//!
//! Data path: [`scene`] (a seeded room: [`room`], [`layout`] and [`arrange`]
//! placing [`furniture`], [`person`]s and [`clutter`] built from [`builder`]
//! parts, textured by [`texture`], gathered in a [`bvh`] of [`geometry`]
//! primitives; the camera loop of [`path`], pointed by [`aim`]) → [`render`]
//! (ray casting through the [`camera`], tiles culled by [`cull`]: colour, depth,
//! labels) → [`depth_noise`] (Kinect-like depth) → [`writer`] (the dump,
//! [`labels`], [`classes`]); [`sequence`] runs it frame by frame. [`hash`] gives
//! the per-pixel randomness.
//!
//! Conventions: world z up, the room spanning `[0, x] × [0, y] × [0, height]`;
//! camera x right, y down, z forward; poses camera-to-world as TUM's.

pub mod aim;
pub mod arrange;
pub mod builder;
pub mod bvh;
pub mod camera;
pub mod classes;
pub mod clutter;
pub mod cull;
pub mod depth_noise;
pub mod error;
pub mod furniture;
pub mod geometry;
pub mod hash;
pub mod labels;
pub mod layout;
pub mod path;
pub mod person;
pub mod render;
pub mod room;
pub mod scene;
pub mod sequence;
pub mod shake;
pub mod texture;
pub mod writer;

pub use classes::{read_classes, ClassInfo, SimClass, UNLABELLED};
pub use error::{SimError, SimResult};
pub use labels::{read_label_png, LabelImage};

pub mod prelude {
    pub use crate::camera::{Camera, DEPTH_SCALE};
    pub use crate::classes::{read_classes, ClassInfo, SimClass, UNLABELLED};
    pub use crate::error::{SimError, SimResult};
    pub use crate::labels::{read_label_index, read_label_png, ClassCounts, LabelImage};
    pub use crate::scene::Scene;
    pub use crate::sequence::{
        generate_sequence, generate_set, stamp_ns, SequenceConfig, SequenceSummary, SetSummary,
        Simulator,
    };
    pub use crate::writer::{SimDumpWriter, SimFrame};
}
