//! The experiment protocol (METHOD.md §4–5): pre-train once on two groups, run each method online
//! on one group (FT and Reg. once — they have no randomness online — the others with every seed), evaluate the final models on both test
//! sets — TDP (the group trained online) and NDP (the other one) — per domain, and after every
//! domain change of the stream (forgetting curves). Cells are cached: a finished one is not
//! recomputed.

use crate::config::{Config, Group, Method, Mode, Network};
use crate::data::groups::online_data;
use crate::data::sets::SampleSet;
use crate::error::{Error, Result};
use crate::eval::suite::{TestSet, eval_rows};
use crate::eval::{EvalResult, Metrics};
use crate::train::calibrate::DomainLevel;
use crate::train::online::{OnlineInputs, StepRecord, run_online};
use crate::train::pretrain::{Progress, pretrain};
use crate::train::{Learner, RunDir};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// An experiment file (`experiments/*.toml`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// Name (the table it reproduces).
    pub name: String,
    /// `stereo` or `sfm`.
    pub mode: Mode,
    /// `tiny` or `paper`.
    pub preset: String,
    /// The group trained online (TDP).
    pub online_group: Group,
    /// The other pre-training group (NDP).
    pub other_group: Group,
    /// Methods, in table order.
    pub methods: Vec<Method>,
    /// Online seeds (FT and Reg., which draw nothing at random online, run with the first only).
    pub seeds: Vec<u64>,
    /// Config overrides `key=value`.
    #[serde(default)]
    pub set: Vec<String>,
    /// Networks (`model.network`: resnet18, diffnet), each with its own pre-training and every
    /// method — the paper's tables have rows for both. With more than one, network N runs in
    /// `<out>/N/` (see [`run_networks`]).
    #[serde(default = "default_networks")]
    pub networks: Vec<Network>,
}

fn default_networks() -> Vec<Network> {
    vec![Network::Resnet18]
}

impl Spec {
    /// Loads a spec file.
    pub fn load(path: &Path) -> Result<Spec> {
        let t = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let s: Spec = toml::from_str(&t).map_err(|e| Error::config(path.display().to_string(), e.to_string()))?;
        if s.seeds.is_empty() || s.methods.is_empty() || s.networks.is_empty() {
            return Err(Error::config(path.display().to_string(), "methods, seeds and networks must not be empty"));
        }
        Ok(s)
    }

    /// The same experiment for network `n` only.
    pub fn for_network(&self, n: Network) -> Spec {
        Spec { networks: vec![n], ..self.clone() }
    }

    /// The experiment's base config (for its first network).
    pub fn config(&self) -> Result<Config> {
        let mut c = Config::preset(&self.preset)?;
        c.mode = self.mode;
        if let Some(&n) = self.networks.first() {
            c.model.network = n;
        }
        c.data.online_group = self.online_group;
        c.data.other_group = self.other_group;
        c.validate()?;
        for s in &self.set {
            c.set(s)?;
        }
        crate::data::splits::check_online_order(&c.data)?;
        Ok(c)
    }
}

/// Results of one (method, seed) cell.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Cell {
    /// Method.
    pub method: Method,
    /// Online seed.
    pub seed: u64,
    /// Final model on the online group's test set.
    pub tdp: EvalResult,
    /// Final model on the other group's test set.
    pub ndp: EvalResult,
    /// After each domain of the stream: (domain, TDP AbsRel, NDP AbsRel). Evaluated for the
    /// first seed only (the report's forgetting curve); empty for the other seeds, whose
    /// snapshots stay in `online/<method>-s<seed>/domains/` for `coudepth eval`.
    pub after_domain: Vec<(String, f64, f64)>,
    /// Samples stored in the replay memory at the end.
    pub stored: usize,
    /// Replay memory bytes at the end.
    pub memory_bytes: u64,
    /// Mean online step time, ms.
    pub mean_step_ms: f64,
    /// Stream positions of the true domain boundaries.
    pub boundaries: Vec<usize>,
}

