//! Training: the Adam optimiser over a VarStore (state saveable exactly), checkpoints, the
//! stereo learner, and the pre-training loop.

pub mod adam;
pub mod checkpoint;
pub mod deploy;
pub mod fused;
pub mod learner;
pub mod online;
pub mod pretrain;

pub use adam::Adam;
pub use learner::{Learner, SfmLearner, StereoLearner};

/// Opens a run's CSV log for appending. `keep = None` starts it afresh with `header`;
/// `keep = Some(n)` keeps the header and the first `n` rows of an existing log (rows written after
/// the state being resumed are redone, so they are dropped) and starts afresh when there is none.
pub(crate) fn open_csv(path: &std::path::Path, header: &str, keep: Option<usize>) -> crate::Result<std::fs::File> {
    use crate::Error;
    let kept = match keep {
        Some(n) if path.exists() => {
            let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
            text.lines().take(n.saturating_add(1)).map(|l| format!("{l}\n")).collect::<String>()
        }
        _ => String::new(),
    };
    let body = if kept.is_empty() { format!("{header}\n") } else { kept };
    std::fs::write(path, body).map_err(|e| Error::io(path, e))?;
    std::fs::OpenOptions::new().append(true).open(path).map_err(|e| Error::io(path, e))
}
