//! Deployment (`coudepth stream`): learn while deployed, from a live or recorded camera.
//!
//! A reader thread decodes the source into a bounded queue; the learner thread infers depth for
//! frames and learns online with the configured method under a real-time policy:
//! - `every`: infer and learn on every frame; the reader waits when the queue is full;
//! - `latest`: the learner infers every queued frame and learns on the newest one only; on a
//!   live source (standard input) or a recording paced with `stream.fps`, the reader never
//!   waits and a frame arriving at a full queue is dropped (counted);
//! - `infer-only`: no learning.
//!
//! An unpaced recording (a folder, `synthetic:`) is never dropped from: its reader waits for the
//! learner under every policy, so every usable frame gets depth.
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
use super::online::{Guard, OnlineSession, OnlineState, STATE_FILE, Update, load_checkpoint};
use super::{Adam, Learner};
use crate::config::{Config, Mode};
use crate::continual::Regularizer;
use crate::continual::replay::unusable_entries;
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
    /// No state was saved yet (a process killed before its first save): a start begins fresh.
    pub fresh: bool,
    /// Learning steps of the saved learner.
    pub steps: i64,
    /// Counters saved with it.
    pub counters: Counters,
    /// Replay samples named by the saved index that are usable (size, checksum, decodable).
    pub replay_samples: usize,
    /// Their bytes.
    pub replay_bytes: u64,
    /// Samples of the index the learner will drop (file, reason): at its start (missing, wrong
    /// size) or when it draws them (checksum, undecodable).
    pub replay_unusable: Vec<(String, String)>,
    /// Replay samples the learner has dropped so far (unreadable when drawn or restored).
    pub replay_dropped: usize,
    /// The checkpoint folder loaded (the `.old` one after an interrupted save).
    pub checkpoint: PathBuf,
}

/// The stream counters saved in a state's `extra` (default when none were saved yet).
fn counters_of(st: &OnlineState, ck: &Path) -> Result<Counters> {
    if st.extra.is_null() {
        return Ok(Counters::default());
    }
    serde_json::from_value(st.extra.clone())
        .map_err(|e| Error::data(checkpoint::current(ck).join(STATE_FILE), format!("stream counters: {e}")))
}

/// Verifies the saved state of `state_dir` without changing it, through the loading code a start
/// runs: its `config.toml`, the learner built from it, [`load_checkpoint`] (state JSON, model,
/// Adam moments and anchor; names, shapes and finiteness), the stream counters; and every replay
/// sample its index names. A folder with no saved state yet is reported as `fresh` (a start
/// begins from the `--from` run); samples a start would drop are listed, not errors.
pub fn check_state(state_dir: &Path) -> Result<StateReport> {
    if !state_dir.is_dir() {
        return Err(Error::data(state_dir, "not a state folder (no such directory)"));
    }
    let ck = state_dir.join("checkpoint");
    if !checkpoint::exists(&ck, STATE_FILE) {
        return Ok(StateReport {
            fresh: true,
            steps: 0,
            counters: Counters::default(),
            replay_samples: 0,
            replay_bytes: 0,
            replay_unusable: Vec::new(),
            replay_dropped: 0,
            checkpoint: ck,
        });
    }
    let cfg = Config::load(&state_dir.join("config.toml"))?;
    let mut learner = Learner::new(&cfg, tch::Device::Cpu)?;
    let o = &cfg.online;
    let mut opt = Adam::new(learner.vs(), o.lr, o.beta1, o.beta2);
    let mut reg = Regularizer::new(learner.vs(), o.gamma);
    let st = load_checkpoint(&ck, &mut learner, &mut opt, &mut reg)?;
    let counters = counters_of(&st, &ck)?;
    let bad = unusable_entries(&state_dir.join("replay"), &st.replay);
    let ok: Vec<_> = st.replay.entries.iter().filter(|e| !bad.iter().any(|b| b.0 == e.file)).collect();
    Ok(StateReport {
        fresh: false,
        steps: st.step,
        counters,
        replay_samples: ok.len(),
        replay_bytes: ok.iter().map(|e| e.bytes).sum(),
        replay_unusable: bad,
        replay_dropped: st.replay_dropped,
        checkpoint: checkpoint::current(&ck),
    })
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

/// Writes `path` through `write` on a temporary name in the same folder, then renames it: a
/// failed write (a full disk) leaves no partial file under the final name, and the temporary
/// one is removed.
fn write_whole(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.partial.png"));
    let r = write(&tmp).and_then(|()| std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e)));
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

