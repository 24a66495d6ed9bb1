//! Self-supervised pre-training: shuffled epochs over the pre-training split of two dataset
//! groups interleaved 50/50, Adam, a per-step CSV, checkpoints, exact resume, and after every
//! epoch a check that the network has not collapsed to one depth for either group.

use super::adam::Adam;
use super::checkpoint::{self, State};
use super::learner::Learner;
use crate::config::{Config, LrSchedule, Mode};
use crate::continual::LossTracker;
use crate::data::augment::ColourJitter;
use crate::data::sample::{NEARLY_ONE_DEPTH, Sample};
use crate::data::sets::SampleSet;
use crate::data::splits::{self, Group, Split, World};
use crate::error::{Error, Result};
use crate::rng::SeededRng;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

/// The RNG stream of the flip augmentation (`pretrain.flip_probability`).
const FLIP_STREAM: u64 = 0xF11F_0000_0000;
/// The RNG stream of the colour augmentation (`pretrain.colour_jitter_probability`).
const COLOUR_STREAM: u64 = 0xC010_0000_0000;

/// How many frames of each pre-training group the collapse check predicts after every epoch
/// ([`prediction_spread`]), evenly spaced through the group's set.
pub const SPREAD_FRAMES: usize = 8;

/// The mean within-frame spread of `learner`'s depth (std of ln depth over each frame's
/// finite positive pixels, [`crate::data::sample::DepthMap::log_spread`]; scale-free, so unscaled SfM depth
/// serves) over up to `frames` samples of `set` at indices ⌊k·count/frames⌋, in inference mode
/// (nothing of the networks changes). `None` for an empty set.
pub fn prediction_spread(learner: &Learner, set: &dyn SampleSet, frames: usize) -> Result<Option<f64>> {
    let n = set.count();
    let frames = frames.min(n);
    if frames == 0 {
        return Ok(None);
    }
    let mut sum = 0.0;
    for k in 0..frames {
        sum += learner.predict_depth(&set.sample(k * n / frames)?, true)?.log_spread();
    }
    Ok(Some(sum / frames as f64))
}

/// The learning rate of (0-based) step `step` of `total` under `schedule` with base rate `lr`:
/// `step` keeps `lr` for the first ⌈0.75·total⌉ steps and uses `lr`/10 after them.
pub fn lr_at(schedule: LrSchedule, lr: f64, step: usize, total: usize) -> f64 {
    match schedule {
        LrSchedule::Constant => lr,
        LrSchedule::Step => {
            if step >= (3 * total).div_ceil(4) {
                lr * 0.1
            } else {
                lr
            }
        }
    }
}

/// Progress of one step, for progress bars.
#[derive(Clone, Debug)]
pub struct Progress {
    /// Steps done.
    pub step: usize,
    /// Steps in the whole run.
    pub total: usize,
    /// Epoch (0-based).
    pub epoch: usize,
    /// Loss of the step.
    pub loss: f64,
}

pub use crate::data::splits::render_split;

/// The pre-training split of one or more groups as a replay set rendered on demand (a drawn
/// sample is rendered when drawn, so a deployed stream starts without rendering the whole set).
pub struct SyntheticSet {
    refs: Vec<splits::FrameRef>,
    /// Frames per group, in order.
    parts: Vec<usize>,
    mode: Mode,
    width: u32,
    height: u32,
    world: std::sync::Mutex<World>,
}

impl SyntheticSet {
    /// The `split` frames of `groups` under `cfg` (mode, resolution, seed).
    pub fn new(cfg: &Config, groups: &[Group], split: Split) -> Self {
        let mut refs = Vec::new();
        let mut parts = Vec::new();
        for g in groups {
            let mut r = splits::frames(&cfg.data, cfg.seed, *g, split);
            if cfg.mode == Mode::Sfm {
                r.retain(|f| f.frame + f.gap < f.frames);
            }
            parts.push(r.len());
            refs.extend(r);
        }
        SyntheticSet {
            refs,
            parts,
            mode: cfg.mode,
            width: cfg.data.width,
            height: cfg.data.height,
            world: std::sync::Mutex::new(World::new(&cfg.data)),
        }
    }
}

