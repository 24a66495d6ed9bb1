//! The online learner (METHOD.md §3–4): one pass over an ordered stream, batch 1, one Adam step
//! per step, fresh optimiser state, BN in training mode; the continual step (tracker, regulariser,
//! replay) as the configured method prescribes; per-step CSV; checkpoints at every domain change
//! and at the end that hold everything needed to resume exactly.

use super::adam::Adam;
use super::checkpoint;
use super::learner::Learner;
use crate::config::Config;
use crate::continual::replay::{Codec, Index};
use crate::continual::strategy::{Source, replay_source};
use crate::continual::{LossTracker, Method, Regularizer, ReplayStore};
use crate::data::sample::Sample;
use crate::error::{Error, Result};
use crate::rng::SeededRng;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;
use std::time::Instant;

/// Everything of an online run that is not a tensor.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct OnlineState {
    /// Method name.
    pub method: String,
    /// Steps taken.
    pub step: i64,
    /// Next stream position.
    pub position: usize,
    /// Loss tracker.
    pub tracker: LossTracker,
    /// The run's generator.
    pub rng: SeededRng,
    /// Snapshot of the replay index.
    pub replay: Index,
    /// Stream positions at which the domain changed (the first frame of each new domain).
    pub boundaries: Vec<usize>,
    /// Steps whose update was skipped (non-finite loss).
    pub skipped: usize,
    /// Whether the stream was consumed.
    pub finished: bool,
}

/// One step, as logged.
#[derive(Clone, Debug, Serialize)]
pub struct StepRecord {
    /// Step number (1-based).
    pub step: i64,
    /// Stream position of the online frame.
    pub position: usize,
    /// Domain of the online frame.
    pub domain: String,
    /// Self-supervised loss L_t of the trained batch.
    pub loss: f64,
    /// D_t.
    pub d_t: f64,
    /// L_reg (0 without the regulariser).
    pub l_reg: f64,
    /// Whether the step trained on a replay sample instead of the online frame.
    pub replay: bool,
    /// Whether the online frame was stored.
    pub stored: bool,
    /// Replay memory bytes after the step.
    pub memory_bytes: u64,
    /// Replay memory frames after the step.
    pub memory_frames: usize,
    /// Step wall time, ms.
    pub step_ms: f64,
}

/// Inputs of an online run.
pub struct OnlineInputs<'a> {
    /// The ordered stream.
    pub stream: &'a [Sample],
    /// The pre-training set (replay source).
    pub pretrain_set: &'a [Sample],
    /// Initial tracker statistics (μ, σ²): the end of pre-training.
    pub tracker_init: (f64, f64),
    /// Stop (with a checkpoint) after this many steps in this call, to test resuming.
    pub stop_after: Option<usize>,
}

fn codec(cfg: &Config) -> Codec {
    if cfg.online.codec == "jpeg" { Codec::Jpeg(cfg.online.jpeg_quality) } else { Codec::Png }
}

