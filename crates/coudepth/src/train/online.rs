//! The online learner (METHOD.md §3–4): one pass over an ordered stream, batch 1, one Adam step
//! per step, fresh optimiser state, BN in training mode; the continual step (tracker, regulariser,
//! replay) as the configured method prescribes; per-step CSV; checkpoints at every domain change
//! and at the end that hold everything needed to resume exactly.

use super::adam::Adam;
use super::checkpoint;
use super::learner::Learner;
use super::step::ContinualStep;
use crate::config::Config;
use crate::continual::replay::{Codec, Index};
use crate::continual::strategy::{Source, replay_source};
use crate::continual::{LossTracker, Method, Regularizer, ReplayStore};
use crate::data::sample::Sample;
use crate::error::{Error, Result};
use crate::rng::SeededRng;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::Tensor;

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
    /// Replay samples dropped from the store because their file was missing, of the wrong size,
    /// failed its checksum or did not decode (each logged with its file).
    #[serde(default)]
    pub replay_dropped: usize,
    /// D_t of the last online (non-replay) step: the stream's novelty, which weighs the
    /// penalty on replay steps with `online.replay_step_dt = "stream"`.
    #[serde(default)]
    pub last_online_dt: f64,
    /// State of the program driving the session (e.g. `coudepth stream`'s counters), saved in the
    /// same checkpoint.
    #[serde(default)]
    pub extra: serde_json::Value,
}

/// One step, as logged.
#[derive(Clone, Debug, PartialEq, Serialize)]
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
    /// Whether the update was applied.
    pub update: Update,
}

/// Inputs of an online run.
pub struct OnlineInputs<'a> {
    /// The ordered stream.
    pub stream: &'a dyn SampleSet,
    /// The pre-training set (replay source).
    pub pretrain_set: &'a dyn SampleSet,
    /// Initial tracker statistics (μ, σ²): the end of pre-training.
    pub tracker_init: (f64, f64),
    /// Stop (with a checkpoint) after this many steps in this call, to test resuming.
    pub stop_after: Option<usize>,
}

pub use crate::data::sets::SampleSet;

/// When an online step's update is refused (deployment guard, `coudepth stream`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Guard {
    /// Refuse a loss above μ + k·σ of the tracker…
    pub sigma_k: f64,
    /// …that is also above this absolute value.
    pub abs_cap: f64,
}

/// What happened to a step's update.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Update {
    /// Backward, continual step and optimiser step were applied.
    Applied,
    /// The loss was NaN or infinite: nothing was applied.
    NonFinite,
    /// The loss exceeded the guard: nothing was applied.
    Diverged,
    /// The update was applied but left non-finite weights (checked under a guard only): the
    /// caller must roll back.
    NonFiniteWeights,
}

impl Update {
    const ALL: [Update; 4] = [Update::Applied, Update::NonFinite, Update::Diverged, Update::NonFiniteWeights];

    /// Lower-case name, for CSVs.
    pub fn name(self) -> &'static str {
        match self {
            Update::Applied => "ok",
            Update::NonFinite => "nonfinite",
            Update::Diverged => "diverged",
            Update::NonFiniteWeights => "nonfinite-weights",
        }
    }

    /// The update of a CSV name.
    pub fn parse(s: &str) -> Option<Update> {
        Update::ALL.into_iter().find(|u| u.name() == s)
    }
}

impl StepRecord {
    /// The header of `online.csv`: one row per [`StepRecord`], in field order.
    pub const CSV_HEADER: &'static str = "step,position,domain,loss,d_t,l_reg,replay,stored,memory_bytes,memory_frames,step_ms,update";

    /// The record as an `online.csv` row (losses to 6 decimals, flags as 0/1, ms to 2 decimals;
    /// a comma in a domain name becomes `;`).
    pub fn csv_line(&self) -> String {
        format!(
            "{},{},{},{:.6},{:.6},{:.6},{},{},{},{},{:.2},{}",
            self.step,
            self.position,
            self.domain.replace(',', ";"),
            self.loss,
            self.d_t,
            self.l_reg,
            self.replay as u8,
            self.stored as u8,
            self.memory_bytes,
            self.memory_frames,
            self.step_ms,
            self.update.name()
        )
    }

