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
//!   the newest frame on the calling thread and publishes its weights every
//!   `stream.publish_every` steps (a copy sent whole: no torn weights). Use it where depth must
//!   keep camera rate while learning goes on; which frames are learned on depends on timing.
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
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, TrySendError};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

pub use crate::config::Policy;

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
    /// Median latency from a frame's arrival (read from the source) to its depth written, ms.
    pub latency_p50_ms: f64,
    /// 99th-percentile latency, ms.
    pub latency_p99_ms: f64,
    /// Weight publications to the inference thread (policy `async`).
    pub published: u64,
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

/// [`crate::stats::median`] of a stream's timings; 0 when nothing was timed (no frame inferred
/// or learned), as the summary's rates are.
fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() { 0.0 } else { crate::stats::median(v) }
}

/// [`crate::stats::quantile`] of a stream's timings; 0 when nothing was timed.
fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() { 0.0 } else { crate::stats::quantile(v, q) }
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
    let policy = sc.policy;
    if cfg.mode == Mode::Sfm && !cfg.model.learn_intrinsics && source.calibration().is_none() {
        return Err(Error::config("model.learn_intrinsics", "false, but the stream has no intrinsics (pass an intrinsics file)"));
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
    let csv = super::open_csv(&csv_path, CSV_HEADER, Some(c.csv_rows as usize))?;

    if !source.seek(c.next_index) {
        tracing::info!("{} cannot seek: continuing with its next frame as position {}", source.describe(), c.next_index);
    }
    tracing::info!("streaming {} (policy {}, queue {})", source.describe(), sc.policy, sc.queue);
    if !session.resumed() && !checkpoint::exists(&session.run_dir().join("checkpoint"), STATE_FILE) {
        // A first saved state, so that a roll-back always has a target.
        session.state.extra = serde_json::to_value(&c).map_err(|e| Error::Training(e.to_string()))?;
        session.save()?;
    }
    let prep =
        Prep { mode: cfg.mode, width: cfg.data.width, height: cfg.data.height, native: None, calib: source.calibration(), prev: None };
    let period = (sc.fps > 0.0).then(|| Duration::from_secs_f64(1.0 / sc.fps));
    // Frames are dropped only where a camera would lose them: a live source, or a recording
    // paced at `stream.fps`. An unpaced recording waits for the learner under every policy.
    let blocking = policy == Policy::Every || (!source.live() && period.is_none());
    let (rx, reader) = Reader::spawn(source, sc.queue, blocking, period, max_items);
    let t_start = Instant::now();
    let dropped0 = c.dropped;
    let (inf0, learn0) = (c.inferred, c.learned);
    let mut run = Run {
        c,
        csv,
        csv_path,
        prep,
        dropped0,
        infer_ms: Vec::new(),
        learn_ms: Vec::new(),
        latency_ms: Vec::new(),
        published: 0,
        live: Live::default(),
    };
    let guard = Guard { sigma_k: sc.guard_sigma, abs_cap: sc.guard_cap };
    let mut env = Env { cfg, policy, reader: &reader, stop, on_live, guard, interrupted: false };
    let result = if policy == Policy::Async {
        run_async(&mut env, session, rx, outputs, &mut run)
    } else {
        let r = run_sync(&mut env, session, &rx, outputs, &mut run);
        drop(rx);
        r
    };
    let interrupted = env.interrupted;
    let mut c = run.c.clone();
    c.dropped = dropped0 + reader_dropped(&reader);
    let read = reader.finish(interrupted);
    // Saved in every case, also after an error (a full output disk, a failed step): what was
    // learned so far is kept, and the error is returned after the save.
    let saved = run.csv.flush().map_err(|e| Error::io(&run.csv_path, e)).and_then(|()| save_or_roll_back(session, &mut c));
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
        input_fps: read as f64 / wall,
        infer_fps: (c.inferred - inf0) as f64 / wall,
        learn_fps: (c.learned - learn0) as f64 / wall,
        infer_ms: median(&mut run.infer_ms),
        learn_ms: median(&mut run.learn_ms),
        latency_p50_ms: percentile(&mut run.latency_ms, 0.5),
        latency_p99_ms: percentile(&mut run.latency_ms, 0.99),
        published: run.published,
        counters: c,
        interrupted,
        wall_s: wall,
    })
}

