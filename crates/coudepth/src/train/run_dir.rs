//! A run folder's layout, in one place. `coudepth pretrain` and `coudepth online` write:
//!
//! ```text
//! RUN/config.toml                      the resolved config the run trained with
//! RUN/checkpoint/                      the current save (checkpoint::current handles .old)
//!     model.safetensors                networks
//!     state.json | online_state.json   pre-training state (with the running loss statistics)
//!                                      or the online learner's state (with its loss tracker)
//! RUN/pretrain.csv | online.csv        per-step logs (online.csv: train::online::StepRecord)
//! RUN/domains/NN-<domain>/model.safetensors   online: the model after each completed domain
//! RUN/tracker_calibration.json         pre-training: the loss tracker's initial statistics on
//!                                      the online objective (train::calibrate), once measured
//! ```

use super::checkpoint;
use super::learner::Learner;
use crate::config::Config;
use crate::data::sets::SampleSet;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A run folder (see the module docs for its layout).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// The run folder at `root` (nothing is read yet).
    pub fn new(root: impl Into<PathBuf>) -> RunDir {
        RunDir { root: root.into() }
    }

    /// The folder itself.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// `config.toml`.
    pub fn config_file(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    /// `checkpoint/`.
    pub fn checkpoint(&self) -> PathBuf {
        self.root.join("checkpoint")
    }

    /// `online.csv`.
    pub fn online_log(&self) -> PathBuf {
        self.root.join("online.csv")
    }

    /// `domains/`.
    pub fn domains(&self) -> PathBuf {
        self.root.join("domains")
    }

    /// The run's resolved config.
    pub fn config(&self) -> Result<Config> {
        Config::load(&self.config_file())
    }

    /// The networks of `cfg` (which must be the run's, or agree with it on the networks) with the
    /// run's saved weights, on the config's device.
    pub fn learner(&self, cfg: &Config) -> Result<Learner> {
        let device = crate::device::parse_device(&cfg.runtime.device)?;
        let mut l = Learner::new(cfg, device)?;
        checkpoint::load_model(&self.checkpoint(), l.vs_mut())?;
        Ok(l)
    }

    /// The loss tracker's initial (μ, σ²) for online learning from this run: a pre-training
    /// run's running loss statistics (`state.json`; the default when it has none yet), or an
    /// online run's tracker (`online_state.json`). A state file that exists but cannot be read
    /// is an error naming it, never a silent default.
    pub fn tracker_init(&self) -> Result<(f64, f64)> {
        let dir = self.checkpoint();
        let cur = checkpoint::current(&dir);
        if cur.join("state.json").exists() {
            let s = checkpoint::load_state(&dir)?;
            return Ok(checkpoint::tracker_stats(s.loss_mean, s.loss_var));
        }
        let op = cur.join(super::online::STATE_FILE);
        if op.exists() {
            let t = super::online::read_state(&dir)?.tracker;
            if !(t.mean.is_finite() && t.var.is_finite() && t.var > 0.0) {
                return Err(Error::data(&op, "non-finite or zero loss-tracker statistics"));
            }
            return Ok((t.mean, t.var));
        }
        Err(Error::data(&cur, "holds neither state.json (pre-training) nor online_state.json (online)"))
    }

    /// The loss tracker's initial (μ, σ²) for an online run under `cfg` starting from this run's
    /// `learner`, as `online.tracker_init` says ([`super::calibrate::tracker_init`]). From an
    /// online run (a continuation) its own tracker is taken unless fixed values are asked for. A
    /// calibration is stored in this folder (`tracker_calibration.json`) and reused.
    pub fn online_tracker_init(&self, cfg: &Config, learner: &Learner, pretrain_set: &dyn SampleSet) -> Result<(f64, f64)> {
        use crate::config::TrackerInit;
        // Read whatever the source is: a state file that exists but cannot be read is an error
        // naming it, never passed over.
        let saved = self.tracker_init()?;
        let online_run = checkpoint::current(&self.checkpoint()).join(super::online::STATE_FILE).exists();
        if online_run && !matches!(cfg.online.tracker_init, TrackerInit::Fixed(_)) {
            return Ok(saved);
        }
        super::calibrate::tracker_init(cfg, learner, pretrain_set, saved, Some(&self.root))
    }

    /// The per-domain snapshots of an online run, in stream order: (domain, model file).
    pub fn domain_snapshots(&self) -> Result<Vec<(String, PathBuf)>> {
        let dir = self.domains();
        let mut snaps: Vec<PathBuf> = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?.flatten().map(|e| e.path()).collect();
        snaps.sort();
        Ok(snaps
            .into_iter()
            .map(|s| {
                let name = s.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
                let domain = name.split_once('-').map(|x| x.1.to_string()).unwrap_or(name);
                (domain, s.join("model.safetensors"))
            })
            .collect())
    }

    /// The networks of `cfg` with the weights of one model file (a domain snapshot).
    pub fn learner_from(cfg: &Config, model: &Path) -> Result<Learner> {
        let device = crate::device::parse_device(&cfg.runtime.device)?;
        let mut l = Learner::new(cfg, device)?;
        l.vs_mut().load(model).map_err(|e| Error::Data { path: model.to_path_buf(), message: e.to_string() })?;
        Ok(l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshots_come_in_stream_order_with_their_domain_names() {
        let d = tempfile::tempdir().unwrap();
        let run = RunDir::new(d.path());
        for n in ["01-city", "00-residential", "02-campus-west"] {
            std::fs::create_dir_all(run.domains().join(n)).unwrap();
        }
        let s = run.domain_snapshots().unwrap();
        let names: Vec<&str> = s.iter().map(|x| x.0.as_str()).collect();
        assert_eq!(names, ["residential", "city", "campus-west"]);
        assert_eq!(s[1].1, d.path().join("domains/01-city/model.safetensors"));
        // A run without domain snapshots is an error naming the folder.
        let e = RunDir::new(d.path().join("nope")).domain_snapshots().unwrap_err().to_string();
        assert!(e.contains("nope"), "{e}");
    }
}