    /// Parses an `online.csv` row written by [`Self::csv_line`]; the error says which field.
    pub fn parse_csv_line(line: &str) -> std::result::Result<StepRecord, String> {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 12 {
            return Err(format!("{} fields, expected 12 ({})", f.len(), Self::CSV_HEADER));
        }
        fn num<T: std::str::FromStr>(f: &[&str], i: usize, what: &str) -> std::result::Result<T, String> {
            f[i].parse().map_err(|_| format!("bad {what} '{}'", f[i]))
        }
        let flag = |i: usize, what: &str| match f[i] {
            "0" => Ok(false),
            "1" => Ok(true),
            x => Err(format!("bad {what} '{x}' (expected 0 or 1)")),
        };
        Ok(StepRecord {
            step: num(&f, 0, "step")?,
            position: num(&f, 1, "position")?,
            domain: f[2].to_string(),
            loss: num(&f, 3, "loss")?,
            d_t: num(&f, 4, "d_t")?,
            l_reg: num(&f, 5, "l_reg")?,
            replay: flag(6, "replay")?,
            stored: flag(7, "stored")?,
            memory_bytes: num(&f, 8, "memory_bytes")?,
            memory_frames: num(&f, 9, "memory_frames")?,
            step_ms: num(&f, 10, "step_ms")?,
            update: Update::parse(f[11]).ok_or_else(|| format!("bad update '{}'", f[11]))?,
        })
    }
}

/// Reads a run's `online.csv` (the one reader of the one schema, [`StepRecord::CSV_HEADER`]);
/// an error names the file and the line at fault.
pub fn read_log(path: &Path) -> Result<Vec<StepRecord>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h == StepRecord::CSV_HEADER => {}
        _ => return Err(Error::data(path, format!("line 1: expected the header {}", StepRecord::CSV_HEADER))),
    }
    lines
        .filter(|(_, l)| !l.is_empty())
        .map(|(i, l)| StepRecord::parse_csv_line(l).map_err(|m| Error::data(path, format!("line {}: {m}", i + 1))))
        .collect()
}

fn codec(cfg: &Config) -> Codec {
    if cfg.online.codec == crate::config::FrameCodec::Jpeg { Codec::Jpeg(cfg.online.jpeg_quality) } else { Codec::Png }
}

/// The online learner as a value: the networks, Adam, the regulariser's anchor, the replay store,
/// the tracker and the run's generator, stepped one online sample at a time and checkpointed
/// into its run folder (`online.csv`, `checkpoint/`, `replay/`). Opening a folder that holds a
/// checkpoint resumes it exactly.
pub struct OnlineSession<'a> {
    cfg: Config,
    method: Method,
    /// The networks.
    pub learner: Learner,
    cont: ContinualStep,
    /// The replay memory.
    pub store: ReplayStore,
    /// Counters, tracker, generator, replay index.
    pub state: OnlineState,
    pretrain_set: &'a dyn SampleSet,
    run_dir: PathBuf,
    buffers: Vec<Tensor>,
    csv: std::fs::File,
    csv_path: PathBuf,
    /// Fewer libtorch threads while other processes keep cores busy (`runtime.under_contention`).
    governor: crate::device::ThreadGovernor,
    _lock: crate::lock::FolderLock,
}

