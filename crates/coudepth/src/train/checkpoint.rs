//! Checkpoints: a folder holding the model (`model.safetensors`), named tensor groups (e.g. the
//! optimiser moments `optim.safetensors`) and the rest of the learner's state (a JSON file).
//!
//! A checkpoint is replaced as a whole: the new one is written into `<dir>.new/`, then the old
//! folder is renamed to `<dir>.old/`, the new one to `<dir>/`, and `<dir>.old/` is removed. A
//! process killed at any moment (even `kill -9`) leaves either `<dir>/` or `<dir>.old/` complete;
//! [`current`] picks the one to load, so a checkpoint is always the old one or the new one, never
//! half of each.

use super::adam::Adam;
use crate::error::{Error, Result};
use crate::rng::SeededRng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::{Tensor, nn};

/// The non-tensor state of a learner.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct State {
    /// `stereo` or `sfm`.
    pub mode: crate::config::Mode,
    /// Optimiser steps taken.
    pub step: i64,
    /// Epoch being run (pre-training).
    pub epoch: usize,
    /// Batches of that epoch already done.
    pub batch_in_epoch: usize,
    /// Whether the run that wrote it finished.
    pub finished: bool,
    /// Generator state at the start of `epoch`.
    pub rng_epoch_start: SeededRng,
    /// Running mean of the loss (rate 0.1): the loss tracker's initial μ for online learning.
    pub loss_mean: f64,
    /// Running variance of the loss (rate 0.1): the tracker's initial σ².
    pub loss_var: f64,
}

fn sibling(dir: &Path, suffix: &str) -> PathBuf {
    let name = dir.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or_else(|| "checkpoint".into());
    dir.with_file_name(format!("{name}{suffix}"))
}

/// The folder to load the checkpoint `dir` from: `dir` itself, or `<dir>.old` when a save was
/// interrupted between its two renames. `dir` when neither exists (loading then names it).
pub fn current(dir: &Path) -> PathBuf {
    let old = sibling(dir, ".old");
    if !dir.exists() && old.exists() { old } else { dir.to_path_buf() }
}

/// Whether a complete checkpoint with the state file `state_name` exists at `dir`.
pub fn exists(dir: &Path, state_name: &str) -> bool {
    current(dir).join(state_name).exists()
}

/// The tensor group holding Adam's moments (`optim.safetensors`).
const OPTIM: &str = "optim";

/// Writes a checkpoint into `dir`.
pub fn save(dir: &Path, vs: &nn::VarStore, opt: &Adam, state: &State) -> Result<()> {
    save_parts(dir, vs, &[(OPTIM, opt.state_tensors())], "state.json", state)
}

/// Reads `state.json` of a checkpoint.
pub fn load_state(dir: &Path) -> Result<State> {
    let sp = current(dir).join("state.json");
    let text = std::fs::read_to_string(&sp).map_err(|e| Error::io(&sp, e))?;
    serde_json::from_str(&text).map_err(|e| Error::data(&sp, e.to_string()))
}

pub use crate::continual::loss_tracker::DEFAULT_INIT as DEFAULT_TRACKER_INIT;

/// The tracker's initial (μ, σ²) from pre-training's running loss statistics: those when they
/// are usable (finite, σ² > 0), else [`DEFAULT_TRACKER_INIT`] (a run pre-trained for 0 or 1
/// steps).
pub fn tracker_stats(mean: f64, var: f64) -> (f64, f64) {
    if var > 0.0 && var.is_finite() && mean.is_finite() { (mean, var) } else { DEFAULT_TRACKER_INIT }
}

/// Loads the model weights of a checkpoint into `vs` (names and shapes must match).
pub fn load_model(dir: &Path, vs: &mut nn::VarStore) -> Result<()> {
    let mp = current(dir).join("model.safetensors");
    if !mp.exists() {
        return Err(Error::data(&mp, "checkpoint has no model.safetensors"));
    }
    vs.load(&mp).map_err(|e| Error::Data { path: mp.clone(), message: e.to_string() })
}

