//! Training: the Adam optimiser over a VarStore (state saveable exactly), checkpoints, the
//! stereo learner, and the pre-training loop.

pub mod adam;
pub mod checkpoint;
pub mod deploy;
pub mod learner;
pub mod online;
pub mod pretrain;

pub use adam::Adam;
pub use learner::{Learner, SfmLearner, StereoLearner};