impl<'a> OnlineSession<'a> {
    /// Opens (or resumes) an online run of `learner` in `run_dir`. `tracker_init` is (μ, σ²) at the
    /// end of pre-training; it is ignored when resuming.
    pub fn open(
        cfg: &Config,
        mut learner: Learner,
        pretrain_set: &'a dyn SampleSet,
        tracker_init: (f64, f64),
        run_dir: &Path,
    ) -> Result<Self> {
        let method = cfg.online.method;
        let o = &cfg.online;
        // One owner per folder, before anything in it is read or written.
        let lock = crate::lock::FolderLock::acquire(run_dir)?;
        cfg.save(&run_dir.join("config.toml"))?;
        let ck = run_dir.join("checkpoint");
        let resuming = checkpoint::exists(&ck, STATE_FILE);
        if !resuming && o.weight_jitter > 0.0 {
            // Before the regulariser takes its anchor: the jittered weights are the start.
            jitter_weights(&learner, o.weight_jitter, o.seed);
        }
        let mut cont = ContinualStep::new(&learner, o, method.regularises());
        // The store starts empty: its contents are the checkpoint's snapshot when resuming, never
        // an `index.json` left by an attempt that died before its first checkpoint.
        let mut store = ReplayStore::fresh(&run_dir.join("replay"), o.memory_bytes, o.memory_frames, codec(cfg))?;
        let state = if resuming {
            let st = read_state(&ck)?;
            if st.method != method.name() {
                return Err(Error::config(
                    "online.method",
                    format!("{} holds a '{}' run, the config asks for '{}'", run_dir.display(), st.method, method.name()),
                ));
            }
            let mut st = load_checkpoint(&ck, &mut learner, &mut cont.opt, &mut cont.reg)?;
            st.replay_dropped += store.restore(st.replay.clone())?;
            store.collect_garbage()?;
            st
        } else {
            store.collect_garbage()?;
            OnlineState {
                method: method.name().into(),
                step: 0,
                position: 0,
                tracker: LossTracker::new(tracker_init.0, tracker_init.1, o.tracker_alpha, o.tracker_old_mean),
                rng: SeededRng::derive(cfg.online.seed, 0x0A11_4E),
                replay: Index::default(),
                boundaries: Vec::new(),
                skipped: 0,
                finished: false,
                replay_dropped: 0,
                last_online_dt: 0.0,
                extra: serde_json::Value::Null,
            }
        };
        let csv_path = run_dir.join("online.csv");
        // Rows logged after the checkpoint (a crash between checkpoints) are redone: drop them.
        let csv = super::open_csv(&csv_path, StepRecord::CSV_HEADER, resuming.then_some(state.step as usize))?;
        // The BN running statistics (non-trainable variables), restored after a refused step.
        let buffers = learner.buffers();
        Ok(OnlineSession {
            buffers,
            cfg: cfg.clone(),
            method,
            learner,
            cont,
            store,
            state,
            pretrain_set,
            run_dir: run_dir.to_path_buf(),
            csv,
            csv_path,
            governor: crate::device::ThreadGovernor::new(cfg.runtime.under_contention),
            _lock: lock,
        })
    }

    /// Whether the folder was resumed from a checkpoint (steps were already taken).
    pub fn resumed(&self) -> bool {
        self.state.step > 0
    }

    /// The run folder.
    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    /// Writes the whole learner state to `checkpoint/` (replacing the previous checkpoint as a
    /// whole), then deletes replay files no index names any more.
    /// A state with a non-finite weight, moment, anchor or tracker statistic is refused
    /// ([`Error::NonFinite`]) and nothing is written: the last checkpoint stays a finite state.
    pub fn save(&mut self) -> Result<()> {
        if let Some(what) = self.first_non_finite() {
            return Err(Error::NonFinite { what });
        }
        self.state.replay = self.store.index.clone();
        self.csv.flush().map_err(|e| Error::io(&self.csv_path, e))?;
        checkpoint::save_parts(
            &self.run_dir.join("checkpoint"),
            self.learner.vs(),
            &[("optim", self.cont.opt.state_tensors()), ("anchor", self.cont.reg.state_tensors())],
            STATE_FILE,
            &self.state,
        )?;
        self.store.collect_garbage()?;
        Ok(())
    }

    /// Rolls the networks, the optimiser moments and the anchor back to the last checkpoint (the
    /// last good state); the tracker is restored too. The replay store, the counters and the
    /// generator keep their current values, so stored samples are not lost.
    pub fn rollback(&mut self) -> Result<()> {
        let ck = self.run_dir.join("checkpoint");
        let saved = load_checkpoint(&ck, &mut self.learner, &mut self.cont.opt, &mut self.cont.reg)?;
        self.state.tracker = saved.tracker;
        Ok(())
    }