/// Whether the checkpoint `dir` holds optimiser moments (shipped weights do not).
pub fn has_optimiser(dir: &Path) -> bool {
    current(dir).join(format!("{OPTIM}.safetensors")).exists()
}

/// Loads model, optimiser and state.
pub fn load(dir: &Path, vs: &mut nn::VarStore, opt: &mut Adam) -> Result<State> {
    let state = load_state(dir)?;
    load_model(dir, vs)?;
    opt.load_state(load_group(dir, OPTIM)?, state.step)?;
    Ok(state)
}

/// Writes a checkpoint of any learner: the model, named tensor groups (`<name>.safetensors`, e.g.
/// the optimiser moments and the regulariser anchor) and a JSON state file `state_name`, replacing
/// the previous checkpoint as a whole (see the module documentation).
pub fn save_parts<S: Serialize>(
    dir: &Path,
    vs: &nn::VarStore,
    groups: &[(&str, Vec<(String, Tensor)>)],
    state_name: &str,
    state: &S,
) -> Result<()> {
    let new = sibling(dir, ".new");
    let old = sibling(dir, ".old");
    if new.exists() {
        std::fs::remove_dir_all(&new).map_err(|e| Error::io(&new, e))?;
    }
    std::fs::create_dir_all(&new).map_err(|e| Error::io(&new, e))?;
    let mp = new.join("model.safetensors");
    vs.save(&mp).map_err(|e| Error::Data { path: mp.clone(), message: e.to_string() })?;
    for (name, tensors) in groups {
        let p = new.join(format!("{name}.safetensors"));
        Tensor::write_safetensors(tensors, &p).map_err(|e| Error::Data { path: p.clone(), message: e.to_string() })?;
    }
    let sp = new.join(state_name);
    let text = serde_json::to_string_pretty(state).map_err(|e| Error::data(&sp, e.to_string()))?;
    std::fs::write(&sp, text).map_err(|e| Error::io(&sp, e))?;
    // Every file and the folder itself reach the disk before the renames make them current, so
    // that a power loss cannot leave a `dir` whose files are empty or short.
    for e in std::fs::read_dir(&new).map_err(|e| Error::io(&new, e))? {
        let p = e.map_err(|e| Error::io(&new, e))?.path();
        sync_path(&p)?;
    }
    sync_path(&new)?;
    if dir.exists() {
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
        }
        std::fs::rename(dir, &old).map_err(|e| Error::io(dir, e))?;
    }
    std::fs::rename(&new, dir).map_err(|e| Error::io(dir, e))?;
    if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
        sync_path(parent)?;
    }
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
    }
    Ok(())
}

/// fsync of a file or a folder (a folder's entries: names created or renamed in it).
pub fn sync_path(p: &Path) -> Result<()> {
    std::fs::File::open(p).and_then(|f| f.sync_all()).map_err(|e| Error::io(p, e))
}

/// The name of the first floating-point tensor in `tensors` holding a NaN or an infinity; `None`
/// when all are finite. A state with such a tensor is never saved and never loaded.
pub fn first_non_finite<'a>(tensors: impl IntoIterator<Item = (&'a str, &'a Tensor)>) -> Option<String> {
    tensors.into_iter().find_map(|(name, t)| {
        let float = matches!(t.kind(), tch::Kind::Float | tch::Kind::Double | tch::Kind::Half | tch::Kind::BFloat16);
        // `isfinite().all()` is one reduction per tensor; a read error counts as non-finite.
        let finite = !float || t.numel() == 0 || t.isfinite().all().int64_value(&[]) == 1;
        (!finite).then(|| name.to_string())
    })
}

/// Reads a named tensor group written by [`save_parts`].
pub fn load_group(dir: &Path, name: &str) -> Result<Vec<(String, Tensor)>> {
    let p = current(dir).join(format!("{name}.safetensors"));
    Tensor::read_safetensors(&p).map_err(|e| Error::Data { path: p.clone(), message: e.to_string() })
}
