//! The loss tracker's initial statistics measured on the online objective (issue 18, METHOD.md
//! §3.1): the tracker models the loss L_t of the incoming online sample, so its starting (μ, σ²)
//! are measured the way an online step computes L_t — the pre-trained network, batch 1, BN in
//! training mode, the online loss weights (`loss.sfm_smooth_online`) — over held pre-training
//! frames of the online group. Pre-training's running statistics are of batch-4 losses with
//! another smoothness weight, a different quantity.

use super::learner::Learner;
use crate::config::{Config, Group, Mode, OnlineBatchNorm};
use crate::data::sets::SampleSet;
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Frames of a calibration pass (evenly spaced over the online group's pre-training frames).
pub const CALIBRATION_FRAMES: usize = 64;

/// The file a calibration is stored in, in the pre-training run's folder.
pub const CALIBRATION_FILE: &str = "tracker_calibration.json";

/// A calibration of the loss tracker, with what it was measured on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Mean online loss μ (loss units).
    pub mean: f64,
    /// Population variance σ² of the online losses (loss units squared).
    pub var: f64,
    /// Frames the statistics were measured on.
    pub frames: usize,
    /// The mode they were measured in.
    pub mode: Mode,
    /// The group whose pre-training frames were used (the online group).
    pub group: Group,
    /// The SfM smoothness weight of the online loss used (`loss.sfm_smooth_online`).
    pub smooth: f64,
    /// BN during the measurement (`online.batch_norm`; files written before the option
    /// existed were measured in training mode).
    #[serde(default = "train_mode")]
    pub batch_norm: OnlineBatchNorm,
}

fn train_mode() -> OnlineBatchNorm {
    OnlineBatchNorm::Train
}

impl Calibration {
    /// Whether this calibration was measured for online learning under `cfg` (same mode, online
    /// group, online loss weight and BN mode).
    pub fn fits(&self, cfg: &Config) -> bool {
        self.mode == cfg.mode
            && self.group == cfg.data.online_group
            && self.smooth == cfg.loss.sfm_smooth_online
            && self.batch_norm == cfg.online.batch_norm
    }

    /// (μ, σ²).
    pub fn stats(&self) -> (f64, f64) {
        (self.mean, self.var)
    }

    /// Reads `dir/tracker_calibration.json`; `None` when there is none or it was measured for
    /// other settings than `cfg`'s. A file that exists but cannot be parsed is an error naming it.
    pub fn load(dir: &Path, cfg: &Config) -> Result<Option<Calibration>> {
        let p = dir.join(CALIBRATION_FILE);
        if !p.exists() {
            return Ok(None);
        }
        let t = std::fs::read_to_string(&p).map_err(|e| Error::io(&p, e))?;
        let c: Calibration = serde_json::from_str(&t).map_err(|e| Error::data(&p, e.to_string()))?;
        Ok(c.fits(cfg).then_some(c))
    }

    /// Writes `dir/tracker_calibration.json` (atomically).
    pub fn save(&self, dir: &Path) -> Result<()> {
        let p = dir.join(CALIBRATION_FILE);
        let t = serde_json::to_string_pretty(self).map_err(|e| Error::data(&p, e.to_string()))?;
        crate::continual::replay::write_atomic(&p, t.as_bytes())
    }
}

/// Measures the online loss of `learner` on up to `frames` samples evenly spaced over the first
/// part of `set` (the online group's pre-training frames, [`crate::data::groups::online_data`]
/// puts them first), one sample at a time as an online step does, without changing the
/// learner: no gradient is kept and the BN running statistics are restored afterwards.
/// Non-finite losses are left out (and counted in the log); none finite is an error.
pub fn calibrate(cfg: &Config, learner: &Learner, set: &dyn SampleSet, frames: usize) -> Result<Calibration> {
    let n = set.parts().first().copied().unwrap_or(0);
    if n == 0 || frames == 0 {
        return Err(Error::Training("tracker calibration: the pre-training set of the online group is empty".into()));
    }
    let k = frames.min(n);
    // Evenly spaced: the j-th of k over 0..n.
    let idx: Vec<usize> = (0..k).map(|j| j * n / k).collect();
    let losses = online_losses(cfg, learner, set, &idx)?;
    if losses.len() < k {
        tracing::info!("tracker calibration: {} of {k} losses were not finite and were left out", k - losses.len());
    }
    let Some((mean, var)) = crate::stats::mean_var(&losses) else {
        return Err(Error::Training("tracker calibration: no pre-training frame gave a finite online loss".into()));
    };
    // One frame (or identical ones) would give σ² = 0 and an infinite D_t: floor σ at 0.1 % of μ.
    let var = var.max((1e-3 * mean).powi(2)).max(f64::MIN_POSITIVE);
    Ok(Calibration {
        mean,
        var,
        frames: losses.len(),
        mode: cfg.mode,
        group: cfg.data.online_group,
        smooth: cfg.loss.sfm_smooth_online,
        batch_norm: cfg.online.batch_norm,
    })
}

