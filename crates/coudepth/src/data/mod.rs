//! Data: samples, the synthetic world, image/depth I/O, on-disk layouts, streams and splits.

pub mod augment;
pub mod folder;
pub mod groups;
pub mod io;
pub mod kitti;
pub mod nyu;
pub mod sample;
pub mod sets;
pub mod splits;
pub mod stream;
pub mod synthetic;
pub mod tensor;
pub mod vkitti;

pub use sample::{DepthMap, Frame, Sample, StereoSample, VideoSample};