impl SampleSet for SyntheticSet {
    fn count(&self) -> usize {
        self.refs.len()
    }
    fn parts(&self) -> Vec<usize> {
        self.parts.clone()
    }
    fn sample(&self, i: usize) -> Result<Sample> {
        let f = self.refs.get(i).ok_or_else(|| Error::config("online", format!("replay index {i} out of range ({})", self.refs.len())))?;
        let mut world = self.world.lock().map_err(|_| Error::Training("the synthetic replay set's cache was poisoned".into()))?;
        let seq = world.sequence(f);
        Ok(match self.mode {
            Mode::Stereo => Sample::Stereo(seq.stereo(f.frame, self.width, self.height)),
            Mode::Sfm => Sample::Video(seq.video_pair(f.frame, f.frame + f.gap, self.width, self.height)),
        })
    }
}

/// The 50/50 interleaving of two shuffled index lists: a0 b0 a1 b1 …; the shorter list is
/// reshuffled and cycled so that both groups contribute equally. Elements are (group, index).
pub fn interleave(n_a: usize, n_b: usize, rng: &mut SeededRng) -> Vec<(u8, usize)> {
    let n = n_a.max(n_b);
    let draw = |len: usize, rng: &mut SeededRng| {
        let mut out = Vec::new();
        while out.len() < n && len > 0 {
            let mut v: Vec<usize> = (0..len).collect();
            rng.shuffle(&mut v);
            out.extend(v);
        }
        out.truncate(n);
        out
    };
    let a = draw(n_a, rng);
    let b = draw(n_b, rng);
    let mut out = Vec::with_capacity(2 * n);
    for i in 0..n {
        if i < a.len() {
            out.push((0, a[i]));
        }
        if i < b.len() {
            out.push((1, b[i]));
        }
    }
    out
}

/// Rate of pre-training's running loss statistics (the online tracker's α_L, 0.1): their final
/// values start the online tracker.
const PRETRAIN_LOSS_RATE: f64 = 0.1;

