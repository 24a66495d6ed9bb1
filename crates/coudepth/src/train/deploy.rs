//! Deployment (`coudepth stream`): learn while deployed, from a live or recorded camera.
//!
//! A reader thread decodes the source into a bounded queue; the learner thread infers depth for
//! frames and learns online with the configured method under a real-time policy:
//! - `every`: infer and learn on every frame; the reader waits when the queue is full;
//! - `latest`: the reader never waits (a frame arriving at a full queue is dropped); the learner
//!   infers every queued frame and learns on the newest one only;
//! - `infer-only`: no learning.
//!
//! Unusable frames are skipped with a warning naming them and counted. Updates whose loss is
//! non-finite or above the guard (μ + k·σ of the loss tracker and above an absolute cap) are
//! refused; after `rollback_after` refusals in a row the learner rolls back to its last saved
//! state, keeping the replay store. The whole learner (networks, Adam, anchor, tracker, replay
//! index, generator, counters, source position) is saved into the state folder every
//! `save_every` learning steps, on a stop request (SIGINT/SIGTERM in the CLI) and at the end; a
//! restart continues from it. Checkpoints are replaced as a whole (see
//! [`super::checkpoint`]), and the replay store never deletes a file a saved index names, so a
//! process killed at any moment leaves a state folder that loads.

use super::checkpoint;
use super::online::{Guard, OnlineSession, STATE_FILE, Update, read_state};
use crate::config::{Config, Mode};
use crate::continual::replay::verify_index;
use crate::data::io;
use crate::data::sample::{DepthMap, Frame, Sample, StereoSample, VideoSample};
use crate::data::stream::{Calibration, FrameSource, Input, Item};
use crate::error::{Error, Result};
use crate::geometry::Intrinsics;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, TrySendError};
use std::time::{Duration, Instant};

/// The real-time policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Policy {
    /// Learn on every frame; the input waits.
    Every,
    /// Infer every frame, learn on the newest, drop the rest.
    Latest,
    /// Inference only.
    InferOnly,
}

impl Policy {
    /// Parses `every`, `latest` or `infer-only`.
    pub fn parse(s: &str) -> Result<Policy> {
        match s {
            "every" => Ok(Policy::Every),
            "latest" => Ok(Policy::Latest),
            "infer-only" => Ok(Policy::InferOnly),
            _ => Err(Error::Unknown { what: "stream policy", name: s.into(), known: "every, latest, infer-only".into() }),
        }
    }
}

/// Where predicted depth goes.
#[derive(Default)]
pub struct Outputs {
    /// Folder for `depth/NNNNNN.png` (16-bit, value = depth · 256) and/or `color/NNNNNN.png`.
    pub dir: Option<PathBuf>,
    /// Write 16-bit depth PNGs.
    pub png16: bool,
    /// Write colour-mapped depth PNGs.
    pub color: bool,
    /// Raw depth to a byte stream: per frame H·W little-endian f32 (network resolution).
    pub raw: Option<Box<dyn Write + Send>>,
}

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
}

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
}

/// What a state folder holds, as checked by [`check_state`].
#[derive(Clone, Debug, Serialize)]
pub struct StateReport {
    /// Learning steps of the saved learner.
    pub steps: i64,
    /// Counters saved with it.
    pub counters: Counters,
    /// Replay samples named by the saved index (all verified: size, checksum, decodable).
    pub replay_samples: usize,
    /// Their bytes.
    pub replay_bytes: u64,
    /// The checkpoint folder loaded (the `.old` one after an interrupted save).
    pub checkpoint: PathBuf,
}

/// Loads and verifies the saved state of `state_dir` without changing it: the online state JSON,
/// the model, optimiser and anchor tensors, and every replay sample its index names.
pub fn check_state(state_dir: &Path) -> Result<StateReport> {
    let ck = state_dir.join("checkpoint");
    let cur = checkpoint::current(&ck);
    let sp = cur.join(STATE_FILE);
    let st = read_state(&ck)?;
    for g in ["model", "optim", "anchor"] {
        let p = cur.join(format!("{g}.safetensors"));
        let t = tch::Tensor::read_safetensors(&p).map_err(|e| Error::Data { path: p.clone(), message: e.to_string() })?;
        if t.is_empty() && g == "model" {
            return Err(Error::data(&p, "no tensors"));
        }
    }
    let n = verify_index(&state_dir.join("replay"), &st.replay)?;
    let counters = if st.extra.is_null() {
        Counters::default()
    } else {
        serde_json::from_value(st.extra.clone()).map_err(|e| Error::data(&sp, format!("stream counters: {e}")))?
    };
    Ok(StateReport { steps: st.step, counters, replay_samples: n, replay_bytes: st.replay.bytes(), checkpoint: cur })
}

