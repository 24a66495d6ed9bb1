//! Deployment (`coudepth stream`): learn while deployed, from a live or recorded camera.
//!
//! A reader thread decodes the source into a bounded queue; the learner thread infers depth for
//! frames and learns online with the configured method under a real-time policy:
//! - `every`: infer and learn on every frame; the reader waits when the queue is full;
//! - `latest`: the learner infers every queued frame and learns on the newest one only; on a
//!   live source (standard input) or a recording paced with `stream.fps`, the reader never
//!   waits and a frame arriving at a full queue is dropped (counted);
//! - `infer-only`: no learning;
//! - `async`: an inference thread answers every frame from the most recently published weights
//!   (its own copy of the networks) and never waits for a learning step; the learner trains on
//!   the newest frame on a thread of its own and publishes its weights every
//!   `stream.publish_every` steps (a copy sent whole: no torn weights). On Linux the learner runs
//!   at a lower priority (`stream.learner_priority`, default `idle`), so it learns in the CPU
//!   time inference leaves and a CPU that can infer at camera rate keeps that rate while it
//!   learns. Use it where depth must keep camera rate while learning goes on; which frames are
//!   learned on depends on timing.
//!
//! An unpaced recording (a folder, `synthetic:`) is never dropped from: its reader waits for the
//! learner under every policy, so every usable frame gets depth.
//!
//! A frame whose predicted depth is nearly one value is counted, and
//! [`ONE_DEPTH_WARN_AFTER`] of them in a row are warned about: the network has collapsed.
//!
//! Unusable frames are skipped with a warning naming them and counted. Updates whose loss is
//! non-finite or above the guard (μ + k·σ of the loss tracker and above an absolute cap) are
//! refused; after `rollback_after` refusals in a row the learner rolls back to its last saved
//! state, keeping the replay store. The whole learner (networks, Adam, anchor, tracker, replay
//! index, generator, counters, source position) is saved into the state folder every
//! `save_every` learning steps, on a stop request (SIGINT/SIGTERM in the CLI) and at the end; a
//! restart continues from it. Checkpoints are replaced as a whole (see
//! [`crate::train::checkpoint`]), and the replay store never deletes a file a saved index names, so a
//! process killed at any moment leaves a state folder that loads.

mod check;
mod outputs;
mod policies;
mod reader;

use check::counters_of;
pub use check::{StateReport, check_state};
pub use outputs::Outputs;
use outputs::write_outputs;
use policies::{run_async, run_sync};
use reader::{Reader, reader_dropped};

use crate::config::{Config, Mode};
use crate::continual::Regularizer;
use crate::continual::replay::unusable_entries;
use crate::data::io;
use crate::data::sample::{DepthMap, Sample};
use crate::data::stream::{FramePrep, FrameSource, Item};
use crate::error::{Error, Result};
use crate::train::checkpoint;
use crate::train::online::{Guard, OnlineSession, OnlineState, STATE_FILE, Update, load_checkpoint};
use crate::train::{Adam, Learner};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, TrySendError};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

pub use crate::config::Policy;

/// The stream's counters, saved with the learner.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Counters {
    /// Source position to continue from.
    pub next_index: u64,
    /// Items handled by the learner thread (usable or not).
    pub handled: u64,
    /// Frames whose depth was inferred.
    pub inferred: u64,
    /// Learning steps taken (updates applied or refused).
    pub learned: u64,
    /// Usable frames the `latest` policy did not learn on.
    pub not_learned: u64,
    /// Items dropped by the reader at a full queue.
    pub dropped: u64,
    /// Unusable items skipped.
    pub skipped_frames: u64,
    /// Updates refused by the guard (or non-finite).
    pub refused_updates: u64,
    /// Roll-backs to the last saved state.
    pub rollbacks: u64,
    /// Rows of `stream.csv` (without the header).
    pub csv_rows: u64,
    /// Inferred frames whose depth was nearly one value (within-frame std of ln depth under
    /// [`crate::data::sample::NEARLY_ONE_DEPTH`]): what a network that has collapsed gives.
    pub one_depth_frames: u64,
}

/// After this many inferred frames in a row with nearly one depth each, the stream warns that
/// the network has collapsed (one second of a 30 fps camera; a single flat frame, a lens cap
/// or a wall, is not a collapse).
pub const ONE_DEPTH_WARN_AFTER: u64 = 30;

/// Live throughput, for a progress line.
#[derive(Clone, Debug, Default)]
pub struct Live {
    /// Counters so far.
    pub counters: Counters,
    /// Frames read from the source per second (last interval).
    pub input_fps: f64,
    /// Frames inferred per second (last interval).
    pub infer_fps: f64,
    /// Learning steps per second (last interval).
    pub learn_fps: f64,
    /// Frames waiting in the queue.
    pub queued: usize,
}

