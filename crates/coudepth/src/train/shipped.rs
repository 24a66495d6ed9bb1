//! Pre-trained weights shipped inside coudepth: the finished pre-training of an experiment,
//! produced by the project's own pre-training (`coudepth demo --from-scratch`), with the exact
//! resolved config and the commit that produced it recorded beside the weights
//! (`weights/<name>/`). Installed into a run folder they are a finished pre-training checkpoint,
//! which [`super::pretrain::pretrain`] loads instead of training.
//!
//! Only the model is shipped, not Adam's moments: a finished pre-training never reads them, and
//! asking for more epochs from shipped weights is refused (see `pretrain`).

use super::checkpoint::{self, State};
use crate::config::Config;
use crate::error::{Error, Result};
use std::path::Path;

/// One set of shipped weights.
#[derive(Clone, Copy, Debug)]
pub struct Shipped {
    /// Folder name under `weights/` (e.g. `demo-stereo`).
    pub name: &'static str,
    /// The resolved config of the pre-training that produced the weights (`config.toml`).
    pub config_toml: &'static str,
    /// That pre-training's final state (`state.json`: steps, epochs, the running loss statistics
    /// that start the online tracker).
    pub state_json: &'static str,
    /// The model weights (`model.safetensors`).
    pub model: &'static [u8],
    /// How they were produced: commit, command, machine, time, test-set results (`PROVENANCE.md`).
    pub provenance: &'static str,
}

/// The stereo half of `coudepth demo`, pre-trained by `experiments/demo_stereo.toml`.
pub const DEMO_STEREO: Shipped = Shipped {
    name: "demo-stereo",
    config_toml: include_str!("../../../../weights/demo-stereo/config.toml"),
    state_json: include_str!("../../../../weights/demo-stereo/state.json"),
    model: include_bytes!("../../../../weights/demo-stereo/model.safetensors"),
    provenance: include_str!("../../../../weights/demo-stereo/PROVENANCE.md"),
};

/// The SfM half of `coudepth demo`, pre-trained by `experiments/demo_sfm.toml`.
pub const DEMO_SFM: Shipped = Shipped {
    name: "demo-sfm",
    config_toml: include_str!("../../../../weights/demo-sfm/config.toml"),
    state_json: include_str!("../../../../weights/demo-sfm/state.json"),
    model: include_bytes!("../../../../weights/demo-sfm/model.safetensors"),
    provenance: include_str!("../../../../weights/demo-sfm/PROVENANCE.md"),
};

/// `cfg` with every setting that pre-training does not read set to `like`'s: the online, eval,
/// runtime and stream sections, and the online stream's and test sets' sizes and order.
fn pretraining_part(cfg: &Config, like: &Config) -> Config {
    let mut c = cfg.clone();
    c.online = like.online.clone();
    c.eval = like.eval.clone();
    c.runtime = like.runtime.clone();
    c.stream = like.stream.clone();
    c.data.online_sequences = like.data.online_sequences;
    c.data.online_order = like.data.online_order.clone();
    c.data.test_sequences = like.data.test_sequences;
    c.data.test_stride = like.data.test_stride;
    c
}

impl Shipped {
    /// The resolved config the weights were pre-trained with.
    pub fn config(&self) -> Result<Config> {
        toml::from_str(self.config_toml).map_err(|e| Error::config(format!("weights/{}/config.toml", self.name), e.to_string()))
    }

    /// The final state of that pre-training.
    pub fn state(&self) -> Result<State> {
        serde_json::from_str(self.state_json).map_err(|e| Error::config(format!("weights/{}/state.json", self.name), e.to_string()))
    }

    /// The settings that differ between `cfg` and the shipped pre-training, among those that
    /// pre-training reads (dotted TOML paths; empty = pre-training `cfg` is what produced these
    /// weights). Online, evaluation and runtime settings may differ freely.
    pub fn differences(&self, cfg: &Config) -> Result<Vec<String>> {
        let shipped = self.config()?;
        let mine = pretraining_part(cfg, &shipped);
        let a = toml::Value::try_from(&mine).map_err(|e| Error::config("config", e.to_string()))?;
        let b = toml::Value::try_from(&shipped).map_err(|e| Error::config("config", e.to_string()))?;
        let mut out = Vec::new();
        diff(&a, &b, "", &mut out);
        Ok(out)
    }