    /// The first non-finite part of the learner's state (a weight, an Adam moment, the anchor,
    /// the tracker's statistics), by name.
    fn first_non_finite(&self) -> Option<String> {
        let tr = &self.state.tracker;
        if !(tr.mean.is_finite() && tr.var.is_finite()) {
            return Some(format!("the loss tracker (mean {}, variance {})", tr.mean, tr.var));
        }
        let vars = self.learner.vs().variables();
        let (opt, anchor) = (self.cont.opt.state_tensors(), self.cont.reg.state_tensors());
        checkpoint::first_non_finite(vars.iter().map(|(n, t)| (n.as_str(), t)))
            .map(|n| format!("weight {n}"))
            .or_else(|| checkpoint::first_non_finite(opt.iter().map(|(n, t)| (n.as_str(), t))).map(|n| format!("Adam moment {n}")))
            .or_else(|| checkpoint::first_non_finite(anchor.iter().map(|(n, t)| (n.as_str(), t))).map(|n| format!("anchor {n}")))
    }

    /// A stored sample, or `None` when the store is empty. A sample that cannot be read (missing
    /// file, checksum mismatch, undecodable) is dropped from the store — logged and counted in
    /// `state.replay_dropped` — and another one is drawn, so one bad file never stops learning.
    fn draw_stored(&mut self) -> Result<Option<Sample>> {
        while !self.store.is_empty() {
            let i = self.state.rng.below(self.store.len());
            match self.store.get(i) {
                Ok(s) => return Ok(Some(s)),
                Err(e @ (Error::Data { .. } | Error::Io { .. } | Error::Image { .. })) => {
                    tracing::warn!("replay sample in slot {i} dropped from the store: {e}");
                    self.store.forget(i)?;
                    self.state.replay_dropped += 1;
                }
                Err(e) => return Err(e),
            }
        }
        Ok(None)
    }

    fn draw(&mut self) -> Result<Option<Sample>> {
        let stored = self.store.len();
        match replay_source(self.method, stored, &mut self.state.rng) {
            Source::Stored => self.draw_stored(),
            Source::Pretrain => match crate::data::sets::draw_index(self.pretrain_set, self.cfg.online.replay_pool, &mut self.state.rng) {
                None => self.draw_stored(),
                Some(i) => Ok(Some(self.pretrain_set.sample(i)?)),
            },
        }
    }

