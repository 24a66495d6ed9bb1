//! coudepth: continual, online, self-supervised depth estimation (Khan, "Towards Continual,
//! Online, Self-Supervised Depth"), on libtorch through tch.
//!
//! Data flows one way: [`data`] (stream → sample) → [`model`] (networks) → [`loss`] →
//! continual step → optimiser ([`train`]); [`eval`] measures, [`report`] writes tables and images.
#![deny(missing_docs)]

pub mod config;
pub mod continual;
pub mod data;
pub mod deploy;
pub mod device;
pub mod error;
pub mod eval;
pub mod experiment;
pub mod geometry;
pub mod lock;
pub mod loss;
pub mod model;
pub mod report;
pub mod rng;
pub mod stats;
pub mod train;

pub use config::{Config, Mode};
pub use error::{Error, Result};
