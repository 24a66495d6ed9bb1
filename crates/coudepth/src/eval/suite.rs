//! The evaluation suite: trained networks next to an untrained one, a constant-depth baseline
//! and (synthetic world) the mean depth map of the pre-training frames, on the test sets of
//! several groups, with per-domain breakdowns. Stereo depth is metric (from the calibration);
//! SfM depth is median-scaled per frame.

use super::{EvalResult, evaluate, mean_depth_map, median_gt_depth, protocol_for};
use crate::config::{Config, Dataset, Mode};
use crate::data::groups::split_samples;
use crate::data::sample::{DepthMap, Sample};
use crate::data::splits::{Group, Split};
use crate::error::{Error, Result};
use crate::train::Learner;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A test set: its group and frames.
pub struct TestSet {
    /// Group.
    pub group: Group,
    /// Samples of the config's mode, with ground truth.
    pub samples: Vec<Sample>,
}

impl TestSet {
    /// The test split of `group` (rendered, or read from disk for real datasets). A test set of
    /// 0 frames is an error naming where its frames were looked for, never an evaluation whose
    /// metrics are all 0.
    pub fn load(cfg: &Config, group: Group) -> Result<TestSet> {
        let samples = split_samples(cfg, group, Split::Test)?;
        if samples.is_empty() {
            let key = match (cfg.data.dataset, group) {
                (Dataset::Real, Group::Outdoor) => "data.kitti_root / data.kitti_eigen_list",
                (Dataset::Real, Group::Indoor) => "data.nyu_root",
                (Dataset::Real, Group::Weather) => "data.vkitti_root",
                _ => "data.test_sequences",
            };
            return Err(Error::config(key, format!("the `{}` test set has 0 frames", group.name())));
        }
        Ok(TestSet { group, samples })
    }
}

/// Rows (predictors) × test sets.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Suite {
    /// (predictor name, test set name → result), in display order.
    pub rows: Vec<(String, BTreeMap<String, EvalResult>)>,
}

/// Evaluates each `(name, learner)` on every test set; with `baselines`, first the network as
/// pre-training initialises it ([`Learner::initial`], "untrained"), the constant depth equal
/// to the test set's median GT ("constant") and, on the synthetic world, the per-pixel
/// geometric mean of the group's pre-training ground truth ("mean map", [`mean_depth_map`]).
pub fn suite(cfg: &Config, learners: &[(&str, &Learner)], sets: &[TestSet], baselines: bool) -> Result<Suite> {
    let mut suite = Suite::default();
    if baselines {
        let device = learners.first().map(|l| l.1.device()).unwrap_or(tch::Device::Cpu);
        suite.rows.extend(baseline_rows(cfg, sets, device)?);
    }
    for (name, l) in learners {
        let row = eval_rows(cfg, l, sets)?;
        for (set, r) in &row {
            warn_if_collapsed(name, set, r);
        }
        suite.rows.push((name.to_string(), row));
    }
    Ok(suite)
}

/// Logs a warning when the network `name` has collapsed to a constant depth on test set `set`
/// ([`EvalResult::collapsed`]): its metrics there are then a constant depth's.
pub fn warn_if_collapsed(name: &str, set: &str, r: &EvalResult) {
    if r.collapsed() {
        tracing::warn!(
            "`{name}` predicts one depth for every pixel on the `{set}` test set ({}): the network has collapsed to a constant depth",
            r.spread
        );
    }
}

/// Pre-training frames the mean-map baseline averages, evenly spaced over the split (the
/// demo's stereo weather split has 1 440; rendering them all took most of a minute).
pub const MEAN_MAP_FRAMES: usize = 240;

/// The baseline rows of [`suite`], in display order: "constant" (the test set's median GT
/// depth everywhere), "mean map" (synthetic world only: [`mean_depth_map`] of at most
/// [`MEAN_MAP_FRAMES`] of the group's pre-training frames) and "untrained"
/// ([`Learner::initial`] on `device`).
pub fn baseline_rows(cfg: &Config, sets: &[TestSet], device: tch::Device) -> Result<Vec<(String, BTreeMap<String, EvalResult>)>> {
    let left = cfg.eval.stereo_left_gt;
    let scaling = cfg.mode == Mode::Sfm;
    let mut rows = Vec::new();
    let mut row = BTreeMap::new();
    for s in sets {
        let p = protocol_for(cfg, s.group.indoor(), scaling);
        let c = median_gt_depth(&s.samples, left, p.max_depth) as f32;
        let r = evaluate(&s.samples, &p, left, &mut |x| {
            let im = x.image(left);
            Ok(DepthMap { width: im.width, height: im.height, data: vec![c; (im.width * im.height) as usize] })
        })?;
        row.insert(s.group.name().to_string(), r);
    }
    rows.push(("constant".into(), row));
    // The mean depth map needs the pre-training frames' ground truth: the synthetic world
    // renders it; the real datasets' training frames carry sparse or no depth.
    if cfg.data.dataset == Dataset::Synthetic {
        let mut row = BTreeMap::new();
        for s in sets {
            let p = protocol_for(cfg, s.group.indoor(), scaling);
            let train = crate::data::splits::render_split_sampled(cfg, s.group, Split::Pretrain, MEAN_MAP_FRAMES, &mut || {});
            let Some(map) = mean_depth_map(&train, left, p.max_depth) else {
                tracing::debug!("test set `{}`: no pre-training ground truth, no mean-map baseline", s.group.name());
                continue;
            };
            let r = evaluate(&s.samples, &p, left, &mut |x| {
                let im = x.image(left);
                if (im.width, im.height) != (map.width, map.height) {
                    return Err(Error::Shape {
                        context: "eval::suite mean map",
                        message: format!("{}: {}×{} frame, {}×{} pre-training maps", x.id(), im.width, im.height, map.width, map.height),
                    });
                }
                Ok(map.clone())
            })?;
            row.insert(s.group.name().to_string(), r);
        }
        rows.push(("mean map".into(), row));
    }
    let fresh = Learner::initial(cfg, device)?;
    rows.push(("untrained".into(), eval_rows(cfg, &fresh, sets)?));
    Ok(rows)
}

/// Evaluates one learner on every test set (test set name → result).
pub fn eval_rows(cfg: &Config, l: &Learner, sets: &[TestSet]) -> Result<BTreeMap<String, EvalResult>> {
    let left = cfg.eval.stereo_left_gt;
    let mut row = BTreeMap::new();
    for s in sets {
        let p = protocol_for(cfg, s.group.indoor(), cfg.mode == Mode::Sfm);
        let r = evaluate(&s.samples, &p, left, &mut |x| l.predict_depth(x, left))?;
        row.insert(s.group.name().to_string(), r);
    }
    Ok(row)
}