/// Per-frame preparation: size checks, resizing to the network, samples for the learner.
struct Prep {
    mode: Mode,
    width: u32,
    height: u32,
    native: Option<(u32, u32)>,
    calib: Option<Calibration>,
    prev: Option<Frame>,
}

/// A usable item: the sample to learn on (none for the first SfM frame) and the one to infer on.
struct Ready {
    index: u64,
    name: String,
    infer: Sample,
    learn: Option<Sample>,
}

impl Prep {
    fn k(&self) -> Intrinsics {
        match self.calib {
            Some(c) => c.k.resized(self.width, self.height),
            // Unknown: fx = W (a 90° field of view) at the network's resolution.
            None => Intrinsics {
                fx: self.width as f64,
                fy: self.width as f64,
                cx: (self.width as f64 - 1.0) / 2.0,
                cy: (self.height as f64 - 1.0) / 2.0,
                width: self.width,
                height: self.height,
            },
        }
    }

    fn check(&mut self, name: &str, f: &Frame) -> std::result::Result<(), String> {
        if f.data.len() != f.width as usize * f.height as usize * 3 || f.width == 0 {
            return Err(format!("{name}: frame buffer does not match its size"));
        }
        match self.native {
            None => {
                self.native = Some((f.width, f.height));
                Ok(())
            }
            Some((w, h)) if (w, h) != (f.width, f.height) => Err(format!("{name}: {}x{} frame, the stream is {w}x{h}", f.width, f.height)),
            Some(_) => Ok(()),
        }
    }