impl Live {
    /// The progress line: `in 12.0 fps | infer 11.8 fps | learn 3.1 fps | dropped 4 | skipped 1 | refused 0`.
    pub fn line(&self) -> String {
        let c = &self.counters;
        format!(
            "in {:.1} fps | infer {:.1} fps | learn {:.1} fps | dropped {} | not learned {} | skipped {} | refused {} | rollbacks {}",
            self.input_fps, self.infer_fps, self.learn_fps, c.dropped, c.not_learned, c.skipped_frames, c.refused_updates, c.rollbacks
        )
    }
}

/// The end of a stream run.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Counters (cumulative over restarts).
    pub counters: Counters,
    /// Whether a stop was requested (state saved).
    pub interrupted: bool,
    /// Wall time of this run, seconds.
    pub wall_s: f64,
    /// Items read from the source per second in this run (mean).
    pub input_fps: f64,
    /// Frames inferred per second in this run (mean).
    pub infer_fps: f64,
    /// Learning steps per second in this run (mean).
    pub learn_fps: f64,
    /// Median inference time, ms.
    pub infer_ms: f64,
    /// Median learning-step time, ms.
    pub learn_ms: f64,
    /// Median latency from a frame's arrival (read from the source) to its depth written, ms.
    pub latency_p50_ms: f64,
    /// 99th-percentile latency, ms.
    pub latency_p99_ms: f64,
    /// Weight publications to the inference thread (policy `async`).
    pub published: u64,
}

/// [`crate::stats::median`] of a stream's timings; 0 when nothing was timed (no frame inferred
/// or learned), as the summary's rates are.
fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() { 0.0 } else { crate::stats::median(v) }
}

/// [`crate::stats::quantile`] of a stream's timings; 0 when nothing was timed.
fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() { 0.0 } else { crate::stats::quantile(v, q) }
}

const CSV_HEADER: &str = "index,name,status,infer_ms,learn_ms,loss,update,queued,input_fps,infer_fps,learn_fps,dropped";

/// Runs a stream through `session` (opened on the state folder) until the source ends, `stop`
/// is set, or `max_items` items were read in this run. `on_live` is called about once a
/// second. The state is saved at the end in every case.
pub fn run_stream(
    cfg: &Config,
    session: &mut OnlineSession,
    mut source: Box<dyn FrameSource>,
    outputs: &mut Outputs,
    stop: &AtomicBool,
    max_items: Option<u64>,
    on_live: &mut (dyn FnMut(&Live) + Send),
) -> Result<Summary> {
    let mut run = Run::open(cfg, session, source.as_mut(), outputs)?;
    let sc = &cfg.stream;
    let period = (sc.fps > 0.0).then(|| Duration::from_secs_f64(1.0 / sc.fps));
    // Frames are dropped only where a camera would lose them: a live source, or a recording
    // paced at `stream.fps`. An unpaced recording waits for the learner under every policy.
    let blocking = sc.policy == Policy::Every || (!source.live() && period.is_none());
    // The async policy's inference networks are built before the first frame is read, so that
    // building them does not count in that frame's latency.
    let inference_net = match sc.policy {
        Policy::Async => Some(Learner::new(cfg, crate::device::parse_device(&cfg.runtime.device)?)?),
        _ => None,
    };
    let (rx, reader) = Reader::spawn(source, sc.queue, blocking, period, max_items);
    let guard = Guard { sigma_k: sc.guard_sigma, abs_cap: sc.guard_cap };
    let mut env = Env { cfg, policy: sc.policy, reader: &reader, stop, on_live, guard, interrupted: false };
    let result = if let Some(net) = inference_net {
        run_async(&mut env, session, net, rx, outputs, &mut run)
    } else {
        let r = run_sync(&mut env, session, &rx, outputs, &mut run);
        drop(rx);
        r
    };
    let interrupted = env.interrupted;
    run.finish(session, reader, result, interrupted)
}

/// What a stream run accumulates: counters, the log, frame preparation and timings.
struct Run {
    c: Counters,
    csv: std::fs::File,
    csv_path: PathBuf,
    prep: FramePrep,
    dropped0: u64,
    /// When the run started, and the inferred / learned counts then.
    start: (Instant, u64, u64),
    infer_ms: Vec<f64>,
    learn_ms: Vec<f64>,
    latency_ms: Vec<f64>,
    published: u64,
    live: Live,
    /// Inferred frames in a row with nearly one depth ([`Run::check_depth`]).
    one_depth_run: u64,
}

