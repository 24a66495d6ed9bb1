//! Training: the Adam optimiser over a VarStore (state saveable exactly), checkpoints, the
//! stereo learner, and the pre-training loop.

pub mod adam;
pub mod calibrate;
pub mod checkpoint;
pub(crate) mod fused;
pub mod learner;
pub mod online;
pub mod pretrain;
pub mod run_dir;
pub mod shipped;
pub mod step;

pub use adam::Adam;
pub use learner::{Learner, SfmLearner, StereoLearner};
pub use run_dir::RunDir;

/// Opens a run's CSV log for appending. `keep = None` starts it afresh with `header`;
/// `keep = Some(n)` keeps the header and the first `n` rows of an existing log (rows written after
/// the state being resumed are redone, so they are dropped) and starts afresh when there is none.
pub(crate) fn open_csv(path: &std::path::Path, header: &str, keep: Option<usize>) -> crate::Result<std::fs::File> {
    use crate::Error;
    // Bytes, not text: a log damaged by a crash or a disk error (not UTF-8) must not stop a
    // resume. The header is checked; rows are kept as they are.
    let kept: Vec<u8> = match keep {
        Some(n) if path.exists() => {
            let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
            let lines: Vec<&[u8]> = bytes.split(|&b| b == b'\n').filter(|l| !l.is_empty()).take(n.saturating_add(1)).collect();
            if lines.first().is_some_and(|h| *h == header.as_bytes()) {
                lines.iter().flat_map(|l| l.iter().copied().chain([b'\n'])).collect()
            } else {
                tracing::warn!("{}: not this log's header; starting the log anew", path.display());
                Vec::new()
            }
        }
        _ => Vec::new(),
    };
    let body = if kept.is_empty() { format!("{header}\n").into_bytes() } else { kept };
    std::fs::write(path, body).map_err(|e| Error::io(path, e))?;
    std::fs::OpenOptions::new().append(true).open(path).map_err(|e| Error::io(path, e))
}