/// The reader thread: decodes the source into a bounded queue, each item with the instant it was
/// read (for latencies). `blocking`: wait at a full queue (else drop the item, counted). The
/// queue's receiving end goes to the one thread that consumes it.
struct Reader {
    read: Arc<AtomicU64>,
    dropped: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<()>,
}

impl Reader {
    fn spawn(
        mut source: Box<dyn FrameSource>,
        queue: usize,
        blocking: bool,
        period: Option<Duration>,
        max_items: Option<u64>,
    ) -> (Receiver<(Item, Instant)>, Reader) {
        let (tx, rx) = mpsc::sync_channel::<(Item, Instant)>(queue);
        let read = Arc::new(AtomicU64::new(0));
        let dropped = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let handle = {
            let (read, dropped, stop) = (read.clone(), dropped.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut tick = Instant::now();
                let mut n = 0u64;
                while !stop.load(Ordering::Relaxed) && max_items.is_none_or(|m| n < m) {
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
                    let msg = (item, Instant::now());
                    if blocking {
                        if tx.send(msg).is_err() {
                            break;
                        }
                    } else {
                        match tx.try_send(msg) {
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
        (rx, Reader { read, dropped, stop, handle })
    }

    /// Stops the reader (its queue's receiver must be dropped already); waits for it when the
    /// source ended by itself (an interrupted reader may be blocked in a read and is left to the
    /// process's exit). Returns the items read.
    fn finish(self, interrupted: bool) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        let Reader { read, handle, .. } = self;
        if !interrupted && handle.join().is_err() {
            tracing::error!("the frame reader thread panicked");
        }
        read.load(Ordering::Relaxed)
    }
}

fn reader_dropped(r: &Reader) -> u64 {
    r.dropped.load(Ordering::Relaxed)
}

/// What a stream run accumulates: counters, the log, frame preparation and timings.
struct Run {
    c: Counters,
    csv: std::fs::File,
    csv_path: PathBuf,
    prep: Prep,
    dropped0: u64,
    infer_ms: Vec<f64>,
    learn_ms: Vec<f64>,
    latency_ms: Vec<f64>,
    published: u64,
    live: Live,
}

impl Run {
    fn skipped_row(&mut self, index: u64, name: &str, reason: &str, queued: usize) -> Result<()> {
        self.c.skipped_frames += 1;
        tracing::warn!("skipped frame: {reason}");
        writeln!(self.csv, "{index},{},skipped,,,,,{queued},,,,", name.replace(',', ";")).map_err(|e| Error::io(&self.csv_path, e))?;
        self.c.csv_rows += 1;
        Ok(())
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
) -> Result<(super::online::StepRecord, bool)> {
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
    on_live: &'a mut dyn FnMut(&Live),
    guard: Guard,
    interrupted: bool,
}

/// The synchronous policies: one thread infers and learns in turn.
fn run_sync(
    env: &mut Env,
    session: &mut OnlineSession,
    rx: &Receiver<(Item, Instant)>,
    outputs: &mut Outputs,
    run: &mut Run,
) -> Result<()> {
    let (sc, policy, reader, guard) = (&env.cfg.stream, env.policy, env.reader, env.guard);
    let mut ticker = Ticker::new(&run.c);
    let mut consecutive_refused = 0usize;
    let mut since_save = 0usize;
    loop {
        if env.stop.load(Ordering::Relaxed) {
            env.interrupted = true;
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
        for (item, t_read) in batch {
            run.c.next_index = item.index + 1;
            run.c.handled += 1;
            let (index, name) = (item.index, item.name.clone());
            match run.prep.prepare(item) {
                Ok(r) => ready.push((r, t_read)),
                Err(reason) => run.skipped_row(index, &name, &reason, queued_now)?,
            }
        }
        let n_ready = ready.len();
        for (k, (r, t_read)) in ready.into_iter().enumerate() {
            let t0 = Instant::now();
            let depth = session.learner.predict_depth(&r.infer, true)?;
            if let Err(e) = write_outputs(outputs, r.index, &depth) {
                // This frame and the rest of the batch are redone after a restart.
                run.c.next_index = r.index;
                return Err(e);
            }
            let ims = t0.elapsed().as_secs_f64() * 1e3;
            run.infer_ms.push(ims);
            run.latency_ms.push(t_read.elapsed().as_secs_f64() * 1e3);
            run.c.inferred += 1;
            let learn_this = match policy {
                Policy::Every => true,
                Policy::Latest => k + 1 == n_ready,
                Policy::InferOnly | Policy::Async => false,
            };
            let mut row = (String::new(), String::new(), String::new());
            let mut status = "inferred";
            match (&r.learn, learn_this) {
                (Some(s), true) => {
                    let t1 = Instant::now();
                    let (rec, _) = learn_step(session, s, &guard, &mut run.c, &mut consecutive_refused, sc.rollback_after)?;
                    let lms = t1.elapsed().as_secs_f64() * 1e3;
                    run.learn_ms.push(lms);
                    since_save += 1;
                    status = "learned";
                    row = (format!("{lms:.2}"), format!("{:.6}", rec.loss), rec.update.name().to_string());
                }
                (Some(_), false) if policy == Policy::Latest => run.c.not_learned += 1,
                _ => {}
            }
            run.c.dropped = run.dropped0 + reader_dropped(reader);
            run.frame_row(r.index, &r.name, status, ims, &row, queued_now)?;
        }
        run.c.dropped = run.dropped0 + reader_dropped(reader);
        if let Some(live) = ticker.tick(&run.c, reader.read.load(Ordering::Relaxed), queued_now) {
            (env.on_live)(&live);
            run.live = live;
        }
        if sc.save_every > 0 && since_save >= sc.save_every && consecutive_refused == 0 {
            run.csv.flush().map_err(|e| Error::io(&run.csv_path, e))?;
            save_or_roll_back(session, &mut run.c)?;
            since_save = 0;
        }
    }
    Ok(())
}

/// A copy of every variable of the learner's networks (weights and BN statistics), to publish.
fn snapshot(learner: &Learner) -> Vec<(String, tch::Tensor)> {
    tch::no_grad(|| learner.vs().variables().into_iter().map(|(n, t)| (n, t.detach().copy())).collect())
}

/// Copies a published snapshot into `learner`'s variables (names must match).
fn load_snapshot(learner: &Learner, snap: &[(String, tch::Tensor)]) -> Result<()> {
    let vars = learner.vs().variables();
    tch::no_grad(|| {
        for (n, t) in snap {
            let v = vars.get(n).ok_or_else(|| Error::Training(format!("published weights name an unknown variable {n}")))?;
            v.shallow_clone().copy_(t);
        }
        Ok(())
    })
}

fn locked<'m, T>(m: &'m Mutex<T>) -> Result<std::sync::MutexGuard<'m, T>> {
    m.lock().map_err(|_| Error::Training("a stream thread panicked while holding the stream's state".into()))
}

/// The asynchronous policy: an inference thread answers every frame from the most recently
/// published weights (its own copy of the networks), and hands the newest learnable sample to
/// the learner, which trains on this thread and publishes its weights every
/// `stream.publish_every` steps. The learner's steps, saves and roll-backs are those of the
/// synchronous policies; which frames it learns on depends on timing.
fn run_async(
    env: &mut Env,
    session: &mut OnlineSession,
    rx: Receiver<(Item, Instant)>,
    outputs: &mut Outputs,
    run: &mut Run,
) -> Result<()> {
    let (cfg, reader, stop, guard) = (env.cfg, env.reader, env.stop, env.guard);
    let sc = &cfg.stream;
    let shared = Mutex::new(run);
    let mailbox: Mutex<Option<Sample>> = Mutex::new(None);
    let wake = Condvar::new();
    let quit = AtomicBool::new(false);
    let infer_done = AtomicBool::new(false);
    let (snap_tx, snap_rx) = mpsc::channel::<Vec<(String, tch::Tensor)>>();
    snap_tx.send(snapshot(&session.learner)).map_err(|_| Error::Training("the inference thread is gone".into()))?;
    std::thread::scope(|scope| {
        let (shared, mailbox, wake, quit, infer_done) = (&shared, &mailbox, &wake, &quit, &infer_done);
        let outputs = &mut *outputs;
        let inference = scope.spawn(move || -> Result<()> {
            let r = (|| -> Result<()> {
                let device = crate::device::parse_device(&cfg.runtime.device)?;
                let net = Learner::new(cfg, device)?;
                loop {
                    if stop.load(Ordering::Relaxed) || quit.load(Ordering::Relaxed) {
                        break;
                    }
                    let mut newest = None;
                    while let Ok(s) = snap_rx.try_recv() {
                        newest = Some(s);
                    }
                    if let Some(s) = newest {
                        load_snapshot(&net, &s)?;
                    }
                    let (item, t_read) = match rx.recv_timeout(Duration::from_millis(100)) {
                        Ok(i) => i,
                        Err(RecvTimeoutError::Timeout) => continue,
                        Err(RecvTimeoutError::Disconnected) => break,
                    };
                    let (index, name) = (item.index, item.name.clone());
                    let ready = {
                        let mut g = locked(shared)?;
                        g.c.next_index = index + 1;
                        g.c.handled += 1;
                        match g.prep.prepare(item) {
                            Ok(r) => r,
                            Err(reason) => {
                                g.skipped_row(index, &name, &reason, 0)?;
                                continue;
                            }
                        }
                    };
                    let t0 = Instant::now();
                    let depth = net.predict_depth(&ready.infer, true)?;
                    let written = write_outputs(outputs, ready.index, &depth);
                    let ims = t0.elapsed().as_secs_f64() * 1e3;
                    let mut g = locked(shared)?;
                    if let Err(e) = written {
                        g.c.next_index = ready.index;
                        return Err(e);
                    }
                    g.c.inferred += 1;
                    g.infer_ms.push(ims);
                    g.latency_ms.push(t_read.elapsed().as_secs_f64() * 1e3);
                    g.c.dropped = g.dropped0 + reader_dropped(reader);
                    g.frame_row(ready.index, &ready.name, "inferred", ims, &Default::default(), 0)?;
                    if let Some(s) = ready.learn
                        && locked(mailbox)?.replace(s).is_some()
                    {
                        g.c.not_learned += 1;
                    }
                    wake.notify_one();
                }
                Ok(())
            })();
            infer_done.store(true, Ordering::Relaxed);
            wake.notify_one();
            r
        });
        let learned = (|| -> Result<()> {
            let mut ticker = Ticker::new(&locked(&shared)?.c);
            let mut consecutive_refused = 0usize;
            let (mut since_save, mut since_publish) = (0usize, 0usize);
            loop {
                if stop.load(Ordering::Relaxed) {
                    env.interrupted = true;
                    break;
                }
                let next = {
                    let mut m = locked(&mailbox)?;
                    if m.is_none() {
                        if infer_done.load(Ordering::Relaxed) {
                            break;
                        }
                        m = wake
                            .wait_timeout(m, Duration::from_millis(100))
                            .map_err(|_| Error::Training("the inference thread panicked".into()))?
                            .0;
                    }
                    m.take()
                };
                let Some(s) = next else { continue };
                let t1 = Instant::now();
                let mut c = locked(&shared)?.c.clone();
                let (_, rolled_back) = learn_step(session, &s, &guard, &mut c, &mut consecutive_refused, sc.rollback_after)?;
                let lms = t1.elapsed().as_secs_f64() * 1e3;
                since_save += 1;
                since_publish += 1;
                let publish = rolled_back || since_publish >= sc.publish_every.max(1);
                if publish {
                    // A failed send means the inference thread ended: nothing to publish to.
                    let _ = snap_tx.send(snapshot(&session.learner));
                    since_publish = 0;
                }
                let mut g = locked(&shared)?;
                g.published += publish as u64;
                g.learn_ms.push(lms);
                (g.c.learned, g.c.refused_updates, g.c.rollbacks) = (c.learned, c.refused_updates, c.rollbacks);
                if let Some(live) = ticker.tick(&g.c, reader.read.load(Ordering::Relaxed), 0) {
                    (env.on_live)(&live);
                    g.live = live;
                }
                if sc.save_every > 0 && since_save >= sc.save_every && consecutive_refused == 0 {
                    // The log and the counters are taken together, then saved without holding
                    // them: inference goes on meanwhile, and rows after the taken count are redone
                    // after a restart.
                    g.csv.flush().map_err(|e| Error::io(&g.csv_path, e))?;
                    let mut c = g.c.clone();
                    drop(g);
                    let before = c.rollbacks;
                    save_or_roll_back(session, &mut c)?;
                    if c.rollbacks > before {
                        locked(&shared)?.c.rollbacks += c.rollbacks - before;
                        let _ = snap_tx.send(snapshot(&session.learner));
                    }
                    since_save = 0;
                }
            }
            Ok(())
        })();
        quit.store(true, Ordering::Relaxed);
        let inferred = inference.join().unwrap_or_else(|_| Err(Error::Training("the inference thread panicked".into())));
        learned.and(inferred)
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