/// The online loss L_t (loss units) of `learner` on each sample `indices` of `set`, one sample at
/// a time as an online step computes it (batch 1, BN as `online.batch_norm` says, `loss.sfm_smooth_online`),
/// without changing the learner: no gradient, BN running statistics restored. Non-finite losses
/// are left out (logged at DEBUG).
fn online_losses(cfg: &Config, learner: &Learner, set: &dyn SampleSet, indices: &[usize]) -> Result<Vec<f64>> {
    let buffers = learner.buffers();
    let saved: Vec<tch::Tensor> = buffers.iter().map(|t| t.copy()).collect();
    let smooth = cfg.loss.sfm_smooth_online;
    let bn_train = cfg.online.batch_norm.batch_statistics();
    let mut losses = Vec::with_capacity(indices.len());
    let mut result = Ok(());
    for &i in indices {
        let step = set.sample(i).and_then(|s| tch::no_grad(|| learner.loss_t(&[&s], smooth, bn_train)).map(|(l, _)| l.double_value(&[])));
        match step {
            Ok(l) if l.is_finite() => losses.push(l),
            Ok(l) => tracing::debug!("sample {i} has a non-finite online loss {l}: left out"),
            Err(e) => {
                result = Err(e);
                break;
            }
        }
    }
    Learner::restore_buffers(&buffers, &saved);
    result.map(|()| losses)
}

/// The pre-trained network's online loss level on one domain of a stream.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DomainLevel {
    /// The domain, as the stream names it.
    pub domain: String,
    /// Mean online loss over the measured frames (loss units).
    pub mean: f64,
    /// Population standard deviation of those losses.
    pub std: f64,
    /// Frames measured.
    pub frames: usize,
}

/// The online loss level of `learner` on each domain of `stream`, in stream order (each run of
/// consecutive frames of one domain is one entry): up to `per_domain` frames evenly spaced over
/// it. Shows whether the stream's domain changes are real shifts for the network (issue 18).
pub fn domain_levels(cfg: &Config, learner: &Learner, stream: &dyn SampleSet, per_domain: usize) -> Result<Vec<DomainLevel>> {
    let mut runs: Vec<(String, usize, usize)> = Vec::new();
    for i in 0..stream.count() {
        let d = stream.domain(i)?;
        match runs.last_mut() {
            Some(r) if r.0 == d => r.2 = i + 1,
            _ => runs.push((d, i, i + 1)),
        }
    }
    let mut out = Vec::new();
    for (domain, a, b) in runs {
        let k = per_domain.clamp(1, b - a);
        let idx: Vec<usize> = (0..k).map(|j| a + j * (b - a) / k).collect();
        let l = online_losses(cfg, learner, stream, &idx)?;
        let (mean, var) = crate::stats::mean_var(&l).unwrap_or((f64::NAN, f64::NAN));
        out.push(DomainLevel { domain, mean, std: var.sqrt(), frames: l.len() });
    }
    Ok(out)
}