    /// One online step on `online` (its stream position is `state.position`): the strategy picks
    /// the training data, the loss gives L_t and D_t, then — unless the loss is non-finite or
    /// `guard` refuses it — backward, the continual step and Adam; the tracker update and the
    /// replay admission (D_t > 1). Logs a CSV row and advances the position.
    pub fn step(&mut self, online: &Sample, guard: Option<&Guard>) -> Result<StepRecord> {
        self.governor.tick();
        let t0 = Instant::now();
        let cfg = &self.cfg;
        let pos = self.state.position;
        let mut replayed: Vec<Sample> = Vec::new();
        let mut replay_step = false;
        if self.method.replays() {
            if cfg.online.mixing == crate::config::Mixing::Batch {
                for _ in 0..cfg.online.replay_k {
                    if let Some(s) = self.draw()? {
                        replayed.push(s);
                    }
                }
            } else if self.state.rng.chance(cfg.online.replay_probability) {
                if let Some(s) = self.draw()? {
                    replayed.push(s);
                    replay_step = true;
                }
            }
        }
        // The online frame trains unless a coin-flip replay step replaced it.
        let mut refs: Vec<&Sample> = if replay_step { Vec::new() } else { vec![online] };
        refs.extend(replayed.iter());
        // With a guard, the BN running statistics are kept so that a refused step leaves the
        // whole model as it was (the training forward updates them).
        let saved_buffers: Vec<Tensor> = if guard.is_some() { self.buffers.iter().map(|t| t.copy()).collect() } else { Vec::new() };
        let (loss, l_t) = self.cont.loss(&self.learner, &refs, self.cfg.loss.sfm_smooth_online)?;
        let d_t = self.state.tracker.distance(l_t);
        let mut l_reg = 0.0;
        let mut stored = false;
        let tr = &self.state.tracker;
        let mut update = if !l_t.is_finite() {
            Update::NonFinite
        } else if guard.is_some_and(|g| l_t > tr.mean + g.sigma_k * tr.var.max(0.0).sqrt() && l_t > g.abs_cap) {
            Update::Diverged
        } else {
            Update::Applied
        };
        if update == Update::Applied {
            // The penalty's novelty: this batch's D_t, or on a replay step optionally the
            // stream's (a replayed frame of another domain is no novelty of the stream).
            let stream_dt = replay_step && self.cfg.online.replay_step_dt == crate::config::ReplayStepDt::Stream;
            l_reg = self.cont.update(&loss, if stream_dt { self.state.last_online_dt } else { d_t });
            if !replay_step {
                self.state.last_online_dt = d_t;
            }
            if !replay_step || self.cfg.online.tracker_on_replay {
                self.state.tracker.update(l_t);
            }
            if !replay_step && self.method.stores() && d_t > 1.0 {
                stored = self.store.admit(online, &mut self.state.rng)?.stored;
            }
            // Under a guard (deployment), a finite loss whose update still poisoned the weights
            // is reported, so that the caller rolls back before serving depth from them.
            if guard.is_some() {
                let vars = self.learner.vs().trainable_variables();
                if checkpoint::first_non_finite(vars.iter().map(|t| ("", t))).is_some() {
                    tracing::warn!("the update at stream position {pos} ({}) left non-finite weights", online.id());
                    update = Update::NonFiniteWeights;
                }
            }
        } else {
            Learner::restore_buffers(&self.buffers, &saved_buffers);
            self.state.skipped += 1;
            tracing::warn!("{} loss {l_t:.4} at stream position {pos} ({}): update skipped", update.name(), online.id());
        }
        self.state.step += 1;
        self.state.position += 1;
        let rec = StepRecord {
            step: self.state.step,
            position: pos,
            domain: online.domain().to_string(),
            loss: l_t,
            d_t,
            l_reg,
            replay: replay_step,
            stored,
            memory_bytes: self.store.bytes(),
            memory_frames: self.store.len(),
            step_ms: t0.elapsed().as_secs_f64() * 1e3,
            update,
        };
        writeln!(self.csv, "{}", rec.csv_line()).map_err(|e| Error::io(&self.csv_path, e))?;
        Ok(rec)
    }

    /// Saves the model as `domains/NN-<domain>/model.safetensors` (NN = boundaries so far).
    pub fn snapshot_domain(&self, domain: &str) -> Result<()> {
        let k = self.state.boundaries.len();
        let snap = self.run_dir.join("domains").join(format!("{k:02}-{domain}"));
        std::fs::create_dir_all(&snap).map_err(|e| Error::io(&snap, e))?;
        self.learner.vs().save(snap.join("model.safetensors")).map_err(|e| Error::Data { path: snap.clone(), message: e.to_string() })
    }

    /// The learner and the state, closing the session.
    pub fn into_parts(self) -> (Learner, OnlineState) {
        (self.learner, self.state)
    }
}

/// The state file of an online checkpoint.
pub const STATE_FILE: &str = "online_state.json";

/// Loads an online checkpoint `ck` into the learner, Adam and the regulariser's anchor; returns
/// its state. The one loading path of a resume, a roll-back and `coudepth stream --check`: names
/// and shapes must match, and a non-finite tensor or tracker statistic is an error naming the
/// file.
pub fn load_checkpoint(ck: &Path, learner: &mut Learner, opt: &mut Adam, reg: &mut Regularizer) -> Result<OnlineState> {
    let st = read_state(ck)?;
    let cur = checkpoint::current(ck);
    if !(st.tracker.mean.is_finite() && st.tracker.var.is_finite()) {
        return Err(Error::data(cur.join(STATE_FILE), "non-finite loss-tracker statistics"));
    }
    checkpoint::load_model(ck, learner.vs_mut())?;
    let vars = learner.vs().variables();
    if let Some(n) = checkpoint::first_non_finite(vars.iter().map(|(n, t)| (n.as_str(), t))) {
        return Err(Error::data(cur.join("model.safetensors"), format!("tensor {n} holds non-finite values")));
    }
    for g in ["optim", "anchor"] {
        let t = checkpoint::load_group(ck, g)?;
        if let Some(n) = checkpoint::first_non_finite(t.iter().map(|(n, t)| (n.as_str(), t))) {
            return Err(Error::data(cur.join(format!("{g}.safetensors")), format!("tensor {n} holds non-finite values")));
        }
        if g == "optim" { opt.load_state(t, st.step)? } else { reg.load_state(&t)? }
    }
    Ok(st)
}

