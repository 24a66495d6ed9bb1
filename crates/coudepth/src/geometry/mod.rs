//! Cameras, rigid poses and image warps.
//!
//! Conventions (used everywhere in coudepth): camera frame x right, y down, z forward (OpenCV);
//! pixel (u, v) = (column, row) with pixel centres at integer coordinates; transforms are named
//! `target_from_source`.

pub mod camera;
pub mod pose;
pub mod warp;

pub use camera::Intrinsics;
pub use pose::Pose;