impl Run {
    /// Everything before the first frame: the stream's checks, the counters saved with the
    /// state, the output folders, `stream.csv` cut back to the saved state, the source moved to
    /// the next unseen frame, and a first saved state (so that a roll-back always has a target).
    fn open(cfg: &Config, session: &mut OnlineSession, source: &mut dyn FrameSource, outputs: &Outputs) -> Result<Run> {
        if cfg.mode == Mode::Sfm && !cfg.model.learn_intrinsics && source.calibration().is_none() {
            return Err(Error::config("model.learn_intrinsics", "false, but the stream has no intrinsics (pass an intrinsics file)"));
        }
        if cfg.mode == Mode::Sfm && !cfg.model.learn_pose {
            return Err(Error::config("model.learn_pose", "false, but a deployed stream carries no poses: learn the pose online"));
        }
        let c = counters_of(&session.state, &session.run_dir().join("checkpoint"))?;
        if let Some(d) = &outputs.dir {
            for (on, sub) in [(outputs.png16, "depth"), (outputs.color, "color")] {
                if on {
                    std::fs::create_dir_all(d.join(sub)).map_err(|e| Error::io(d.join(sub), e))?;
                }
            }
        }
        // stream.csv: rows after the saved state are redone; drop them.
        let csv_path = session.run_dir().join("stream.csv");
        let csv = crate::train::open_csv(&csv_path, CSV_HEADER, Some(c.csv_rows as usize))?;
        if !source.seek(c.next_index) {
            tracing::info!("{} cannot seek: continuing with its next frame as position {}", source.describe(), c.next_index);
        }
        tracing::info!("streaming {} (policy {}, queue {})", source.describe(), cfg.stream.policy, cfg.stream.queue);
        if !session.resumed() && !checkpoint::exists(&session.run_dir().join("checkpoint"), STATE_FILE) {
            session.state.extra = serde_json::to_value(&c).map_err(|e| Error::Training(e.to_string()))?;
            session.save()?;
        }
        Ok(Run {
            prep: FramePrep::new(cfg.mode, cfg.data.width, cfg.data.height, source.calibration()),
            dropped0: c.dropped,
            start: (Instant::now(), c.inferred, c.learned),
            c,
            csv,
            csv_path,
            infer_ms: Vec::new(),
            learn_ms: Vec::new(),
            latency_ms: Vec::new(),
            published: 0,
            live: Live::default(),
            one_depth_run: 0,
        })
    }

    /// Everything after the last frame: the reader stopped, the log flushed and the state saved
    /// — also after an error (a full output disk, a failed step), so that what was learned is
    /// kept; the error is returned after the save.
    fn finish(mut self, session: &mut OnlineSession, reader: Reader, result: Result<()>, interrupted: bool) -> Result<Summary> {
        let mut c = self.c.clone();
        c.dropped = self.dropped0 + reader_dropped(&reader);
        let read = reader.finish(interrupted);
        let saved = self.csv.flush().map_err(|e| Error::io(&self.csv_path, e)).and_then(|()| save_or_roll_back(session, &mut c));
        match (result, saved) {
            (Err(e), Err(s)) => {
                tracing::error!("saving the state after the error failed too: {s}");
                return Err(e);
            }
            (Err(e), Ok(())) => return Err(e),
            (Ok(()), Err(s)) => return Err(s),
            (Ok(()), Ok(())) => {}
        }
        let (t_start, inf0, learn0) = self.start;
        let wall = t_start.elapsed().as_secs_f64().max(1e-9);
        Ok(Summary {
            input_fps: read as f64 / wall,
            infer_fps: (c.inferred - inf0) as f64 / wall,
            learn_fps: (c.learned - learn0) as f64 / wall,
            infer_ms: median(&mut self.infer_ms),
            learn_ms: median(&mut self.learn_ms),
            latency_p50_ms: percentile(&mut self.latency_ms, 0.5),
            latency_p99_ms: percentile(&mut self.latency_ms, 0.99),
            published: self.published,
            counters: c,
            interrupted,
            wall_s: wall,
        })
    }

    fn skipped_row(&mut self, index: u64, name: &str, reason: &str, queued: usize) -> Result<()> {
        self.c.skipped_frames += 1;
        tracing::warn!("skipped frame: {reason}");
        writeln!(self.csv, "{index},{},skipped,,,,,{queued},,,,", name.replace(',', ";")).map_err(|e| Error::io(&self.csv_path, e))?;
        self.c.csv_rows += 1;
        Ok(())
    }

    /// Counts frame `index` when its depth's [`DepthMap::log_spread`], `spread`, says it is
    /// nearly one value, and warns once when [`ONE_DEPTH_WARN_AFTER`] such frames come in a row
    /// (and says when depth varies again). The spread is taken by the caller, outside the lock
    /// the async policy holds here.
    fn check_depth(&mut self, index: u64, spread: f64) {
        if spread >= crate::data::sample::NEARLY_ONE_DEPTH {
            if self.one_depth_run >= ONE_DEPTH_WARN_AFTER {
                tracing::info!("frame {index}: the predicted depth varies again (within-frame std of ln depth {spread:.3})");
            }
            self.one_depth_run = 0;
            return;
        }
        self.c.one_depth_frames += 1;
        self.one_depth_run += 1;
        tracing::debug!("frame {index}: nearly one depth (within-frame std of ln depth {spread:.4})");
        if self.one_depth_run == ONE_DEPTH_WARN_AFTER {
            tracing::warn!(
                "frame {index}: the last {ONE_DEPTH_WARN_AFTER} frames' depth is nearly one value each (within-frame std of ln depth under {}): \
                 the network has collapsed to a constant depth; stop the stream and restart it from a good state or pre-trained run \
                 (one that started collapsed needs another pre-training; one that collapsed while learning may have online.lr too high \
                 for this camera)",
                crate::data::sample::NEARLY_ONE_DEPTH
            );
        }
    }