/// Reads the [`OnlineState`] of the checkpoint folder `ck` (or of `ck.old` after an interrupted
/// save).
pub fn read_state(ck: &Path) -> Result<OnlineState> {
    let sp = checkpoint::current(ck).join(STATE_FILE);
    let text = std::fs::read_to_string(&sp).map_err(|e| Error::io(&sp, e))?;
    serde_json::from_str(&text).map_err(|e| Error::data(&sp, e.to_string()))
}

/// `online.weight_jitter`: every trainable parameter θ of `learner` becomes θ·(1 + eps·z), with
/// z ~ N(0, 1) drawn element by element, parameters in name order, from a ChaCha8 stream of
/// `seed` (not libtorch's generator, so the draw does not depend on what else ran). BN running
/// statistics are left as they are. The factor is formed in f32: at ε near f32's resolution
/// (1.2e-7, the demo's 1e-7) it rounds to 1 or a few ulps off it, so each weight moves by 0 or a
/// few ulps; any such move is enough to set FT's chaotic trajectory on another course.
pub fn jitter_weights(learner: &Learner, eps: f64, seed: u64) {
    let mut rng = SeededRng::derive(seed, 0x717_7E2);
    for (_, mut t) in crate::model::trainable(learner.vs()) {
        let n = t.numel();
        let z: Vec<f32> = (0..n).map(|_| (1.0 + eps * rng.normal()) as f32).collect();
        let f = Tensor::from_slice(&z).view(t.size().as_slice()).to_kind(t.kind()).to_device(t.device());
        tch::no_grad(|| {
            let _ = t.g_mul_(&f);
        });
    }
}