/// The loss tracker's initial (μ, σ²) for an online run under `cfg` from the pre-trained
/// `learner`, as `online.tracker_init` says: fixed values, pre-training's running statistics
/// (`pretrain_stats`), or a calibration — read from `cache_dir` when one fitting `cfg` is stored
/// there, otherwise measured on `pretrain_set` and stored there. With no pre-training frames to
/// measure on (`pretrain_set` empty, e.g. `stream --replay-set none`) a calibration falls back to
/// `pretrain_stats`, and says so.
pub fn tracker_init(
    cfg: &Config,
    learner: &Learner,
    pretrain_set: &dyn SampleSet,
    pretrain_stats: (f64, f64),
    cache_dir: Option<&Path>,
) -> Result<(f64, f64)> {
    use crate::config::{TrackerInit, TrackerSource};
    match cfg.online.tracker_init {
        TrackerInit::Fixed([m, v]) => Ok((m, v)),
        TrackerInit::From(TrackerSource::Pretrain) => Ok(pretrain_stats),
        TrackerInit::From(TrackerSource::Calibrate) => {
            if let Some(dir) = cache_dir
                && let Some(c) = Calibration::load(dir, cfg)?
            {
                return Ok(c.stats());
            }
            if pretrain_set.count() == 0 {
                tracing::warn!("no pre-training frames to calibrate the loss tracker on: it starts from pre-training's running statistics");
                return Ok(pretrain_stats);
            }
            let c = calibrate(cfg, learner, pretrain_set, CALIBRATION_FRAMES)?;
            tracing::info!("loss tracker calibrated on {} pre-training frames: mean {:.5}, variance {:.3e}", c.frames, c.mean, c.var);
            if let Some(dir) = cache_dir
                && let Err(e) = c.save(dir)
            {
                // A read-only run folder costs a re-measurement next time, nothing else.
                tracing::warn!("the tracker calibration could not be stored: {e}");
            }
            Ok(c.stats())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::sample::Sample;
    use crate::data::synthetic::{Domain, Sequence};

    fn frames(domain: &str, n: usize, cfg: &Config) -> Vec<Sample> {
        let seq = Sequence::new(Domain::parse(domain).unwrap_or_else(|e| panic!("{e}")), 3, n);
        (0..n).map(|i| Sample::Stereo(seq.stereo(i, cfg.data.width, cfg.data.height))).collect()
    }

    fn state(l: &Learner) -> Vec<(String, Vec<f32>)> {
        let mut v: Vec<(String, Vec<f32>)> = l
            .vs()
            .variables()
            .into_iter()
            .map(|(n, t)| (n, Vec::<f32>::try_from(t.flatten(0, -1).to_kind(tch::Kind::Float)).unwrap()))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    #[test]
    fn calibration_is_the_population_statistics_of_single_frame_losses_and_changes_nothing() {
        let cfg = Config::tiny();
        crate::rng::seed_torch(7);
        let learner = Learner::new(&cfg, tch::Device::Cpu).unwrap();
        // Two parts: 6 frames of the online group, then 5 of another that must not be used.
        let first = frames("highway", 6, &cfg);
        let other = frames("rooms", 5, &cfg);
        let chain = crate::data::sets::Chain(vec![Box::new(first.clone()), Box::new(other)]);
        let before = state(&learner);
        // 3 of 6 evenly spaced: frames 0, 2, 4.
        let c = calibrate(&cfg, &learner, &chain, 3).unwrap();
        assert_eq!(state(&learner), before, "calibration changed a weight or a BN running statistic");
        // Each frame's loss alone, with a fresh copy of the same weights (so nothing of the
        // calibration's forward passes can leak into these).
        let l: Vec<f64> = [0, 2, 4]
            .iter()
            .map(|&i| {
                let mut f = Learner::new(&cfg, tch::Device::Cpu).unwrap();
                f.vs_mut().copy(learner.vs()).unwrap();
                tch::no_grad(|| f.loss(&[&first[i]], cfg.loss.sfm_smooth_online).unwrap().0.double_value(&[]))
            })
            .collect();
        let mean = (l[0] + l[1] + l[2]) / 3.0;
        let var = ((l[0] - mean).powi(2) + (l[1] - mean).powi(2) + (l[2] - mean).powi(2)) / 3.0;
        assert!((c.mean - mean).abs() < 1e-9 * mean.abs().max(1.0), "{} vs {mean}", c.mean);
        assert!((c.var - var).abs() < 1e-9 * var.max(1e-12) + 1e-15, "{} vs {var}", c.var);
        assert_eq!((c.frames, c.group, c.mode), (3, cfg.data.online_group, cfg.mode));
        assert!(c.var > 0.0, "three different frames have different losses");
        // Stored and read back; settings it does not fit (another online group) read as none.
        let d = tempfile::tempdir().unwrap();
        c.save(d.path()).unwrap();
        assert_eq!(Calibration::load(d.path(), &cfg).unwrap(), Some(c.clone()));
        let mut other_cfg = cfg.clone();
        other_cfg.data.online_group = Group::Weather;
        assert_eq!(Calibration::load(d.path(), &other_cfg).unwrap(), None);
        // Nor does one measured with BN in training mode fit online steps with frozen BN, whose
        // losses are another quantity: the same frames measured frozen give another mean.
        let mut frozen = cfg.clone();
        frozen.online.batch_norm = OnlineBatchNorm::Frozen;
        assert_eq!(Calibration::load(d.path(), &frozen).unwrap(), None);
        let cf = calibrate(&frozen, &learner, &chain, 3).unwrap();
        assert_eq!(cf.batch_norm, OnlineBatchNorm::Frozen);
        assert!((cf.mean - c.mean).abs() > 1e-6 * c.mean.abs(), "frozen {} against training-mode {}", cf.mean, c.mean);
        // Levels per domain run of a stream: frames 0, 2, 4 of the 6 highway ones (the same three
        // as above), then 3 of the 5 rooms frames (evenly spaced: 0, 1, 3).
        let mut stream = first.clone();
        stream.extend(frames("rooms", 5, &cfg));
        let lv = domain_levels(&cfg, &learner, &stream, 3).unwrap();
        assert_eq!(lv.iter().map(|x| (x.domain.as_str(), x.frames)).collect::<Vec<_>>(), [("highway", 3), ("rooms", 3)]);
        assert!((lv[0].mean - mean).abs() < 1e-9 * mean.abs().max(1.0) && (lv[0].std - var.sqrt()).abs() < 1e-9);
        assert_eq!(state(&learner), before, "measuring levels changed the learner");
        std::fs::write(d.path().join(CALIBRATION_FILE), "{").unwrap();
        let e = Calibration::load(d.path(), &cfg).unwrap_err().to_string();
        assert!(e.contains(CALIBRATION_FILE), "{e}");
    }
}