/// Runs (or resumes) online learning of `learner` over `inputs.stream`, in `run_dir`
/// (`online.csv`, `checkpoint/`, `replay/`, `domains/NN-<domain>/model.safetensors` after each
/// domain). Returns the learner and the final state.
pub fn run_online(
    cfg: &Config,
    mut learner: Learner,
    inputs: &OnlineInputs,
    run_dir: &Path,
    on_step: &mut dyn FnMut(&StepRecord),
) -> Result<(Learner, OnlineState)> {
    let method = Method::parse(&cfg.online.method)?;
    let o = &cfg.online;
    std::fs::create_dir_all(run_dir).map_err(|e| Error::io(run_dir, e))?;
    cfg.save(&run_dir.join("config.toml"))?;
    let mut opt = Adam::new(learner.vs(), o.lr, o.beta1, o.beta2);
    let mut reg = Regularizer::new(learner.vs(), o.gamma);
    let mut store = ReplayStore::open(&run_dir.join("replay"), o.memory_bytes, o.memory_frames, codec(cfg))?;
    let ck = run_dir.join("checkpoint");
    let resuming = ck.join("online_state.json").exists();
    let mut state = if resuming {
        let text = std::fs::read_to_string(ck.join("online_state.json")).map_err(|e| Error::io(ck.join("online_state.json"), e))?;
        let st: OnlineState = serde_json::from_str(&text).map_err(|e| Error::data(ck.join("online_state.json"), e.to_string()))?;
        if st.method != method.name() {
            return Err(Error::config(
                "online.method",
                format!("{} holds a '{}' run, the config asks for '{}'", run_dir.display(), st.method, method.name()),
            ));
        }
        checkpoint::load_model(&ck, learner.vs_mut())?;
        opt.load_state(checkpoint::load_group(&ck, "optim")?, st.step)?;
        reg.load_state(&checkpoint::load_group(&ck, "anchor")?)?;
        store.restore(st.replay.clone())?;
        store.collect_garbage()?;
        st
    } else {
        let _ = store.collect_garbage();
        OnlineState {
            method: method.name().into(),
            step: 0,
            position: 0,
            tracker: LossTracker::new(inputs.tracker_init.0, inputs.tracker_init.1, o.tracker_alpha, o.tracker_old_mean),
            rng: SeededRng::derive(cfg.online.seed, 0x0A11_4E),
            replay: Index::default(),
            boundaries: Vec::new(),
            skipped: 0,
            finished: false,
        }
    };
    let csv_path = run_dir.join("online.csv");
    if resuming && csv_path.exists() {
        // Rows logged after the checkpoint (a crash between checkpoints) are redone: drop them.
        let text = std::fs::read_to_string(&csv_path).map_err(|e| Error::io(&csv_path, e))?;
        let keep: Vec<&str> = text.lines().take(state.step as usize + 1).collect();
        std::fs::write(&csv_path, keep.join("\n") + "\n").map_err(|e| Error::io(&csv_path, e))?;
    }
    let mut csv = std::fs::OpenOptions::new()
        .create(true)
        .append(resuming)
        .write(true)
        .truncate(!resuming)
        .open(&csv_path)
        .map_err(|e| Error::io(&csv_path, e))?;
    if !resuming {
        writeln!(csv, "step,position,domain,loss,d_t,l_reg,replay,stored,memory_bytes,memory_frames,step_ms")
            .map_err(|e| Error::io(&csv_path, e))?;
    }
    let save = |state: &mut OnlineState, learner: &Learner, opt: &Adam, reg: &Regularizer, store: &ReplayStore| -> Result<()> {
        state.replay = store.index.clone();
        checkpoint::save_parts(
            &ck,
            learner.vs(),
            &[("optim", opt.state_tensors()), ("anchor", reg.state_tensors())],
            "online_state.json",
            state,
        )?;
        store.collect_garbage()?;
        Ok(())
    };
    let n = inputs.stream.len();
    let mut done_here = 0usize;
    while state.position < n {
        if inputs.stop_after.is_some_and(|k| done_here >= k) {
            save(&mut state, &learner, &opt, &reg, &store)?;
            return Ok((learner, state));
        }
        let t0 = Instant::now();
        let pos = state.position;
        let online = &inputs.stream[pos];
        if pos > 0 && inputs.stream[pos - 1].domain() != online.domain() && !state.boundaries.contains(&pos) {
            state.boundaries.push(pos);
        }
        // Which data this step trains on.
        let draw = |rng: &mut SeededRng| -> Result<Sample> {
            match replay_source(method, store.len(), rng) {
                Source::Stored => store.get(rng.below(store.len())),
                Source::Pretrain => inputs
                    .pretrain_set
                    .get(rng.below(inputs.pretrain_set.len()))
                    .cloned()
                    .ok_or_else(|| Error::config("online", "replay needs a non-empty pre-training set")),
            }
        };
        let mut replayed: Vec<Sample> = Vec::new();
        let mut replay_step = false;
        if method.replays() {
            if cfg.online.mixing == "batch" {
                for _ in 0..cfg.online.replay_k {
                    replayed.push(draw(&mut state.rng)?);
                }
            } else if state.rng.chance(cfg.online.replay_probability) {
                replayed.push(draw(&mut state.rng)?);
                replay_step = true;
            }
        }
        // The online frame trains unless a coin-flip replay step replaced it.
        let mut refs: Vec<&Sample> = if replay_step { Vec::new() } else { vec![online] };
        refs.extend(replayed.iter());
        opt.zero_grad();
        let (loss, _terms) = learner.loss(&refs, cfg.loss.sfm_smooth_online)?;
        let l_t = loss.double_value(&[]);
        let d_t = state.tracker.distance(l_t);
        let mut l_reg = 0.0;
        let mut stored = false;
        if l_t.is_finite() {
            loss.backward();
            if method.regularises() {
                // γ·D_t·L_reg: its gradient is added to the loss's, and the anchor moves to θ_t.
                l_reg = reg.apply(reg.gamma * d_t);
            }
            opt.step();
            if !replay_step || cfg.online.tracker_on_replay {
                state.tracker.update(l_t);
            }
            if !replay_step && method.stores() && d_t > 1.0 {
                stored = store.admit(online, &mut state.rng)?.stored;
            }
        } else {
            state.skipped += 1;
            tracing::warn!("non-finite loss at stream position {pos} ({}): update skipped", online.id());
        }
        state.step += 1;
        state.position += 1;
        done_here += 1;
        let rec = StepRecord {
            step: state.step,
            position: pos,
            domain: online.domain().to_string(),
            loss: l_t,
            d_t,
            l_reg,
            replay: replay_step,
            stored,
            memory_bytes: store.bytes(),
            memory_frames: store.len(),
            step_ms: t0.elapsed().as_secs_f64() * 1e3,
        };
        writeln!(
            csv,
            "{},{},{},{:.6},{:.6},{:.6},{},{},{},{},{:.2}",
            rec.step,
            rec.position,
            rec.domain,
            rec.loss,
            rec.d_t,
            rec.l_reg,
            rec.replay as u8,
            rec.stored as u8,
            rec.memory_bytes,
            rec.memory_frames,
            rec.step_ms
        )
        .map_err(|e| Error::io(&csv_path, e))?;
        on_step(&rec);
        let domain_ends = state.position == n || inputs.stream[state.position].domain() != online.domain();
        if domain_ends {
            let k = state.boundaries.len();
            let snap = run_dir.join("domains").join(format!("{k:02}-{}", online.domain()));
            std::fs::create_dir_all(&snap).map_err(|e| Error::io(&snap, e))?;
            learner.vs().save(snap.join("model.safetensors")).map_err(|e| Error::Data { path: snap.clone(), message: e.to_string() })?;
        }
        if domain_ends || (cfg.online.checkpoint_every > 0 && state.step as usize % cfg.online.checkpoint_every == 0) {
            state.finished = state.position == n;
            save(&mut state, &learner, &opt, &reg, &store)?;
        }
    }
    state.finished = true;
    Ok((learner, state))
}

