//! One module per subcommand.

pub mod bench;
pub mod demo;
pub mod eval;
pub mod online;
pub mod pretrain;
pub mod report;
pub mod run;
pub mod stream;
pub mod synth;