/// Runs (or resumes) online learning of `learner` over `inputs.stream`, in `run_dir`
/// (`online.csv`, `checkpoint/`, `replay/`, `domains/NN-<domain>/model.safetensors` after each
/// domain). Returns the learner and the final state.
pub fn run_online(
    cfg: &Config,
    learner: Learner,
    inputs: &OnlineInputs,
    run_dir: &Path,
    on_step: &mut dyn FnMut(&StepRecord),
) -> Result<(Learner, OnlineState)> {
    let mut session = OnlineSession::open(cfg, learner, inputs.pretrain_set, inputs.tracker_init, run_dir)?;
    let stream = inputs.stream;
    let n = stream.count();
    let mut done_here = 0usize;
    while session.state.position < n {
        if inputs.stop_after.is_some_and(|k| done_here >= k) {
            session.save()?;
            return Ok(session.into_parts());
        }
        let pos = session.state.position;
        let online = stream.sample(pos)?;
        if pos > 0 && stream.domain(pos - 1)? != online.domain() && !session.state.boundaries.contains(&pos) {
            session.state.boundaries.push(pos);
        }
        let rec = session.step(&online, None)?;
        done_here += 1;
        on_step(&rec);
        let p = session.state.position;
        let domain_ends = p == n || stream.domain(p)? != online.domain();
        if domain_ends {
            session.snapshot_domain(online.domain())?;
        }
        if domain_ends || (cfg.online.checkpoint_every > 0 && session.state.step as usize % cfg.online.checkpoint_every == 0) {
            session.state.finished = p == n;
            session.save()?;
        }
    }
    session.state.finished = true;
    Ok(session.into_parts())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synthetic::{Domain, Sequence};

    fn frames(domain: &str, n: usize, cfg: &Config) -> Vec<Sample> {
        let seq = Sequence::new(Domain::parse(domain).unwrap_or_else(|e| panic!("{e}")), 2, n);
        (0..n).map(|i| Sample::Stereo(seq.stereo(i, cfg.data.width, cfg.data.height))).collect()
    }

    /// `online.weight_jitter`: relative changes ε·z with z standard normal (mean ≈ 0, std ≈ ε
    /// over the network's parameters), the same for the same seed and others for another, BN
    /// running statistics untouched; a session applies it at a fresh start and not on resume.
    #[test]
    fn weight_jitter_is_relative_seeded_and_only_at_a_fresh_start() {
        let tiny = Config::tiny();
        let base = Learner::new(&tiny, tch::Device::Cpu).unwrap();
        let copy = |l: &Learner| {
            let mut c = Learner::new(&tiny, tch::Device::Cpu).unwrap();
            c.vs_mut().copy(l.vs()).unwrap();
            c
        };
        let flat = |l: &Learner| -> Vec<f64> {
            crate::model::trainable(l.vs())
                .iter()
                .flat_map(|(_, t)| Vec::<f64>::try_from(t.to_kind(tch::Kind::Double).flatten(0, -1)).unwrap())
                .collect()
        };
        let eps = 0.01;
        let a = copy(&base);
        jitter_weights(&a, eps, 7);
        let (x0, x1) = (flat(&base), flat(&a));
        let rel: Vec<f64> = x0.iter().zip(&x1).filter(|(b, _)| b.abs() > 1e-6).map(|(b, a)| (a - b) / b).collect();
        let n = rel.len() as f64;
        let mean = rel.iter().sum::<f64>() / n;
        let std = (rel.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!(n > 10_000.0, "{n}");
        // Standard error of the mean ε/√n < 1e-4 here; of the std about ε/√(2n).
        assert!(mean.abs() < 5e-4 && (std - eps).abs() < 5e-4, "mean {mean}, std {std}");
        let b = copy(&base);
        jitter_weights(&b, eps, 7);
        assert_eq!(flat(&b), x1);
        let c = copy(&base);
        jitter_weights(&c, eps, 8);
        assert_ne!(flat(&c), x1);
        let av = a.vs().variables();
        for (name, t) in base.vs().variables().into_iter().filter(|(_, t)| !t.requires_grad()) {
            assert!(t.equal(&av[&name]), "{name}");
        }
        // A session: jittered at its fresh start with the online seed, not again on resume.
        let mut cfg = tiny.clone();
        cfg.online.weight_jitter = eps;
        cfg.online.seed = 7;
        let pre = frames("highway", 2, &cfg);
        let d = tempfile::tempdir().unwrap();
        let mut s = OnlineSession::open(&cfg, copy(&base), &pre, (0.5, 0.1), d.path()).unwrap();
        s.save().unwrap();
        let (l1, _) = s.into_parts();
        assert_eq!(flat(&l1), x1);
        let s = OnlineSession::open(&cfg, copy(&base), &pre, (0.5, 0.1), d.path()).unwrap();
        let (l2, _) = s.into_parts();
        assert_eq!(flat(&l2), x1);
    }

    #[test]
    fn a_step_keeps_the_methods_invariants() {
        let mut cfg = Config::tiny();
        cfg.online.method = crate::config::Method::Prop;
        crate::rng::seed_torch(4);
        let learner = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        let pre = frames("highway", 4, &cfg);
        // Online frames of two domains, and a tracker started far below their loss, so that
        // frames are novel and admissions happen.
        let mut online = frames("city", 20, &cfg);
        online.extend(frames("rooms", 20, &cfg));
        let d = tempfile::tempdir().unwrap();
        let mut s = OnlineSession::open(&cfg, learner, &pre, (0.05, 0.001), d.path()).unwrap();
        let (mut replays, mut stored) = (0, 0);
        for (k, x) in online.iter().enumerate() {
            let before = s.state.tracker.clone();
            let rec = s.step(x, None).unwrap();
            // D_t is the distance of this step's loss under the pre-step statistics…
            assert_eq!(rec.d_t, before.distance(rec.loss), "step {k}");
            // …and the tracker then moves by exactly one update with that loss on an online
            // step, and not at all on a replay step (`tracker_on_replay = false`, the default).
            let mut expected = before.clone();
            if !rec.replay {
                expected.update(rec.loss);
            }
            assert_eq!(s.state.tracker, expected, "step {k} (replay: {})", rec.replay);
            // A stored frame was an online step with D_t > 1.
            if rec.stored {
                assert!(!rec.replay && rec.d_t > 1.0, "step {k}: stored a replay step or a frame with D_t {}", rec.d_t);
                stored += 1;
            }
            replays += rec.replay as usize;
            assert_eq!((rec.position, rec.step), (k, k as i64 + 1));
        }
        // Coin mixing at p = 0.5: about half the steps replay (40 steps: 20 ± 3.2 expected;
        // the seed is fixed, and 10..=30 is more than ±3 standard deviations).
        assert!((10..=30).contains(&replays), "{replays} replay steps of 40");
        assert!(stored > 0, "no frame was stored although the tracker started far below the loss");
        assert_eq!(stored, s.store.len(), "the memory (unbounded here) holds every stored frame");
    }

    #[test]
    fn replay_steps_can_weigh_the_penalty_by_the_streams_novelty() {
        // Two Prop. sessions from the same weights over the same frames, one weighing the
        // penalty on replay steps by the replayed batch's D_t, one by the stream's last D_t:
        // equal up to the first replay step, different from it on. Both copy one start (tests
        // running in parallel share libtorch's global RNG, so two seeded constructions can differ).
        crate::rng::seed_torch(5);
        let start = Learner::new(&Config::tiny(), tch::Device::Cpu).unwrap();
        let run = |which: crate::config::ReplayStepDt| {
            let mut cfg = Config::tiny();
            cfg.online.method = crate::config::Method::Prop;
            cfg.online.replay_step_dt = which;
            let mut learner = Learner::new(&cfg, tch::Device::Cpu).unwrap();
            learner.vs_mut().copy(start.vs()).unwrap();
            let pre = frames("highway", 4, &cfg);
            let online = frames("city", 8, &cfg);
            let d = tempfile::tempdir().unwrap();
            let mut s = OnlineSession::open(&cfg, learner, &pre, (0.05, 0.001), d.path()).unwrap();
            let mut out = Vec::new();
            let mut last_online = 0.0;
            for x in &online {
                let rec = s.step(x, None).unwrap();
                if !rec.replay {
                    last_online = rec.d_t;
                }
                assert_eq!(s.state.last_online_dt, last_online, "the stream's D_t is the last online step's");
                let w: Vec<Tensor> = crate::model::trainable(s.learner.vs()).into_iter().map(|(_, t)| t.detach().copy()).collect();
                out.push((rec.replay, w));
            }
            out
        };
        let a = run(crate::config::ReplayStepDt::Sample);
        let b = run(crate::config::ReplayStepDt::Stream);
        let first_replay = a.iter().position(|(r, _)| *r).expect("a replay step among 8 coin flips with this seed");
        for (k, ((ra, wa), (rb, wb))) in a.iter().zip(&b).enumerate() {
            assert_eq!(ra, rb, "the same draws");
            let same = wa.iter().zip(wb).all(|(x, y)| x.equal(y));
            assert_eq!(same, k < first_replay, "step {k} (first replay step {first_replay})");
        }
    }

    #[test]
    fn with_tracker_on_replay_the_tracker_also_moves_on_replay_steps() {
        let mut cfg = Config::tiny();
        cfg.online.method = crate::config::Method::Prop;
        cfg.online.tracker_on_replay = true;
        crate::rng::seed_torch(5);
        let learner = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        let pre = frames("highway", 4, &cfg);
        let online = frames("city", 12, &cfg);
        let d = tempfile::tempdir().unwrap();
        let mut s = OnlineSession::open(&cfg, learner, &pre, (0.05, 0.001), d.path()).unwrap();
        let mut replays = 0;
        for (k, x) in online.iter().enumerate() {
            let mut expected = s.state.tracker.clone();
            let rec = s.step(x, None).unwrap();
            expected.update(rec.loss);
            assert_eq!(s.state.tracker, expected, "step {k} (replay: {})", rec.replay);
            replays += rec.replay as usize;
        }
        assert!(replays > 0, "no replay step in 12 coin flips at p = 0.5 with this seed");
    }
}