fn write_outputs(out: &mut Outputs, index: u64, depth: &DepthMap) -> Result<()> {
    if let Some(dir) = &out.dir {
        if out.png16 {
            let p = dir.join("depth").join(format!("{index:06}.png"));
            write_whole(&p, |t| io::save_depth_png16(depth, 256.0, t))?;
        }
        if out.color {
            let p = dir.join("color").join(format!("{index:06}.png"));
            write_whole(&p, |t| io::save_rgb(&io::colorize_depth_auto(depth), t))?;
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
    let mut c = counters_of(&session.state, &session.run_dir().join("checkpoint"))?;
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
    let period = (sc.fps > 0.0).then(|| Duration::from_secs_f64(1.0 / sc.fps));
    // Frames are dropped only where a camera would lose them: a live source, or a recording
    // paced at `stream.fps`. An unpaced recording waits for the learner under every policy.
    let blocking = policy == Policy::Every || (!source.live() && period.is_none());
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
                if let Err(e) = write_outputs(outputs, r.index, &depth) {
                    // This frame and the rest of the batch are redone after a restart.
                    c.next_index = r.index;
                    return Err(e);
                }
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
                        } else if rec.update == Update::NonFiniteWeights {
                            // Never serve depth from poisoned weights: back to the last saved
                            // (always finite) state at once.
                            c.refused_updates += 1;
                            tracing::warn!("non-finite weights after an update: rolling back to the last saved state");
                            session.rollback()?;
                            c.rollbacks += 1;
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
                save_or_roll_back(session, &mut c)?;
                since_save = 0;
            }
        }
        Ok(())
    })();
    reader_stop.store(true, Ordering::Relaxed);
    drop(rx);
    if !interrupted {
        // The source ended (or failed): the reader is done or about to be.
        if reader.join().is_err() {
            tracing::error!("the frame reader thread panicked");
        }
    }
    c.dropped = dropped0 + dropped.load(Ordering::Relaxed);
    // Saved in every case, also after an error (a full output disk, a failed step): what was
    // learned so far is kept, and the error is returned after the save.
    let saved = csv.flush().map_err(|e| Error::io(&csv_path, e)).and_then(|()| save_or_roll_back(session, &mut c));
    match (result, saved) {
        (Err(e), Err(s)) => {
            tracing::error!("saving the state after the error failed too: {s}");
            return Err(e);
        }
        (Err(e), Ok(())) => return Err(e),
        (Ok(()), Err(s)) => return Err(s),
        (Ok(()), Ok(())) => {}
    }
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
        tch::no_grad(|| w.shallow_clone().fill_(f64::NAN));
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
        cfg.online.method = "rep".into();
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
        cfg.online.method = "prop".into();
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
        cfg.online.method = "ft".into();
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
        cfg.online.method = "ft".into();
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
        cfg.online.method = "ft".into();
        cfg.stream.queue = 1;
        for policy in ["every", "latest", "infer-only"] {
            cfg.stream.policy = policy.into();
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
        cfg.stream.policy = "latest".into();
        cfg.stream.fps = 1000.0;
        let d = tempfile::tempdir().unwrap();
        let none: Vec<Sample> = Vec::new();
        let mut s = OnlineSession::open(&cfg, setup(d.path(), &cfg), &none, (0.5, 0.01), d.path()).unwrap();
        let src = SyntheticSource::parse("city:1:40", true, cfg.data.width, cfg.data.height).unwrap();
        let stop = AtomicBool::new(false);
        let sum = run_stream(&cfg, &mut s, Box::new(src), &mut Outputs::default(), &stop, None, &mut |_| {}).unwrap();
        assert_eq!(sum.counters.inferred + sum.counters.dropped, 40, "{:?}", sum.counters);
    }
}