    fn prepare(&mut self, item: Item) -> std::result::Result<Ready, String> {
        let input = item.input?;
        let (w, h) = (self.width, self.height);
        let k = self.k();
        let baseline = self.calib.map(|c| c.baseline).filter(|b| *b > 0.0);
        match (self.mode, input) {
            (Mode::Stereo, Input::Stereo(l, r)) => {
                self.check(&item.name, &l)?;
                self.check(&item.name, &r)?;
                let s = Sample::Stereo(StereoSample {
                    left: l.resized(w, h),
                    right: r.resized(w, h),
                    depth_left: None,
                    depth_right: None,
                    k,
                    // Unknown baseline: depth in units of the baseline.
                    baseline: baseline.unwrap_or(1.0),
                    domain: "stream".into(),
                    id: item.name.clone(),
                });
                Ok(Ready { index: item.index, name: item.name, infer: s.clone(), learn: Some(s) })
            }
            (Mode::Sfm, Input::Mono(f)) => {
                self.check(&item.name, &f)?;
                let cur = f.resized(w, h);
                let known_k = self.calib.map(|_| k);
                let video = |t: Frame, t1: Frame| VideoSample {
                    t,
                    t1,
                    depth_t: None,
                    depth_t1: None,
                    k: known_k,
                    t_from_t1: None,
                    domain: "stream".into(),
                    id: item.name.clone(),
                };
                let learn = self.prev.take().map(|p| Sample::Video(video(p, cur.clone())));
                self.prev = Some(cur.clone());
                Ok(Ready { index: item.index, name: item.name.clone(), infer: Sample::Video(video(cur.clone(), cur)), learn })
            }
            (Mode::Stereo, Input::Mono(_)) => Err(format!("{}: a single image in a stereo stream", item.name)),
            (Mode::Sfm, Input::Stereo(..)) => Err(format!("{}: a stereo pair in a monocular stream", item.name)),
        }
    }
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn write_outputs(out: &mut Outputs, index: u64, depth: &DepthMap) -> Result<()> {
    if let Some(dir) = &out.dir {
        if out.png16 {
            let p = dir.join("depth").join(format!("{index:06}.png"));
            io::save_depth_png16(depth, 256.0, &p)?;
        }
        if out.color {
            let p = dir.join("color").join(format!("{index:06}.png"));
            io::save_rgb(&io::colorize_depth_auto(depth), &p)?;
        }
    }
    if let Some(w) = out.raw.as_mut() {
        let mut bytes = Vec::with_capacity(depth.data.len() * 4);
        for d in &depth.data {
            bytes.extend_from_slice(&d.to_le_bytes());
        }
        w.write_all(&bytes).map_err(|e| Error::io("<raw depth output>", e))?;
        w.flush().map_err(|e| Error::io("<raw depth output>", e))?;
    }
    Ok(())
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
    on_live: &mut dyn FnMut(&Live),
) -> Result<Summary> {
    let sc = &cfg.stream;
    let policy = Policy::parse(&sc.policy)?;
    let guard = Guard { sigma_k: sc.guard_sigma, abs_cap: sc.guard_cap };
    if cfg.mode == Mode::Sfm && !cfg.model.learn_intrinsics && source.calibration().is_none() {
        return Err(Error::config("model.learn_intrinsics", "false, but the stream has no intrinsics (pass an intrinsics file)"));
    }
    let mut c: Counters = if session.state.extra.is_null() {
        Counters::default()
    } else {
        serde_json::from_value(session.state.extra.clone())
            .map_err(|e| Error::data(session.run_dir().join("checkpoint"), format!("stream counters: {e}")))?
    };
    if let Some(d) = &outputs.dir {
        for (on, sub) in [(outputs.png16, "depth"), (outputs.color, "color")] {
            if on {
                std::fs::create_dir_all(d.join(sub)).map_err(|e| Error::io(d.join(sub), e))?;
            }
        }
    }
    // stream.csv: rows after the saved state are redone; drop them.
    let csv_path = session.run_dir().join("stream.csv");
    let mut csv = super::open_csv(&csv_path, CSV_HEADER, Some(c.csv_rows as usize))?;

    if !source.seek(c.next_index) {
        tracing::info!("{} cannot seek: continuing with its next frame as position {}", source.describe(), c.next_index);
    }
    tracing::info!("streaming {} (policy {}, queue {})", source.describe(), sc.policy, sc.queue);
    if !session.resumed() && !checkpoint::exists(&session.run_dir().join("checkpoint"), STATE_FILE) {
        // A first saved state, so that a roll-back always has a target.
        session.state.extra = serde_json::to_value(&c).map_err(|e| Error::Training(e.to_string()))?;
        session.save()?;
    }
    let mut prep =
        Prep { mode: cfg.mode, width: cfg.data.width, height: cfg.data.height, native: None, calib: source.calibration(), prev: None };

    // The reader thread.
    let (tx, rx) = mpsc::sync_channel::<Item>(sc.queue);
    let read = Arc::new(AtomicU64::new(0));
    let dropped = Arc::new(AtomicU64::new(0));
    let reader_stop = Arc::new(AtomicBool::new(false));
    let blocking = policy == Policy::Every;
    let period = (sc.fps > 0.0).then(|| Duration::from_secs_f64(1.0 / sc.fps));
    let reader = {
        let (read, dropped, reader_stop) = (read.clone(), dropped.clone(), reader_stop.clone());
        std::thread::spawn(move || {
            let mut tick = Instant::now();
            let mut n = 0u64;
            while !reader_stop.load(Ordering::Relaxed) && max_items.is_none_or(|m| n < m) {
                if let Some(p) = period {
                    let now = Instant::now();
                    if tick > now {
                        std::thread::sleep(tick - now);
                    }
                    tick += p;
                }
                let Some(item) = source.next_item() else { break };
                n += 1;
                read.fetch_add(1, Ordering::Relaxed);
                if blocking {
                    if tx.send(item).is_err() {
                        break;
                    }
                } else {
                    match tx.try_send(item) {
                        Ok(()) => {}
                        Err(TrySendError::Full(_)) => {
                            dropped.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(TrySendError::Disconnected(_)) => break,
                    }
                }
            }
        })
    };

    let t_start = Instant::now();
    let (mut last_tick, mut last_read, mut last_inf, mut last_learn) = (Instant::now(), 0u64, 0u64, 0u64);
    let (inf0, learn0) = (c.inferred, c.learned);
    let dropped0 = c.dropped;
    let mut infer_ms = Vec::new();
    let mut learn_ms = Vec::new();
    let mut live = Live::default();
    let mut consecutive_refused = 0usize;
    let mut since_save = 0usize;
    let mut interrupted = false;
    let result: Result<()> = (|| {
        loop {
            if stop.load(Ordering::Relaxed) {
                interrupted = true;
                break;
            }
            let first = match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(i) => i,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => break,
            };
            let mut batch = vec![first];
            if policy == Policy::Latest {
                while let Ok(i) = rx.try_recv() {
                    batch.push(i);
                }
            }
            let queued_now = batch.len() - 1;
            let mut ready = Vec::new();
            for item in batch {
                c.next_index = item.index + 1;
                c.handled += 1;
                let name = item.name.clone();
                match prep.prepare(item) {
                    Ok(r) => ready.push(r),
                    Err(reason) => {
                        c.skipped_frames += 1;
                        tracing::warn!("skipped frame: {reason}");
                        writeln!(csv, "{},{},skipped,,,,,{queued_now},,,,", c.next_index - 1, name.replace(',', ";"))
                            .map_err(|e| Error::io(&csv_path, e))?;
                        c.csv_rows += 1;
                    }
                }
            }
            let n_ready = ready.len();
            for (k, r) in ready.into_iter().enumerate() {
                let t0 = Instant::now();
                let stereo_left = true;
                let depth = session.learner.predict_depth(&r.infer, stereo_left)?;
                write_outputs(outputs, r.index, &depth)?;
                let ims = t0.elapsed().as_secs_f64() * 1e3;
                infer_ms.push(ims);
                c.inferred += 1;
                let learn_this = match policy {
                    Policy::Every => true,
                    Policy::Latest => k + 1 == n_ready,
                    Policy::InferOnly => false,
                };
                let mut row = (String::new(), String::new(), String::new());
                let mut status = "inferred";
                match (&r.learn, learn_this) {
                    (Some(s), true) => {
                        let t1 = Instant::now();
                        let rec = session.step(s, Some(&guard))?;
                        let lms = t1.elapsed().as_secs_f64() * 1e3;
                        learn_ms.push(lms);
                        c.learned += 1;
                        since_save += 1;
                        status = "learned";
                        row = (format!("{lms:.2}"), format!("{:.6}", rec.loss), rec.update.name().to_string());
                        if rec.update == Update::Applied {
                            consecutive_refused = 0;
                        } else {
                            c.refused_updates += 1;
                            consecutive_refused += 1;
                            if consecutive_refused >= sc.rollback_after.max(1) {
                                tracing::warn!("{consecutive_refused} refused updates in a row: rolling back to the last saved state");
                                session.rollback()?;
                                c.rollbacks += 1;
                                consecutive_refused = 0;
                            }
                        }
                    }
                    (Some(_), false) if policy == Policy::Latest => c.not_learned += 1,
                    _ => {}
                }
                c.dropped = dropped0 + dropped.load(Ordering::Relaxed);
                writeln!(
                    csv,
                    "{},{},{status},{ims:.2},{},{},{},{queued_now},{:.2},{:.2},{:.2},{}",
                    r.index,
                    r.name.replace(',', ";"),
                    row.0,
                    row.1,
                    row.2,
                    live.input_fps,
                    live.infer_fps,
                    live.learn_fps,
                    c.dropped
                )
                .map_err(|e| Error::io(&csv_path, e))?;
                c.csv_rows += 1;
            }
            c.dropped = dropped0 + dropped.load(Ordering::Relaxed);
            let dt = last_tick.elapsed().as_secs_f64();
            if dt >= 1.0 {
                let r = read.load(Ordering::Relaxed);
                live = Live {
                    counters: c.clone(),
                    input_fps: (r - last_read) as f64 / dt,
                    infer_fps: (c.inferred - last_inf) as f64 / dt,
                    learn_fps: (c.learned - last_learn) as f64 / dt,
                    queued: queued_now,
                };
                (last_tick, last_read, last_inf, last_learn) = (Instant::now(), r, c.inferred, c.learned);
                on_live(&live);
            }
            if sc.save_every > 0 && since_save >= sc.save_every && consecutive_refused == 0 {
                csv.flush().map_err(|e| Error::io(&csv_path, e))?;
                session.state.extra = serde_json::to_value(&c).map_err(|e| Error::Training(e.to_string()))?;
                session.save()?;
                since_save = 0;
            }
        }
        Ok(())
    })();
    reader_stop.store(true, Ordering::Relaxed);
    drop(rx);
    if !interrupted {
        // The source ended (or failed): the reader is done or about to be.
        let _ = reader.join();
    }
    result?;
    c.dropped = dropped0 + dropped.load(Ordering::Relaxed);
    csv.flush().map_err(|e| Error::io(&csv_path, e))?;
    session.state.extra = serde_json::to_value(&c).map_err(|e| Error::Training(e.to_string()))?;
    session.save()?;
    let wall = t_start.elapsed().as_secs_f64().max(1e-9);
    Ok(Summary {
        input_fps: read.load(Ordering::Relaxed) as f64 / wall,
        infer_fps: (c.inferred - inf0) as f64 / wall,
        learn_fps: (c.learned - learn0) as f64 / wall,
        infer_ms: median(&mut infer_ms),
        learn_ms: median(&mut learn_ms),
        counters: c,
        interrupted,
        wall_s: wall,
    })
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
        cfg.online.method = "ft".into();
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
        cfg.online.method = "ft".into();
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
        // Resuming from it works, and the next save cleans up.
        let l2 = setup(d.path(), &cfg);
        let mut s2 = OnlineSession::open(&cfg, l2, &none, (0.5, 0.01), d.path()).unwrap();
        s2.save().unwrap();
        assert!(ck.exists() && !d.path().join("checkpoint.old").exists() && !d.path().join("checkpoint.new").exists());
    }
}