/// D_t around each true domain boundary of a run: for a boundary at stream position p, the
/// largest D_t of online steps in [p, p + window) against the median D_t of all online steps.
#[derive(Clone, Debug, Serialize)]
pub struct BoundarySpike {
    /// Boundary stream position.
    pub position: usize,
    /// Domain that starts there.
    pub domain: String,
    /// Largest D_t within the window after it.
    pub max_d_t: f64,
    /// Median D_t over the run's online steps.
    pub median_d_t: f64,
    /// Rank of that D_t among all online steps (1 = largest).
    pub rank: usize,
}

/// Reads `online.csv` of a run and measures the spikes at `boundaries`.
pub fn boundary_spikes(csv: &Path, boundaries: &[usize], window: usize) -> Result<Vec<BoundarySpike>> {
    let text = std::fs::read_to_string(csv).map_err(|e| Error::io(csv, e))?;
    let mut rows = Vec::new();
    for (i, l) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        if f.len() < 8 {
            return Err(Error::data(csv, format!("line {}: too few fields", i + 1)));
        }
        let pos: usize = f[1].parse().map_err(|_| Error::data(csv, format!("line {}: bad position", i + 1)))?;
        let d: f64 = f[4].parse().map_err(|_| Error::data(csv, format!("line {}: bad d_t", i + 1)))?;
        let replay = f[6] == "1";
        if !replay && d.is_finite() {
            rows.push((pos, f[2].to_string(), d));
        }
    }
    let mut all: Vec<f64> = rows.iter().map(|r| r.2).collect();
    let median = crate::eval::metrics::median(&mut all.clone());
    all.sort_by(|a, b| b.total_cmp(a));
    Ok(boundaries
        .iter()
        .filter_map(|&b| {
            let near: Vec<&(usize, String, f64)> = rows.iter().filter(|r| r.0 >= b && r.0 < b + window).collect();
            let best = near.iter().max_by(|x, y| x.2.total_cmp(&y.2))?;
            let rank = all.iter().position(|&v| v <= best.2).unwrap_or(all.len()) + 1;
            Some(BoundarySpike { position: b, domain: best.1.clone(), max_d_t: best.2, median_d_t: median, rank })
        })
        .collect())
}