    fn frame_row(&mut self, index: u64, name: &str, status: &str, ims: f64, learn: &(String, String, String), queued: usize) -> Result<()> {
        let l = &self.live;
        writeln!(
            self.csv,
            "{index},{},{status},{ims:.2},{},{},{},{queued},{:.2},{:.2},{:.2},{}",
            name.replace(',', ";"),
            learn.0,
            learn.1,
            learn.2,
            l.input_fps,
            l.infer_fps,
            l.learn_fps,
            self.c.dropped
        )
        .map_err(|e| Error::io(&self.csv_path, e))?;
        self.c.csv_rows += 1;
        Ok(())
    }
}

/// Live-rate bookkeeping, about once a second.
struct Ticker {
    at: Instant,
    read: u64,
    inferred: u64,
    learned: u64,
}

impl Ticker {
    fn new(c: &Counters) -> Ticker {
        Ticker { at: Instant::now(), read: 0, inferred: c.inferred, learned: c.learned }
    }

    /// The live rates when a second has passed since the last ones.
    fn tick(&mut self, c: &Counters, read: u64, queued: usize) -> Option<Live> {
        let dt = self.at.elapsed().as_secs_f64();
        if dt < 1.0 {
            return None;
        }
        let live = Live {
            counters: c.clone(),
            input_fps: (read - self.read) as f64 / dt,
            infer_fps: (c.inferred - self.inferred) as f64 / dt,
            learn_fps: (c.learned - self.learned) as f64 / dt,
            queued,
        };
        *self = Ticker { at: Instant::now(), read, inferred: c.inferred, learned: c.learned };
        Some(live)
    }
}

/// One guarded learning step and what follows from its outcome: a refused update counts, a
/// poisoned one rolls back at once, `rollback_after` refusals in a row roll back. Returns the
/// step's record and whether the model was rolled back.
fn learn_step(
    session: &mut OnlineSession,
    s: &Sample,
    guard: &Guard,
    c: &mut Counters,
    consecutive_refused: &mut usize,
    rollback_after: usize,
) -> Result<(crate::train::online::StepRecord, bool)> {
    let rec = session.step(s, Some(guard))?;
    c.learned += 1;
    let mut rolled_back = false;
    match rec.update {
        Update::Applied => *consecutive_refused = 0,
        Update::NonFiniteWeights => {
            // Never serve depth from poisoned weights: back to the last saved (always finite)
            // state at once.
            c.refused_updates += 1;
            tracing::warn!("non-finite weights after an update: rolling back to the last saved state");
            session.rollback()?;
            c.rollbacks += 1;
            *consecutive_refused = 0;
            rolled_back = true;
        }
        _ => {
            c.refused_updates += 1;
            *consecutive_refused += 1;
            if *consecutive_refused >= rollback_after.max(1) {
                tracing::warn!("{consecutive_refused} refused updates in a row: rolling back to the last saved state");
                session.rollback()?;
                c.rollbacks += 1;
                *consecutive_refused = 0;
                rolled_back = true;
            }
        }
    }
    Ok((rec, rolled_back))
}

/// What the loops of a stream run share: the settings, the reader, the stop request, the
/// progress callback; `interrupted` says whether a stop request ended the loop.
struct Env<'a> {
    cfg: &'a Config,
    policy: Policy,
    reader: &'a Reader,
    stop: &'a AtomicBool,
    on_live: &'a mut (dyn FnMut(&Live) + Send),
    guard: Guard,
    interrupted: bool,
}

