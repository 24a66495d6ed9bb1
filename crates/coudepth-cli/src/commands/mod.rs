//! One module per subcommand.

pub mod bench;
pub mod demo;
pub mod eval;
pub mod pretrain;
pub mod report;
pub mod synth;
