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

/// Opens a run's CSV log: truncated with `header` when `fresh`, else appended to.
pub(crate) fn open_csv(path: &std::path::Path, fresh: bool, header: &str) -> crate::Result<std::fs::File> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(!fresh)
        .write(true)
        .truncate(fresh)
        .open(path)
        .map_err(|e| crate::Error::io(path, e))?;
    if fresh {
        writeln!(f, "{header}").map_err(|e| crate::Error::io(path, e))?;
    }
    Ok(f)
}
