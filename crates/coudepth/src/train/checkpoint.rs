//! Checkpoints: a folder holding the model (`model.safetensors`), the optimiser moments
//! (`optim.safetensors`) and the rest of the learner's state (`state.json`). Files are written
//! under temporary names and renamed, `state.json` last, so a checkpoint is either the old one or
//! the new one, never half of each.

use super::adam::Adam;
use crate::error::{Error, Result};
use crate::rng::SeededRng;
use serde::{Deserialize, Serialize};
use std::path::Path;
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

/// `dir/name.ext` → `dir/name.tmp.ext` (the extension is kept: libtorch picks the format by it).
fn tmp(p: &Path) -> std::path::PathBuf {
    let stem = p.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    let ext = p.extension().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    p.with_file_name(format!("{stem}.tmp.{ext}"))
}

fn rename(from: &Path, to: &Path) -> Result<()> {
    std::fs::rename(from, to).map_err(|e| Error::io(to, e))
}

/// Writes a checkpoint into `dir`.
pub fn save(dir: &Path, vs: &nn::VarStore, opt: &Adam, state: &State) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mp = dir.join("model.safetensors");
    vs.save(tmp(&mp)).map_err(|e| Error::Data { path: mp.clone(), message: e.to_string() })?;
    let op = dir.join("optim.safetensors");
    let st = opt.state_tensors();
    Tensor::write_safetensors(&st, tmp(&op)).map_err(|e| Error::Data { path: op.clone(), message: e.to_string() })?;
    let sp = dir.join("state.json");
    let text = serde_json::to_string_pretty(state).map_err(|e| Error::data(&sp, e.to_string()))?;
    std::fs::write(tmp(&sp), text).map_err(|e| Error::io(&sp, e))?;
    rename(&tmp(&mp), &mp)?;
    rename(&tmp(&op), &op)?;
    rename(&tmp(&sp), &sp)
}

/// Reads `state.json` of a checkpoint.
pub fn load_state(dir: &Path) -> Result<State> {
    let sp = dir.join("state.json");
    let text = std::fs::read_to_string(&sp).map_err(|e| Error::io(&sp, e))?;
    serde_json::from_str(&text).map_err(|e| Error::data(&sp, e.to_string()))
}

/// Loads the model weights of a checkpoint into `vs` (names and shapes must match).
pub fn load_model(dir: &Path, vs: &mut nn::VarStore) -> Result<()> {
    let mp = dir.join("model.safetensors");
    if !mp.exists() {
        return Err(Error::data(&mp, "checkpoint has no model.safetensors"));
    }
    vs.load(&mp).map_err(|e| Error::Data { path: mp.clone(), message: e.to_string() })
}

/// Loads model, optimiser and state.
pub fn load(dir: &Path, vs: &mut nn::VarStore, opt: &mut Adam) -> Result<State> {
    let state = load_state(dir)?;
    load_model(dir, vs)?;
    let op = dir.join("optim.safetensors");
    let t = Tensor::read_safetensors(&op).map_err(|e| Error::Data { path: op.clone(), message: e.to_string() })?;
    opt.load_state(t, state.step)?;
    Ok(state)
}

/// Writes a checkpoint of any learner: the model, named tensor groups (`<name>.safetensors`, e.g.
/// the optimiser moments and the regulariser anchor) and a JSON state file `state_name`, all
/// atomically, the state last.
pub fn save_parts<S: Serialize>(
    dir: &Path,
    vs: &nn::VarStore,
    groups: &[(&str, Vec<(String, Tensor)>)],
    state_name: &str,
    state: &S,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mp = dir.join("model.safetensors");
    vs.save(tmp(&mp)).map_err(|e| Error::Data { path: mp.clone(), message: e.to_string() })?;
    let mut done = vec![(tmp(&mp), mp)];
    for (name, tensors) in groups {
        let p = dir.join(format!("{name}.safetensors"));
        Tensor::write_safetensors(tensors, tmp(&p)).map_err(|e| Error::Data { path: p.clone(), message: e.to_string() })?;
        done.push((tmp(&p), p));
    }
    let sp = dir.join(state_name);
    let text = serde_json::to_string_pretty(state).map_err(|e| Error::data(&sp, e.to_string()))?;
    std::fs::write(tmp(&sp), text).map_err(|e| Error::io(&sp, e))?;
    done.push((tmp(&sp), sp));
    for (from, to) in done {
        rename(&from, &to)?;
    }
    Ok(())
}

/// Reads a named tensor group written by [`save_parts`].
pub fn load_group(dir: &Path, name: &str) -> Result<Vec<(String, Tensor)>> {
    let p = dir.join(format!("{name}.safetensors"));
    Tensor::read_safetensors(&p).map_err(|e| Error::Data { path: p.clone(), message: e.to_string() })
}