/// Saves the session with the counters `c`; a state that is not finite is never saved: the
/// learner rolls back to its last saved state (counted) and that one stays current.
fn save_or_roll_back(session: &mut OnlineSession, c: &mut Counters) -> Result<()> {
    session.state.extra = serde_json::to_value(&*c).map_err(|e| Error::Training(e.to_string()))?;
    match session.save() {
        Err(Error::NonFinite { what }) => {
            tracing::warn!("not saving a non-finite state ({what}): rolling back to the last saved state");
            session.rollback()?;
            c.rollbacks += 1;
            // The rolled-back learner is finite: save it with the current counters, so that
            // the stream's progress is kept.
            session.state.extra = serde_json::to_value(&*c).map_err(|e| Error::Training(e.to_string()))?;
            session.save()
        }
        r => r,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::stream::SyntheticSource;
    use crate::train::Learner;

    fn setup(dir: &Path, cfg: &Config) -> Learner {
        crate::rng::seed_torch(3);
        let l = Learner::new(cfg, tch::Device::Cpu).unwrap();
        std::fs::create_dir_all(dir).unwrap();
        l
    }

    fn params(l: &Learner) -> Vec<(String, tch::Tensor)> {
        let mut v: Vec<_> = l.vs().variables().into_iter().map(|(n, t)| (n, t.copy())).collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    #[test]
    fn refused_updates_leave_the_model_and_roll_back() {
        let mut cfg = Config::tiny();
        cfg.online.method = crate::config::Method::Ft;
        // A guard that refuses every update.
        cfg.stream.guard_sigma = -1e9;
        cfg.stream.guard_cap = -1.0;
        cfg.stream.rollback_after = 2;
        let d = tempfile::tempdir().unwrap();
        let l = setup(d.path(), &cfg);
        let before = params(&l);
        let none: Vec<Sample> = Vec::new();
        let mut s = OnlineSession::open(&cfg, l, &none, (0.5, 0.01), d.path()).unwrap();
        let src = SyntheticSource::parse("city:1:5", true, cfg.data.width, cfg.data.height).unwrap();
        let stop = AtomicBool::new(false);
        let sum = run_stream(&cfg, &mut s, Box::new(src), &mut Outputs::default(), &stop, None, &mut |_| {}).unwrap();
        assert_eq!(sum.counters.learned, 5);
        assert_eq!(sum.counters.refused_updates, 5);
        assert_eq!(sum.counters.rollbacks, 2);
        for ((n, a), (_, b)) in before.iter().zip(params(&s.learner)) {
            assert!(a.equal(&b), "{n} changed although every update was refused");
        }
        // The saved state loads and names the stream's position.
        let r = check_state(d.path()).unwrap();
        assert_eq!((r.steps, r.counters.next_index), (5, 5));
    }

    #[test]
    fn accepted_updates_learn_and_a_rollback_restores_the_saved_model() {
        let mut cfg = Config::tiny();
        cfg.online.method = crate::config::Method::Ft;
        let d = tempfile::tempdir().unwrap();
        let l = setup(d.path(), &cfg);
        let before = params(&l);
        let none: Vec<Sample> = Vec::new();
        let mut s = OnlineSession::open(&cfg, l, &none, (0.5, 0.01), d.path()).unwrap();
        s.save().unwrap();
        let src = SyntheticSource::parse("city:1:3", true, cfg.data.width, cfg.data.height).unwrap();
        let stop = AtomicBool::new(false);
        // No periodic save: the final save holds the learned model.
        cfg.stream.save_every = 1000;
        let sum = run_stream(&cfg, &mut s, Box::new(src), &mut Outputs::default(), &stop, Some(2), &mut |_| {}).unwrap();
        assert_eq!((sum.counters.learned, sum.counters.refused_updates), (2, 0));
        let before_final = params(&s.learner);
        assert!(before.iter().zip(&before_final).any(|((_, a), (_, b))| !a.equal(b)), "two accepted steps changed nothing");
        // A roll-back goes to that final save, not to the initial one.
        s.rollback().unwrap();
        for ((n, a), (_, b)) in before_final.iter().zip(params(&s.learner)) {
            assert!(a.equal(&b), "{n}: rollback did not restore the saved model");
        }
    }

    #[test]
    fn an_interrupted_save_loads_the_previous_checkpoint() {
        let cfg = Config::tiny();
        let d = tempfile::tempdir().unwrap();
        let l = setup(d.path(), &cfg);
        let none: Vec<Sample> = Vec::new();
        let mut s = OnlineSession::open(&cfg, l, &none, (0.5, 0.01), d.path()).unwrap();
        s.state.extra = serde_json::json!({"next_index": 7});
        s.save().unwrap();
        // As if killed after `checkpoint` → `checkpoint.old`, with a half-written `.new`.
        let ck = d.path().join("checkpoint");
        std::fs::rename(&ck, d.path().join("checkpoint.old")).unwrap();
        std::fs::create_dir_all(d.path().join("checkpoint.new")).unwrap();
        std::fs::write(d.path().join("checkpoint.new/online_state.json"), "{\"method\": ").unwrap();
        let r = check_state(d.path()).unwrap();
        assert_eq!(r.counters.next_index, 7);
        assert!(r.checkpoint.ends_with("checkpoint.old"));
        // Resuming from it works (once the first session let go of the folder), and the next
        // save cleans up.
        drop(s);
        let l2 = setup(d.path(), &cfg);
        let mut s2 = OnlineSession::open(&cfg, l2, &none, (0.5, 0.01), d.path()).unwrap();
        s2.save().unwrap();
        assert!(ck.exists() && !d.path().join("checkpoint.old").exists() && !d.path().join("checkpoint.new").exists());
    }

    fn city(n: usize, cfg: &Config) -> Vec<Sample> {
        let seq = crate::data::synthetic::Sequence::new(crate::data::synthetic::Domain::parse("city").unwrap(), 1, n);
        (0..n).map(|i| Sample::Stereo(seq.stereo(i, cfg.data.width, cfg.data.height))).collect()
    }

    #[test]
    fn a_second_session_on_the_same_folder_is_refused_naming_the_holder() {
        let cfg = Config::tiny();
        let d = tempfile::tempdir().unwrap();
        let none: Vec<Sample> = Vec::new();
        let s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        let e = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).err().unwrap().to_string();
        assert!(e.contains("in use") && e.contains(&format!("pid {}", std::process::id())), "{e}");
        drop(s);
        assert!(OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).is_ok());
    }

    #[test]
    fn a_non_finite_state_is_never_saved_and_never_passes_the_check() {
        let cfg = Config::tiny();
        let d = tempfile::tempdir().unwrap();
        let none: Vec<Sample> = Vec::new();
        let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        s.save().unwrap();
        assert!(!check_state(d.path()).unwrap().fresh);
        let (name, w) = s.learner.vs().variables().into_iter().find(|(_, t)| t.requires_grad()).unwrap();
        let _ = tch::no_grad(|| w.shallow_clone().fill_(f64::NAN));
        let e = s.save().unwrap_err();
        assert!(matches!(&e, Error::NonFinite { what } if what.contains(&name)), "{e}");
        // The last checkpoint is still the finite one, and a roll-back restores it.
        check_state(d.path()).unwrap();
        s.rollback().unwrap();
        assert!(s.learner.vs().variables().values().all(|t| t.isfinite().all().int64_value(&[]) == 1));
        // A state folder whose model holds a NaN (written behind the learner's back) fails the
        // check and the start alike, naming the tensor.
        drop(s);
        let ck = d.path().join("checkpoint/model.safetensors");
        let mut tensors = tch::Tensor::read_safetensors(&ck).unwrap();
        let t = tensors.iter_mut().find(|(n, _)| *n == name).unwrap();
        t.1 = t.1.full_like(f64::NAN);
        tch::Tensor::write_safetensors(&tensors, &ck).unwrap();
        let e = check_state(d.path()).unwrap_err().to_string();
        assert!(e.contains("model.safetensors") && e.contains("non-finite") && e.contains(&name), "{e}");
        let e = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).err().unwrap().to_string();
        assert!(e.contains("non-finite"), "{e}");
    }

    #[test]
    fn a_corrupt_replay_sample_is_dropped_and_learning_goes_on() {
        let mut cfg = Config::tiny();
        cfg.online.method = crate::config::Method::Rep;
        cfg.online.replay_probability = 1.0;
        let d = tempfile::tempdir().unwrap();
        let none: Vec<Sample> = Vec::new();
        let frames = city(4, &cfg);
        let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        let mut rng = crate::rng::SeededRng::new(1);
        for f in &frames[..2] {
            s.store.admit(f, &mut rng).unwrap();
        }
        s.save().unwrap();
        // One flipped byte in a stored sample: its checksum no longer matches.
        let p = s.store.dir().join(&s.store.index.entries[0].file);
        let mut b = std::fs::read(&p).unwrap();
        let k = b.len() / 2;
        b[k] ^= 0x40;
        std::fs::write(&p, b).unwrap();
        let r = check_state(d.path()).unwrap();
        assert_eq!((r.replay_samples, r.replay_unusable.len()), (1, 1), "{r:?}");
        // Every step replays (probability 1, nothing else to replay from): the bad sample is
        // drawn sooner or later, dropped, and the steps go on.
        for f in &frames[2..] {
            s.step(f, None).unwrap();
        }
        for _ in 0..6 {
            s.step(&frames[3], None).unwrap();
        }
        assert_eq!(s.store.len(), 1);
        assert_eq!(s.state.replay_dropped, 1);
        s.save().unwrap();
        let r = check_state(d.path()).unwrap();
        assert_eq!((r.replay_samples, r.replay_unusable.len()), (1, 0));
    }

    #[test]
    fn a_start_without_a_checkpoint_starts_with_an_empty_store() {
        let mut cfg = Config::tiny();
        cfg.online.method = crate::config::Method::Prop;
        let d = tempfile::tempdir().unwrap();
        let none: Vec<Sample> = Vec::new();
        let frames = city(2, &cfg);
        {
            // An attempt that stored frames and died before its first checkpoint.
            let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
            let mut rng = crate::rng::SeededRng::new(1);
            for f in &frames {
                s.store.admit(f, &mut rng).unwrap();
            }
            assert_eq!(s.store.len(), 2);
        }
        assert!(check_state(d.path()).unwrap().fresh);
        let s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        assert_eq!(s.store.len(), 0, "a fresh start reloaded a dead attempt's stored frames");
        assert!(!s.store.dir().join("00000000.smp").exists(), "the dead attempt's sample files were not collected");
    }

    #[test]
    fn the_check_and_the_start_agree_on_damaged_logs_and_indexes() {
        let cfg = Config::tiny();
        let d = tempfile::tempdir().unwrap();
        let none: Vec<Sample> = Vec::new();
        let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        let src = SyntheticSource::parse("city:1:3", true, cfg.data.width, cfg.data.height).unwrap();
        let stop = AtomicBool::new(false);
        run_stream(&cfg, &mut s, Box::new(src), &mut Outputs::default(), &stop, None, &mut |_| {}).unwrap();
        drop(s);
        // Garbage in the replay index and random bytes in the logs.
        std::fs::write(d.path().join("replay/index.json"), b"{\"entries\": [garbage").unwrap();
        let noise: Vec<u8> = (0..4096u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
        std::fs::write(d.path().join("stream.csv"), &noise).unwrap();
        std::fs::write(d.path().join("online.csv"), &noise).unwrap();
        let r = check_state(d.path()).unwrap();
        assert_eq!(r.steps, 3);
        let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        assert_eq!(s.state.step, 3);
        let src = SyntheticSource::parse("city:1:5", true, cfg.data.width, cfg.data.height).unwrap();
        let sum = run_stream(&cfg, &mut s, Box::new(src), &mut Outputs::default(), &stop, None, &mut |_| {}).unwrap();
        assert_eq!(sum.counters.learned, 5);
        let csv = std::fs::read_to_string(d.path().join("stream.csv")).unwrap();
        assert!(csv.starts_with(CSV_HEADER), "{csv}");
    }

    #[test]
    fn an_output_write_failure_keeps_what_was_learned_and_leaves_no_partial_file() {
        let mut cfg = Config::tiny();
        cfg.online.method = crate::config::Method::Ft;
        cfg.stream.save_every = 1000;
        let d = tempfile::tempdir().unwrap();
        let out = tempfile::tempdir().unwrap();
        let none: Vec<Sample> = Vec::new();
        let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        // Frame 3's depth cannot be written (a folder stands where its file would go).
        std::fs::create_dir_all(out.path().join("depth/000003.png")).unwrap();
        let mut outputs = Outputs { dir: Some(out.path().to_path_buf()), png16: true, color: false, raw: None };
        let src = SyntheticSource::parse("city:1:6", true, cfg.data.width, cfg.data.height).unwrap();
        let stop = AtomicBool::new(false);
        let e = run_stream(&cfg, &mut s, Box::new(src), &mut outputs, &stop, None, &mut |_| {}).unwrap_err().to_string();
        assert!(e.contains("000003"), "{e}");
        // The three frames learned before the failure were saved; the failed frame is redone.
        let r = check_state(d.path()).unwrap();
        assert_eq!((r.steps, r.counters.next_index), (3, 3), "{r:?}");
        let names: Vec<String> =
            std::fs::read_dir(out.path().join("depth")).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).collect();
        assert!(names.iter().all(|n| !n.contains("partial")), "{names:?}");
    }

    #[test]
    fn poisoned_weights_are_rolled_back_and_never_saved() {
        let mut cfg = Config::tiny();
        cfg.online.method = crate::config::Method::Ft;
        // A finite learning rate so large that one Adam step overflows float32.
        cfg.online.lr = 1e39;
        cfg.stream.save_every = 2;
        let d = tempfile::tempdir().unwrap();
        let none: Vec<Sample> = Vec::new();
        let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        let src = SyntheticSource::parse("city:1:6", true, cfg.data.width, cfg.data.height).unwrap();
        let stop = AtomicBool::new(false);
        let sum = run_stream(&cfg, &mut s, Box::new(src), &mut Outputs::default(), &stop, None, &mut |_| {}).unwrap();
        assert_eq!(sum.counters.learned, 6);
        assert!(sum.counters.rollbacks >= 1, "{:?}", sum.counters);
        assert!(s.learner.vs().variables().values().all(|t| t.isfinite().all().int64_value(&[]) == 1));
        drop(s);
        let r = check_state(d.path()).unwrap();
        assert_eq!(r.counters.next_index, 6);
    }

    #[test]
    fn an_unpaced_recording_loses_no_frame_under_any_policy_and_a_paced_one_counts_its_drops() {
        let mut cfg = Config::tiny();
        cfg.online.method = crate::config::Method::Ft;
        cfg.stream.queue = 1;
        for policy in [Policy::Every, Policy::Latest, Policy::InferOnly] {
            cfg.stream.policy = policy;
            let d = tempfile::tempdir().unwrap();
            let none: Vec<Sample> = Vec::new();
            let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
            let src = SyntheticSource::parse("city:1:12", true, cfg.data.width, cfg.data.height).unwrap();
            let stop = AtomicBool::new(false);
            let sum = run_stream(&cfg, &mut s, Box::new(src), &mut Outputs::default(), &stop, None, &mut |_| {}).unwrap();
            assert_eq!((sum.counters.inferred, sum.counters.dropped), (12, 0), "{policy}: {:?}", sum.counters);
        }
        // Paced like a fast camera with a one-frame queue, `latest` drops frames and counts
        // every one: each frame is inferred or dropped.
        cfg.stream.policy = crate::config::Policy::Latest;
        cfg.stream.fps = 1000.0;
        let d = tempfile::tempdir().unwrap();
        let none: Vec<Sample> = Vec::new();
        let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        let src = SyntheticSource::parse("city:1:40", true, cfg.data.width, cfg.data.height).unwrap();
        let stop = AtomicBool::new(false);
        let sum = run_stream(&cfg, &mut s, Box::new(src), &mut Outputs::default(), &stop, None, &mut |_| {}).unwrap();
        assert_eq!(sum.counters.inferred + sum.counters.dropped, 40, "{:?}", sum.counters);
    }

    #[test]
    fn a_network_collapsed_to_one_depth_is_counted_on_every_frame_under_both_inference_paths() {
        // dispconv_0's weights and bias at 0: the disparity is sigmoid(0) everywhere, so every
        // frame's depth is one value. The synchronous path (infer-only) and the async inference
        // thread both count all 12 frames; the untouched network predicts a varying depth and
        // none is counted.
        let mut cfg = Config::tiny();
        cfg.online.method = crate::config::Method::Ft;
        for (policy, zero) in [(Policy::InferOnly, true), (Policy::Async, true), (Policy::InferOnly, false)] {
            cfg.stream.policy = policy;
            let d = tempfile::tempdir().unwrap();
            let l = setup(d.path(), &cfg);
            if zero {
                for (name, t) in l.vs().variables() {
                    if name.contains("dispconv_0") {
                        let _ = tch::no_grad(|| t.shallow_clone().zero_());
                    }
                }
            }
            let none: Vec<Sample> = Vec::new();
            let mut s = OnlineSession::open(&cfg, l, &none, (0.5, 0.01), d.path()).unwrap();
            let src = SyntheticSource::parse("city:1:12", true, cfg.data.width, cfg.data.height).unwrap();
            let stop = AtomicBool::new(false);
            let sum = run_stream(&cfg, &mut s, Box::new(src), &mut Outputs::default(), &stop, None, &mut |_| {}).unwrap();
            let c = &sum.counters;
            assert_eq!((c.inferred, c.one_depth_frames), (12, if zero { 12 } else { 0 }), "{policy} zeroed {zero}: {c:?}");
        }
    }

    #[test]
    fn the_async_policy_answers_every_frame_learns_meanwhile_and_resumes() {
        let mut cfg = Config::tiny();
        cfg.online.method = crate::config::Method::Prop;
        cfg.stream.policy = crate::config::Policy::Async;
        cfg.stream.save_every = 3;
        let d = tempfile::tempdir().unwrap();
        let out = tempfile::tempdir().unwrap();
        let none: Vec<Sample> = Vec::new();
        let before = params(&setup(d.path(), &cfg));
        let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        let src = SyntheticSource::parse("city:1:12", true, cfg.data.width, cfg.data.height).unwrap();
        let stop = AtomicBool::new(false);
        let mut outputs = Outputs { dir: Some(out.path().to_path_buf()), png16: true, color: false, raw: None };
        let sum = run_stream(&cfg, &mut s, Box::new(src), &mut outputs, &stop, None, &mut |_| {}).unwrap();
        let c = &sum.counters;
        // Every frame of the (unpaced) recording has depth; learning went on meanwhile, on the
        // frames the inference thread handed over, and its weights were published.
        assert_eq!((c.inferred, c.dropped, c.handled), (12, 0, 12), "{c:?}");
        assert!(c.learned >= 1 && c.learned + c.not_learned <= 12, "{c:?}");
        assert!(sum.published >= 1, "{sum:?}");
        assert!(sum.latency_p99_ms >= sum.latency_p50_ms && sum.latency_p50_ms > 0.0, "{sum:?}");
        for i in 0..12 {
            assert!(out.path().join(format!("depth/{i:06}.png")).exists(), "frame {i} has no depth");
        }
        assert!(before.iter().zip(params(&s.learner)).any(|((_, a), (_, b))| !a.equal(&b)), "the learner did not learn");
        let rows = std::fs::read_to_string(d.path().join("stream.csv")).unwrap().lines().count() - 1;
        assert_eq!(rows as u64, c.csv_rows);
        drop(s);
        // The saved state is the learner's, and a restart continues at the next frame.
        let r = check_state(d.path()).unwrap();
        assert_eq!((r.steps as u64, r.counters.next_index), (c.learned, 12));
        let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        let src = SyntheticSource::parse("city:1:15", true, cfg.data.width, cfg.data.height).unwrap();
        let sum = run_stream(&cfg, &mut s, Box::new(src), &mut Outputs::default(), &stop, None, &mut |_| {}).unwrap();
        assert_eq!((sum.counters.inferred, sum.counters.next_index), (15, 15), "{:?}", sum.counters);
    }
}
