//! Continual learning with soft task boundaries (METHOD.md §3): the loss tracker that turns each
//! step's loss into a novelty score D_t, the magnitude regulariser scaled by D_t, the bounded
//! replay memory admitting samples with D_t > 1, and the strategies that combine them.

pub mod loss_tracker;
pub mod regularizer;
pub mod replay;
pub mod strategy;

pub use loss_tracker::LossTracker;
pub use regularizer::Regularizer;
pub use replay::ReplayStore;
pub use strategy::Method;