/// Pre-trains the networks of `cfg.mode` on the pre-training splits of `data.online_group` and
/// `data.other_group` (or of the other group only, `data.pretrain_groups = "other"`), writing `run_dir/{config.toml, pretrain.csv, pretrain_spread.csv, checkpoint/}` (the spread: [`prediction_spread`] of each group after each epoch, with a warning under [`NEARLY_ONE_DEPTH`]). Resumes from
/// `run_dir/checkpoint` when it exists and returns at once when that run had finished.
/// `data` supplies the two groups' samples instead of rendering them.
pub fn pretrain(
    cfg: &Config,
    run_dir: &Path,
    data: Option<(Box<dyn SampleSet>, Box<dyn SampleSet>)>,
    on_step: &mut dyn FnMut(&Progress),
) -> Result<(Learner, State)> {
    let device = crate::device::parse_device(&cfg.runtime.device)?;
    // One owner per run folder for the whole run (released when this returns).
    let _lock = crate::lock::FolderLock::acquire(run_dir)?;
    cfg.save(&run_dir.join("config.toml"))?;
    let mut learner = Learner::initial(cfg, device)?;
    let mut opt = Adam::new(learner.vs(), cfg.pretrain.lr, cfg.pretrain.beta1, cfg.pretrain.beta2);
    let ck = run_dir.join("checkpoint");
    let mut state = if checkpoint::exists(&ck, "state.json") {
        let s = checkpoint::load_state(&ck)?;
        if s.mode != cfg.mode {
            return Err(Error::config(
                "mode",
                format!("{} holds a {:?} checkpoint, the config asks for {:?}", ck.display(), s.mode, cfg.mode),
            ));
        }
        if s.epoch >= cfg.pretrain.epochs {
            // Done: only the weights are read, so a finished checkpoint without optimiser
            // moments (shipped weights, `train::shipped`) loads too.
            checkpoint::load_model(&ck, learner.vs_mut())?;
            return Ok((learner, s));
        }
        if !checkpoint::has_optimiser(&ck) {
            return Err(Error::config(
                "pretrain.epochs",
                format!(
                    "{} holds {} finished epochs without optimiser moments (shipped weights); asking for {} cannot continue it — pre-train from scratch in another folder",
                    ck.display(),
                    s.epoch,
                    cfg.pretrain.epochs
                ),
            ));
        }
        let mut s = checkpoint::load(&ck, learner.vs_mut(), &mut opt)?;
        // A finished run asked for more epochs continues where it stopped.
        s.finished = false;
        tracing::info!("resuming pre-training at epoch {} batch {}", s.epoch, s.batch_in_epoch);
        s
    } else {
        State {
            mode: cfg.mode,
            step: 0,
            epoch: 0,
            batch_in_epoch: 0,
            finished: false,
            rng_epoch_start: SeededRng::derive(cfg.seed, 0x9E7),
            loss_mean: checkpoint::DEFAULT_TRACKER_INIT.0,
            loss_var: checkpoint::DEFAULT_TRACKER_INIT.1,
        }
    };
    let (a, b): (Box<dyn SampleSet>, Box<dyn SampleSet>) = match data {
        Some(d) => d,
        None => {
            let mut sets = crate::data::groups::pretrain_groups(cfg)
                .into_iter()
                .map(|g| crate::data::groups::split_set(cfg, g, Split::Pretrain))
                .collect::<Result<Vec<_>>>()?
                .into_iter();
            let first = sets.next().ok_or_else(|| Error::config("data.pretrain_groups", "no group to pre-train on"))?;
            // One group (`data.pretrain_groups = "other"`): an empty second set, so that the
            // interleaving is that group's shuffled samples alone.
            (first, sets.next().unwrap_or_else(|| Box::new(Vec::<Sample>::new())))
        }
    };
    let single = cfg.data.pretrain_groups == crate::config::PretrainGroups::Other;
    if a.count() == 0 || (b.count() == 0 && !single) {
        return Err(Error::config("data", "a pre-training split is empty"));
    }
    let bs = cfg.pretrain.batch_size;
    let per_epoch = (if single { a.count() } else { 2 * a.count().max(b.count()) }).div_ceil(bs);
    let total = per_epoch * cfg.pretrain.epochs;
    let csv_path = run_dir.join("pretrain.csv");
    let fresh = !csv_path.exists() || state.step == 0;
    // The columns of the logged loss terms (Learner::loss) of each mode.
    let header = match cfg.mode {
        Mode::Stereo => "step,epoch,loss,photometric,smoothness,step_ms",
        Mode::Sfm => "step,epoch,loss,photometric,geometry,smoothness,mask,fx_w,fy_h,cx_w,cy_h,step_ms",
    };
    let mut csv = super::open_csv(&csv_path, header, if fresh { None } else { Some(usize::MAX) })?;
    // After every epoch: does the network still predict a scene for each group, or one depth?
    let spread_path = run_dir.join("pretrain_spread.csv");
    let groups = crate::data::groups::pretrain_groups(cfg);
    let spread_keep = if fresh { None } else { Some(state.epoch * groups.len()) };
    let mut spread_csv = super::open_csv(&spread_path, "epoch,group,spread", spread_keep)?;
    // The epoch since which each group has been collapsed, if it is (a resumed run warns anew).
    let mut collapsed: Vec<Option<usize>> = vec![None; groups.len()];
    let mut first_running = state.step == 0;
    let mut governor = crate::device::ThreadGovernor::new(cfg.runtime.under_contention);
    while state.epoch < cfg.pretrain.epochs {
        let mut rng = state.rng_epoch_start.clone();
        let order = interleave(a.count(), b.count(), &mut rng);
        let batches: Vec<&[(u8, usize)]> = order.chunks(bs).collect();
        for (bi, chunk) in batches.iter().enumerate().skip(state.batch_in_epoch) {
            governor.tick();
            let t0 = Instant::now();
            let mut owned: Vec<Sample> =
                chunk.iter().map(|&(g, i)| if g == 0 { a.sample(i) } else { b.sample(i) }).collect::<Result<_>>()?;
            let mut mirrored = vec![false; owned.len()];
            if cfg.pretrain.flip_probability > 0.0 {
                // Drawn from (seed, step), not from a running stream, so a resumed run flips
                // exactly the samples the uninterrupted one would have.
                let mut flips = SeededRng::derive(cfg.seed, FLIP_STREAM ^ state.step as u64);
                for (s, m) in owned.iter_mut().zip(mirrored.iter_mut()) {
                    if flips.chance(cfg.pretrain.flip_probability) {
                        *m = true;
                        *s = s.mirrored();
                    }
                }
            }
            let mut colour = Vec::new();
            if cfg.pretrain.colour_jitter_probability > 0.0 {
                // Per (seed, step) like the flips: a resumed run jitters what the uninterrupted one would.
                let mut draws = SeededRng::derive(cfg.seed, COLOUR_STREAM ^ state.step as u64);
                colour = (0..owned.len())
                    .map(|_| draws.chance(cfg.pretrain.colour_jitter_probability).then(|| ColourJitter::draw(&mut draws)))
                    .collect();
            }
            let batch: Vec<&Sample> = owned.iter().collect();
            opt.zero_grad();
            let warmup = cfg.loss.sfm_geometry_warmup;
            learner.set_geometry_scale(if warmup == 0 { 1.0 } else { (state.step as f64 / warmup as f64).min(1.0) });
            let (loss, terms) = learner.loss_augmented(&batch, &mirrored, &colour, cfg.loss.sfm_smooth_pretrain, true)?;
            let lv = loss.double_value(&[]);
            if !lv.is_finite() {
                return Err(Error::Training(format!("non-finite loss at pre-training step {} ({terms:?})", state.step)));
            }
            loss.backward();
            opt.lr = lr_at(cfg.pretrain.lr_schedule, cfg.pretrain.lr, state.step as usize, total);
            opt.step();
            state.step += 1;
            state.batch_in_epoch = bi + 1;
            // Running loss statistics (rate 0.1) as the online tracker's starting point.
            if first_running {
                state.loss_mean = lv;
                state.loss_var = 0.0;
                first_running = false;
            } else {
                // The online tracker's own update (new-mean variance, METHOD.md §3.1).
                let mut t = LossTracker::new(state.loss_mean, state.loss_var, PRETRAIN_LOSS_RATE, false);
                t.update(lv);
                (state.loss_mean, state.loss_var) = (t.mean, t.var);
            }
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            let cols: Vec<String> = terms.iter().map(|(_, v)| format!("{v:.6}")).collect();
            writeln!(csv, "{},{},{:.6},{},{:.2}", state.step, state.epoch, lv, cols.join(","), ms).map_err(|e| Error::io(&csv_path, e))?;
            on_step(&Progress { step: state.step as usize, total, epoch: state.epoch, loss: lv });
            if cfg.pretrain.checkpoint_every > 0 && state.step as usize % cfg.pretrain.checkpoint_every == 0 {
                checkpoint::save(&ck, learner.vs(), &opt, &state)?;
            }
        }
        state.epoch += 1;
        state.batch_in_epoch = 0;
        state.rng_epoch_start = rng;
        state.finished = state.epoch >= cfg.pretrain.epochs;
        checkpoint::save(&ck, learner.vs(), &opt, &state)?;
        for ((g, set), since) in groups.iter().zip([&*a, &*b]).zip(collapsed.iter_mut()) {
            let Some(spread) = prediction_spread(&learner, set, SPREAD_FRAMES)? else { continue };
            writeln!(spread_csv, "{},{g},{spread:.6}", state.epoch).map_err(|e| Error::io(&spread_path, e))?;
            let e = state.epoch;
            let what = format!("within-frame std of ln depth {spread:.4}, under {NEARLY_ONE_DEPTH}");
            // Warned when a group collapses and when the run ends collapsed, not every epoch.
            match (spread < NEARLY_ONE_DEPTH, *since) {
                (true, first) if state.finished => tracing::warn!(
                    "pre-training ended with the network collapsed to a constant depth on the {g} group's frames ({what}, since epoch {}): another pretrain.init_seed or a lower pretrain.lr may learn ({})",
                    first.unwrap_or(e),
                    spread_path.display()
                ),
                (true, None) => tracing::warn!(
                    "pre-training epoch {e}: the network predicts nearly one depth for every pixel of the {g} group's frames ({what}): collapsed to a constant depth there for now; later epochs may recover it"
                ),
                (false, Some(_)) => {
                    tracing::info!("pre-training epoch {e}: the {g} frames' depth varies again (within-frame std of ln depth {spread:.3})")
                }
                _ => tracing::debug!("pre-training epoch {e}: {g} frames' within-frame std of ln depth {spread:.3}"),
            }
            *since = if spread < NEARLY_ONE_DEPTH { since.or(Some(e)) } else { None };
        }
    }
    if !checkpoint::exists(&ck, "state.json") {
        // Zero epochs: the initial network is the checkpoint.
        state.finished = true;
        checkpoint::save(&ck, learner.vs(), &opt, &state)?;
    }
    // The warm-up is pre-training's: whatever uses the returned learner gets the full term.
    learner.set_geometry_scale(1.0);
    Ok((learner, state))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One epoch of batch 8 over 5-frame sequences, one a domain: a few steps in `mode`.
    fn few_steps(mode: Mode) -> Config {
        let mut cfg = Config::tiny();
        cfg.mode = mode;
        cfg.data.frames_per_sequence = 5;
        cfg.data.pretrain_sequences = 1;
        cfg.data.frame_gap = 1;
        cfg.pretrain.epochs = 1;
        cfg.pretrain.batch_size = 8;
        cfg
    }

    #[test]
    fn the_csv_header_names_every_logged_column_of_both_modes() {
        for mode in [Mode::Stereo, Mode::Sfm] {
            let cfg = few_steps(mode);
            let d = tempfile::tempdir().unwrap();
            pretrain(&cfg, d.path(), None, &mut |_| {}).unwrap();
            let text = std::fs::read_to_string(d.path().join("pretrain.csv")).unwrap();
            let mut lines = text.lines();
            let header = lines.next().unwrap().split(',').count();
            let rows: Vec<usize> = lines.map(|l| l.split(',').count()).collect();
            assert!(!rows.is_empty());
            assert!(rows.iter().all(|&n| n == header), "{mode:?}: header has {header} columns, rows {rows:?}");
        }
    }

    #[test]
    fn the_geometry_warmup_ramps_the_logged_geometry_term_from_zero() {
        // SfM, a few steps: without a warm-up the first step's geometry term is that of a random
        // network (> 0); with `sfm_geometry_warmup = 4` step s (0-based) is scaled by s/4, so the
        // first is exactly 0 and the second a quarter of what the network's depth_diff gives.
        let run = |warmup: u64| {
            let mut cfg = few_steps(Mode::Sfm);
            cfg.loss.sfm_geometry_warmup = warmup;
            let d = tempfile::tempdir().unwrap();
            let (learner, _) = pretrain(&cfg, d.path(), None, &mut |_| {}).unwrap();
            let Learner::Sfm(l) = learner else { panic!("an SfM learner") };
            // The returned learner is back at the full term for whatever uses it next.
            assert_eq!(l.geometry_scale, 1.0);
            let text = std::fs::read_to_string(d.path().join("pretrain.csv")).unwrap();
            let mut lines = text.lines();
            let col = lines.next().unwrap().split(',').position(|c| c == "geometry").unwrap();
            lines.map(|r| r.split(',').nth(col).unwrap().parse::<f64>().unwrap()).collect::<Vec<f64>>()
        };
        let full = run(0);
        let ramped = run(4);
        assert!(full.len() >= 2 && full[0] > 0.0, "{full:?}");
        assert_eq!(ramped[0], 0.0, "{ramped:?}");
        assert!(ramped[1] > 0.0 && ramped[1] < full[1], "{ramped:?} vs {full:?}");
    }

    #[test]
    fn pretraining_on_the_other_group_only_takes_one_pass_over_it() {
        // Stereo, 5 frames a sequence, 1 sequence a domain: outdoor (online) and indoor (other)
        // each have 2 pre-training domains × 4 frames = 8 samples. Batch 2, one epoch: both
        // groups interleaved give 16 samples = 8 steps; the other group alone 8 samples = 4.
        for (groups, steps) in [(crate::config::PretrainGroups::Both, 8), (crate::config::PretrainGroups::Other, 4)] {
            let mut cfg = Config::tiny();
            cfg.data.frames_per_sequence = 5;
            cfg.data.pretrain_sequences = 1;
            cfg.pretrain.epochs = 1;
            cfg.pretrain.batch_size = 2;
            cfg.data.pretrain_groups = groups;
            let d = tempfile::tempdir().unwrap();
            let (_, st) = pretrain(&cfg, d.path(), None, &mut |_| {}).unwrap();
            assert_eq!(st.step, steps, "{groups}");
            let rows = std::fs::read_to_string(d.path().join("pretrain.csv")).unwrap().lines().count() - 1;
            assert_eq!(rows as i64, steps, "{groups}");
        }
    }

    #[test]
    fn a_resumed_flip_run_flips_what_the_uninterrupted_one_flips() {
        // Two epochs in one go against one epoch then a resume asked for two: the flips are
        // drawn from (seed, step), so the logged losses agree row for row; and a run without
        // flips logs different losses (the flips happened). All three start from one saved
        // initial network (a zero-epoch run, copied), so that tests seeding libtorch's global
        // RNG in parallel cannot change the start.
        // Both modes: SfM mirrors its pairs too (`VideoSample::mirrored`).
        for mode in [Mode::Stereo, Mode::Sfm] {
            resumed_augmentation_agrees(mode, |c, p| c.pretrain.flip_probability = p);
        }
    }

    #[test]
    fn a_resumed_colour_jitter_run_jitters_what_the_uninterrupted_one_jitters() {
        // As the flips: colour jitter drawn from (seed, step), both modes.
        for mode in [Mode::Stereo, Mode::Sfm] {
            resumed_augmentation_agrees(mode, |c, p| c.pretrain.colour_jitter_probability = p);
        }
    }

    /// Whole, resumed and un-augmented runs of `mode` with an augmentation whose probability
    /// `set` sets.
    fn resumed_augmentation_agrees(mode: Mode, set: fn(&mut Config, f64)) {
        let losses = |dir: &Path| -> Vec<String> {
            let text = std::fs::read_to_string(dir.join("pretrain.csv")).unwrap();
            text.lines().skip(1).map(|l| l.split(',').take(5).collect::<Vec<_>>().join(",")).collect()
        };
        let mut cfg = Config::tiny();
        cfg.mode = mode;
        cfg.data.frames_per_sequence = 5;
        cfg.data.pretrain_sequences = 1;
        cfg.pretrain.batch_size = 2;
        set(&mut cfg, 0.5);
        cfg.runtime.under_contention = crate::config::Contention::Keep;
        cfg.pretrain.epochs = 0;
        let init = tempfile::tempdir().unwrap();
        pretrain(&cfg, init.path(), None, &mut |_| {}).unwrap();
        let copy = || {
            let d = tempfile::tempdir().unwrap();
            let ck = d.path().join("checkpoint");
            std::fs::create_dir(&ck).unwrap();
            for e in std::fs::read_dir(init.path().join("checkpoint")).unwrap() {
                let e = e.unwrap();
                std::fs::copy(e.path(), ck.join(e.file_name())).unwrap();
            }
            d
        };
        let (whole, split, plain) = (copy(), copy(), copy());
        cfg.pretrain.epochs = 2;
        pretrain(&cfg, whole.path(), None, &mut |_| {}).unwrap();
        cfg.pretrain.epochs = 1;
        pretrain(&cfg, split.path(), None, &mut |_| {}).unwrap();
        cfg.pretrain.epochs = 2;
        pretrain(&cfg, split.path(), None, &mut |_| {}).unwrap();
        assert_eq!(losses(whole.path()).len(), 16, "{mode:?}");
        assert_eq!(losses(whole.path()), losses(split.path()), "{mode:?}");
        // The collapse check's log: a row per (epoch, group), the same after a resume.
        let spreads = |dir: &Path| std::fs::read_to_string(dir.join("pretrain_spread.csv")).unwrap();
        let rows: Vec<String> = spreads(whole.path()).lines().map(|l| l.rsplit_once(',').map_or(l, |(k, _)| k).to_string()).collect();
        let (on, other) = (cfg.data.online_group, cfg.data.other_group);
        assert_eq!(
            rows,
            ["epoch,group".to_string(), format!("1,{on}"), format!("1,{other}"), format!("2,{on}"), format!("2,{other}")],
            "{mode:?}"
        );
        assert_eq!(spreads(whole.path()), spreads(split.path()), "{mode:?}");
        set(&mut cfg, 0.0);
        pretrain(&cfg, plain.path(), None, &mut |_| {}).unwrap();
        assert_ne!(losses(whole.path()), losses(plain.path()), "{mode:?}");
    }

    #[test]
    fn a_network_with_its_disparity_head_zeroed_has_no_spread() {
        // With dispconv_0's weights and bias at 0 the disparity is sigmoid(0) at every pixel, so
        // the depth is one value: spread 0, under the collapse threshold, in both modes. The
        // untouched network predicts a varying depth. An empty set has no spread.
        for mode in [Mode::Stereo, Mode::Sfm] {
            let mut cfg = few_steps(mode);
            cfg.data.frames_per_sequence = 3;
            let set: Vec<Sample> = crate::data::groups::split_set(&cfg, cfg.data.online_group, Split::Pretrain)
                .and_then(|s| (0..s.count()).map(|i| s.sample(i)).collect())
                .unwrap();
            let learner = Learner::new(&cfg, tch::Device::Cpu).unwrap();
            let before = prediction_spread(&learner, &set, SPREAD_FRAMES).unwrap().unwrap();
            assert!(before > 1e-4, "{mode:?}: {before}");
            let mut zeroed = 0;
            for (name, t) in learner.vs().variables() {
                if name.contains("dispconv_0") {
                    let _ = tch::no_grad(|| t.shallow_clone().zero_());
                    zeroed += 1;
                }
            }
            assert!(zeroed >= 2, "{mode:?}: {zeroed} dispconv_0 tensors");
            let after = prediction_spread(&learner, &set, SPREAD_FRAMES).unwrap().unwrap();
            assert!(after < 1e-6 && after < NEARLY_ONE_DEPTH, "{mode:?}: {after}");
            assert!(prediction_spread(&learner, &Vec::<Sample>::new(), SPREAD_FRAMES).unwrap().is_none());
        }
    }

    #[test]
    fn the_step_schedule_divides_by_ten_for_the_last_quarter() {
        // 20 steps: 0..=14 at the base rate, 15..=19 (the last five) at a tenth.
        assert_eq!(lr_at(LrSchedule::Step, 1e-4, 14, 20), 1e-4);
        assert!((lr_at(LrSchedule::Step, 1e-4, 15, 20) - 1e-5).abs() < 1e-18);
        assert!((lr_at(LrSchedule::Step, 1e-4, 19, 20) - 1e-5).abs() < 1e-18);
        // 10 steps: ⌈7.5⌉ = 8 at the base rate.
        assert_eq!(lr_at(LrSchedule::Step, 2.0, 7, 10), 2.0);
        assert!((lr_at(LrSchedule::Step, 2.0, 8, 10) - 0.2).abs() < 1e-15);
        assert_eq!(lr_at(LrSchedule::Constant, 3.0, 19, 20), 3.0);
    }

    #[test]
    fn interleaving_alternates_and_covers_both_groups() {
        let mut rng = SeededRng::new(0);
        let o = interleave(3, 5, &mut rng);
        assert_eq!(o.len(), 10);
        for (i, (g, _)) in o.iter().enumerate() {
            assert_eq!(*g as usize, i % 2);
        }
        let mut b: Vec<usize> = o.iter().filter(|x| x.0 == 1).map(|x| x.1).collect();
        b.sort();
        assert_eq!(b, vec![0, 1, 2, 3, 4]);
        // Group a (3 items) cycles: each index at least once.
        let a: std::collections::HashSet<usize> = o.iter().filter(|x| x.0 == 0).map(|x| x.1).collect();
        assert_eq!(a.len(), 3);
    }
}