/// The file in an experiment's folder holding the pre-trained model's loss level per stream domain.
pub const STREAM_LEVELS_FILE: &str = "stream_levels.json";
/// Frames per domain measured for [`Outcome::stream_levels`].
pub const LEVEL_FRAMES: usize = 32;

/// The whole experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Outcome {
    /// The spec.
    pub spec: Spec,
    /// The pre-trained model ("none" row): TDP, NDP.
    pub none: (EvalResult, EvalResult),
    /// The pre-trained model's online loss level on each domain of the stream, in stream order:
    /// whether each change is a real shift for it.
    #[serde(default)]
    pub stream_levels: Vec<DomainLevel>,
    /// Every cell.
    pub cells: Vec<Cell>,
    /// The baselines on (TDP, NDP), in display order: "constant", "mean map" (synthetic world)
    /// and "untrained" ([`crate::eval::suite::baseline_rows`]); empty in results written
    /// before they were added.
    #[serde(default)]
    pub baselines: Vec<(String, (EvalResult, EvalResult))>,
}

/// Progress of the runner.
pub enum Event<'a> {
    /// Pre-training step.
    Pretrain(&'a Progress),
    /// A cell starts (method, seed, stream length).
    CellStart(&'a str, u64, usize),
    /// An online step.
    Online(&'a StepRecord),
    /// A cell was loaded from cache.
    Cached(&'a str, u64),
    /// Evaluating.
    Evaluating(&'a str),
}

/// The two test sets of an experiment: (TDP, NDP).
pub fn test_sets(cfg: &Config) -> Result<[TestSet; 2]> {
    Ok([TestSet::load(cfg, cfg.data.online_group)?, TestSet::load(cfg, cfg.data.other_group)?])
}

fn eval_pair(cfg: &Config, l: &Learner, sets: &[TestSet; 2]) -> Result<(EvalResult, EvalResult)> {
    let r = eval_rows(cfg, l, sets)?;
    let get = |g: Group| r.get(g.name()).cloned().ok_or_else(|| Error::Training(format!("no result for test set {g}")));
    Ok((get(cfg.data.online_group)?, get(cfg.data.other_group)?))
}

/// The online seeds a method runs with: every seed of the experiment, except that FT and Reg.,
/// which draw nothing at random online (no replay, no admission), run once, with the first,
/// unless `online.weight_jitter` gives each seed its own start.
pub fn method_seeds(method: crate::config::Method, seeds: &[u64], cfg: &Config) -> Vec<u64> {
    if method.replays() || cfg.online.weight_jitter > 0.0 { seeds.to_vec() } else { seeds[..seeds.len().min(1)].to_vec() }
}

/// Runs (or resumes) an experiment into `out`: `pretrain/`, `online/<method>-s<seed>/` (each
/// with `cell.json` once finished), `results.json`.
pub fn run(spec: &Spec, out: &Path, on_event: &mut dyn FnMut(Event)) -> Result<Outcome> {
    let cfg = spec.config()?;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let pre_dir = out.join("pretrain");
    let (learner, pstate) = pretrain(&cfg, &pre_dir, None, &mut |p| on_event(Event::Pretrain(p)))?;
    let pretrain_stats = crate::train::checkpoint::tracker_stats(pstate.loss_mean, pstate.loss_var);
    let mut tracker_init: Option<(f64, f64)> = None;
    on_event(Event::Evaluating("pretrained"));
    let sets = test_sets(&cfg)?;
    let none = eval_pair(&cfg, &learner, &sets)?;
    crate::eval::suite::warn_if_collapsed("pretrained", cfg.data.online_group.name(), &none.0);
    crate::eval::suite::warn_if_collapsed("pretrained", cfg.data.other_group.name(), &none.1);
    on_event(Event::Evaluating("baselines"));
    let mut baselines = Vec::new();
    for (name, row) in crate::eval::suite::baseline_rows(&cfg, &sets, learner.device())? {
        // A baseline missing on one of the two sets is left out whole.
        if let (Some(t), Some(n)) = (row.get(cfg.data.online_group.name()), row.get(cfg.data.other_group.name())) {
            baselines.push((name, (t.clone(), n.clone())));
        }
    }
    let mut data: Option<(Box<dyn SampleSet>, Box<dyn SampleSet>)> = None;
    // The pre-trained model's loss level per stream domain, measured once (stored beside the
    // cells: it depends on the stream as well as on the pre-trained model).
    let levels_path = out.join(STREAM_LEVELS_FILE);
    let cached = match std::fs::read_to_string(&levels_path) {
        Ok(t) => {
            serde_json::from_str(&t).map_err(|e| tracing::warn!("{}: {e}; measuring the stream's levels again", levels_path.display())).ok()
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => {
            tracing::warn!("{}: {e}; measuring the stream's levels again", levels_path.display());
            None
        }
    };
    let stream_levels: Vec<DomainLevel> = match cached {
        Some(l) => l,
        None => {
            let (stream, _) = data.insert(online_data(&cfg)?);
            let l = crate::train::calibrate::domain_levels(&cfg, &learner, stream.as_ref(), LEVEL_FRAMES)?;
            let t = serde_json::to_string_pretty(&l).map_err(|e| Error::data(&levels_path, e.to_string()))?;
            crate::continual::replay::write_atomic(&levels_path, t.as_bytes())?;
            l
        }
    };
    drop(learner);
    let mut cells = Vec::new();
    for &method in &spec.methods {
        let seeds = method_seeds(method, &spec.seeds, &cfg);
        for seed in seeds {
            let dir = out.join("online").join(format!("{}-s{seed}", method.name()));
            let cell_path = dir.join("cell.json");
            if let Ok(t) = std::fs::read_to_string(&cell_path)
                && let Ok(c) = serde_json::from_str::<Cell>(&t)
            {
                on_event(Event::Cached(method.name(), seed));
                cells.push(c);
                continue;
            }
            if data.is_none() {
                data = Some(online_data(&cfg)?);
            }
            let Some((stream, pre)) = data.as_ref() else { continue };
            let mut c = cfg.clone();
            c.online.method = method;
            c.online.seed = seed;
            let l = RunDir::learner_from(&c, &pre_dir.join("checkpoint").join("model.safetensors"))?;
            // Measured once (on the pre-trained weights every cell starts from) and stored in
            // `pretrain/` (online.tracker_init).
            let tracker_init = match tracker_init {
                Some(t) => t,
                None => {
                    *tracker_init.insert(crate::train::calibrate::tracker_init(&cfg, &l, pre.as_ref(), pretrain_stats, Some(&pre_dir))?)
                }
            };
            on_event(Event::CellStart(method.name(), seed, stream.count()));
            let mut ms = Vec::new();
            let inputs = OnlineInputs { stream: stream.as_ref(), pretrain_set: pre.as_ref(), tracker_init, stop_after: None };
            let (l, st) = run_online(&c, l, &inputs, &dir, &mut |r| {
                ms.push(r.step_ms);
                on_event(Event::Online(r));
            })?;
            on_event(Event::Evaluating(method.name()));
            let (tdp, ndp) = eval_pair(&c, &l, &sets)?;
            let mut after_domain = Vec::new();
            // Only the first seed's curve is reported; evaluating the others' snapshots took
            // a fifth of the demo's stereo half at 192x128 (4 s an evaluation, 6 per run).
            let snapshots = if seed == spec.seeds[0] { RunDir::new(&dir).domain_snapshots()? } else { Vec::new() };
            let last = snapshots.len().saturating_sub(1);
            for (k, (domain, model)) in snapshots.into_iter().enumerate() {
                if k == last && st.finished {
                    // The snapshot after the stream's last domain holds the weights just
                    // evaluated (the run saved it at its final step): the same numbers, bit for bit.
                    after_domain.push((domain, tdp.mean.abs_rel, ndp.mean.abs_rel));
                    continue;
                }
                let sl = RunDir::learner_from(&c, &model)?;
                let (t, n) = eval_pair(&c, &sl, &sets)?;
                after_domain.push((domain, t.mean.abs_rel, n.mean.abs_rel));
            }
            let mean_step_ms = if ms.is_empty() { f64::NAN } else { ms.iter().sum::<f64>() / ms.len() as f64 };
            let cell = Cell {
                method,
                seed,
                tdp,
                ndp,
                after_domain,
                stored: st.replay.entries.len(),
                memory_bytes: st.replay.bytes(),
                mean_step_ms,
                boundaries: st.boundaries.clone(),
            };
            let t = serde_json::to_string_pretty(&cell).map_err(|e| Error::data(&cell_path, e.to_string()))?;
            crate::continual::replay::write_atomic(&cell_path, t.as_bytes())?;
            cells.push(cell);
        }
    }
    let outcome = Outcome { spec: spec.clone(), none, stream_levels, cells, baselines };
    let rp = out.join("results.json");
    let t = serde_json::to_string_pretty(&outcome).map_err(|e| Error::data(&rp, e.to_string()))?;
    std::fs::write(&rp, t).map_err(|e| Error::io(&rp, e))?;
    Ok(outcome)
}

/// Runs every network of `spec`: `[(network spec, its directory, outcome)]`. One network runs
/// in `out` itself (the layout of [`run`]); several run in `out/<network>/`.
pub fn run_networks(spec: &Spec, out: &Path, on_event: &mut dyn FnMut(Event)) -> Result<Vec<(Spec, PathBuf, Outcome)>> {
    let mut all = Vec::new();
    for n in &spec.networks {
        let (s, dir) =
            if spec.networks.len() == 1 { (spec.clone(), out.to_path_buf()) } else { (spec.for_network(*n), out.join(n.name())) };
        let o = run(&s, &dir, on_event)?;
        all.push((s, dir, o));
    }
    Ok(all)
}

/// Mean and population standard deviation (ddof 0) of each metric over `results`.
pub fn mean_std(results: &[&Metrics]) -> (Metrics, Metrics) {
    let owned: Vec<Metrics> = results.iter().map(|m| **m).collect();
    let mean = Metrics::mean(&owned).unwrap_or_default();
    let n = owned.len().max(1) as f64;
    let mut sd = Metrics::default();
    for m in &owned {
        sd.abs_rel += (m.abs_rel - mean.abs_rel).powi(2) / n;
        sd.sq_rel += (m.sq_rel - mean.sq_rel).powi(2) / n;
        sd.rmse += (m.rmse - mean.rmse).powi(2) / n;
        sd.rmse_log += (m.rmse_log - mean.rmse_log).powi(2) / n;
        sd.a1 += (m.a1 - mean.a1).powi(2) / n;
        sd.a2 += (m.a2 - mean.a2).powi(2) / n;
        sd.a3 += (m.a3 - mean.a3).powi(2) / n;
    }
    let s = |x: f64| x.sqrt();
    (
        mean,
        Metrics {
            abs_rel: s(sd.abs_rel),
            sq_rel: s(sd.sq_rel),
            rmse: s(sd.rmse),
            rmse_log: s(sd.rmse_log),
            a1: s(sd.a1),
            a2: s(sd.a2),
            a3: s(sd.a3),
        },
    )
}

/// Per method (table order): (label, TDP mean, TDP std, NDP mean, NDP std, runs), with the
/// pre-trained model first as "none".
pub fn table_rows(o: &Outcome) -> Vec<(String, Metrics, Metrics, Metrics, Metrics, usize)> {
    let mut rows = vec![("none".to_string(), o.none.0.mean, Metrics::default(), o.none.1.mean, Metrics::default(), 1)];
    for m in &o.spec.methods {
        let cells: Vec<&Cell> = o.cells.iter().filter(|c| &c.method == m).collect();
        if cells.is_empty() {
            continue;
        }
        let (tm, ts) = mean_std(&cells.iter().map(|c| &c.tdp.mean).collect::<Vec<_>>());
        let (nm, ns) = mean_std(&cells.iter().map(|c| &c.ndp.mean).collect::<Vec<_>>());
        let label = m.label().to_string();
        rows.push((label, tm, ts, nm, ns, cells.len()));
    }
    rows
}

/// Per-domain AbsRel (mean over seeds) of each row, for the TDP (`ndp = false`) or NDP test set.
pub fn per_domain(o: &Outcome, ndp: bool) -> (Vec<String>, Vec<(String, Vec<f64>)>) {
    let pick = |r: &(EvalResult, EvalResult)| if ndp { r.1.clone() } else { r.0.clone() };
    let domains: Vec<String> = pick(&o.none).per_domain.keys().cloned().collect();
    let mut rows = vec![(
        "none".to_string(),
        domains.iter().map(|d| pick(&o.none).per_domain.get(d).map(|m| m.abs_rel).unwrap_or(f64::NAN)).collect(),
    )];
    for m in &o.spec.methods {
        let cells: Vec<&Cell> = o.cells.iter().filter(|c| &c.method == m).collect();
        if cells.is_empty() {
            continue;
        }
        let mut v = Vec::new();
        for d in &domains {
            let xs: Vec<f64> =
                cells.iter().filter_map(|c| if ndp { &c.ndp } else { &c.tdp }.per_domain.get(d).map(|m| m.abs_rel)).collect();
            v.push(if xs.is_empty() { f64::NAN } else { xs.iter().sum::<f64>() / xs.len() as f64 });
        }
        let label = m.label().to_string();
        rows.push((label, v));
    }
    (domains, rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_experiment_file_resolves_to_a_valid_config() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments");
        let mut n = 0;
        for dir in [root.clone(), root.join("real")] {
            for e in std::fs::read_dir(&dir).unwrap() {
                let p = e.unwrap().path();
                if p.extension().is_some_and(|x| x == "toml") {
                    let spec = Spec::load(&p).unwrap();
                    for net in &spec.networks {
                        let c = spec.for_network(*net).config().unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                        assert_eq!(&c.model.network, net, "{}", p.display());
                        if dir.ends_with("real") {
                            assert_eq!(c.data.dataset, crate::config::Dataset::Real, "{}", p.display());
                            assert!(c.data.kitti_root.is_some(), "{}", p.display());
                        }
                    }
                    n += 1;
                }
            }
        }
        assert!(n >= 12, "{n} experiment files");
    }

    /// FT and Reg. run once unless `online.weight_jitter` seeds them; replaying methods run
    /// with every seed.
    #[test]
    fn methods_without_online_randomness_run_once_unless_jittered() {
        use crate::config::Method;
        let mut cfg = Config::tiny();
        let seeds = [0, 1, 2];
        assert_eq!(method_seeds(Method::Ft, &seeds, &cfg), [0]);
        assert_eq!(method_seeds(Method::Reg, &seeds, &cfg), [0]);
        assert_eq!(method_seeds(Method::Prop, &seeds, &cfg), seeds);
        cfg.online.weight_jitter = 1e-7;
        assert_eq!(method_seeds(Method::Ft, &seeds, &cfg), seeds);
        assert_eq!(method_seeds(Method::Reg, &seeds, &cfg), seeds);
        assert!(cfg.set("online.weight_jitter=-1").is_err());
    }

    #[test]
    fn population_std_by_hand() {
        let a = Metrics { abs_rel: 1.0, a1: 0.5, ..Default::default() };
        let b = Metrics { abs_rel: 3.0, a1: 0.7, ..Default::default() };
        let (m, s) = mean_std(&[&a, &b]);
        assert!((m.abs_rel - 2.0).abs() < 1e-12 && (s.abs_rel - 1.0).abs() < 1e-12);
        assert!((m.a1 - 0.6).abs() < 1e-12 && (s.a1 - 0.1).abs() < 1e-12);
        let (_, s1) = mean_std(&[&a]);
        assert_eq!(s1.abs_rel, 0.0);
    }

    #[test]
    fn shipped_experiment_files_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            if e.path().extension().is_some_and(|x| x == "toml") {
                let s = Spec::load(&e.path()).unwrap();
                s.config().unwrap();
                n += 1;
            }
        }
        assert!(n >= 6);
    }
}