    /// Writes the weights into `run_dir` as a finished pre-training: `config.toml` (`cfg`, the
    /// config of the run they now belong to), `checkpoint/model.safetensors`,
    /// `checkpoint/state.json` and `SHIPPED.md` (the provenance). Refuses when pre-training `cfg`
    /// would not have produced them ([`Shipped::differences`]) or when `run_dir` already holds
    /// a checkpoint.
    pub fn install(&self, cfg: &Config, run_dir: &Path) -> Result<()> {
        let d = self.differences(cfg)?;
        if !d.is_empty() {
            return Err(Error::config(
                d.join(", "),
                format!("differs from the pre-training of the shipped weights weights/{} (pre-train from scratch instead)", self.name),
            ));
        }
        let ck = run_dir.join("checkpoint");
        if checkpoint::exists(&ck, "state.json") {
            return Err(Error::config(ck.display().to_string(), "already holds a checkpoint; shipped weights would replace it"));
        }
        let state = self.state()?;
        if state.mode != cfg.mode || !state.finished {
            return Err(Error::config(
                format!("weights/{}/state.json", self.name),
                format!("is not a finished {:?} pre-training", cfg.mode),
            ));
        }
        let new = run_dir.join("checkpoint.new");
        std::fs::create_dir_all(&new).map_err(|e| Error::io(&new, e))?;
        for (name, bytes) in [("model.safetensors", self.model), ("state.json", self.state_json.as_bytes())] {
            let p = new.join(name);
            std::fs::write(&p, bytes).map_err(|e| Error::io(&p, e))?;
            checkpoint::sync_path(&p)?;
        }
        cfg.save(&run_dir.join("config.toml"))?;
        let p = run_dir.join("SHIPPED.md");
        std::fs::write(&p, self.provenance).map_err(|e| Error::io(&p, e))?;
        std::fs::rename(&new, &ck).map_err(|e| Error::io(&ck, e))
    }
}

/// Appends to `out` the dotted paths at which `a` and `b` differ.
fn diff(a: &toml::Value, b: &toml::Value, prefix: &str, out: &mut Vec<String>) {
    match (a.as_table(), b.as_table()) {
        (Some(ta), Some(tb)) => {
            let mut keys: Vec<&String> = ta.keys().chain(tb.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let path = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                match (ta.get(k), tb.get(k)) {
                    (Some(x), Some(y)) => diff(x, y, &path, out),
                    _ => out.push(path),
                }
            }
        }
        _ if a != b => out.push(prefix.to_string()),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_configs_are_the_demo_experiments_and_the_states_finished_runs() {
        for (shipped, spec) in [
            (DEMO_STEREO, include_str!("../../../../experiments/demo_stereo.toml")),
            (DEMO_SFM, include_str!("../../../../experiments/demo_sfm.toml")),
        ] {
            let spec: crate::experiment::Spec = toml::from_str(spec).unwrap();
            let cfg = spec.config().unwrap();
            // Not a copy of the shipped file: the experiment file resolved now. Changing the
            // demo's pre-training without re-producing the weights fails here.
            assert_eq!(shipped.differences(&cfg).unwrap(), Vec::<String>::new(), "{}", shipped.name);
            let st = shipped.state().unwrap();
            assert!(st.finished && st.epoch == cfg.pretrain.epochs && st.mode == cfg.mode, "{}: {st:?}", shipped.name);
            assert!(shipped.provenance.contains("commit"));
        }
    }

    #[test]
    fn an_online_setting_may_differ_a_pretraining_one_may_not() {
        let mut cfg = DEMO_STEREO.config().unwrap();
        cfg.online.lr = 1e-3;
        cfg.data.online_sequences = 1;
        cfg.runtime.threads = 1;
        assert!(DEMO_STEREO.differences(&cfg).unwrap().is_empty());
        cfg.data.width = 96;
        cfg.pretrain.epochs = 13;
        cfg.pretrain.init_seed = Some(cfg.seed + 1);
        assert_eq!(
            DEMO_STEREO.differences(&cfg).unwrap(),
            vec!["data.width".to_string(), "pretrain.epochs".to_string(), "pretrain.init_seed".to_string()]
        );
        let d = tempfile::tempdir().unwrap();
        assert!(DEMO_STEREO.install(&cfg, d.path()).is_err());
        assert!(!d.path().join("checkpoint").exists());
    }

    #[test]
    fn installed_weights_are_a_finished_pretraining_that_loads_without_training() {
        let cfg = DEMO_STEREO.config().unwrap();
        let d = tempfile::tempdir().unwrap();
        DEMO_STEREO.install(&cfg, d.path()).unwrap();
        assert!(DEMO_STEREO.install(&cfg, d.path()).is_err(), "a second install must not replace the checkpoint");
        let (learner, st) = super::super::pretrain::pretrain(&cfg, d.path(), None, &mut |_| panic!("trained")).unwrap();
        assert_eq!(st, DEMO_STEREO.state().unwrap());
        // The loaded network is the shipped one, tensor for tensor.
        let copy = d.path().join("shipped.safetensors");
        std::fs::write(&copy, DEMO_STEREO.model).unwrap();
        let shipped = tch::Tensor::read_safetensors(&copy).unwrap();
        let vars = learner.vs().variables();
        assert_eq!(shipped.len(), vars.len());
        for (name, t) in &shipped {
            let v = &vars[name];
            assert!(v.equal(t), "{name} differs from the shipped tensor");
        }
    }
}
