//! The stereo evaluation suite: a trained network next to an untrained one and a constant-depth
//! baseline, on the test sets of several groups, with per-domain breakdowns.

use super::{EvalResult, evaluate_stereo, median_gt_depth, protocol_for};
use crate::config::Config;
use crate::data::sample::{DepthMap, StereoSample};
use crate::data::splits::{Group, Split};
use crate::error::Result;
use crate::train::StereoLearner;
use crate::train::pretrain::render_stereo;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A test set: its group and frames.
pub struct TestSet {
    /// Group.
    pub group: Group,
    /// Frames (with ground truth for both cameras).
    pub samples: Vec<StereoSample>,
}

impl TestSet {
    /// Renders the test split of `group`.
    pub fn render(cfg: &Config, group: Group) -> TestSet {
        TestSet {
            group,
            samples: render_stereo(cfg, group, Split::Test, &mut || {}),
        }
    }
}

/// Rows (predictors) × test sets.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Suite {
    /// (predictor name, test set name → result), in display order.
    pub rows: Vec<(String, BTreeMap<String, EvalResult>)>,
}

impl Suite {
    /// The result of `row` on `set`.
    pub fn get(&self, row: &str, set: &str) -> Option<&EvalResult> {
        self.rows
            .iter()
            .find(|r| r.0 == row)
            .and_then(|r| r.1.get(set))
    }
}

/// Evaluates `learner` (named `name`) on every test set; with `baselines`, also a freshly
/// initialised network ("untrained") and the constant depth equal to the test set's median GT
/// ("constant").
pub fn stereo_suite(
    cfg: &Config,
    learner: &StereoLearner,
    name: &str,
    sets: &[TestSet],
    baselines: bool,
) -> Result<Suite> {
    let left_gt = cfg.eval.stereo_left_gt;
    let mut suite = Suite::default();
    if baselines {
        let mut row = BTreeMap::new();
        for s in sets {
            let p = protocol_for(cfg, s.group.indoor(), false);
            let c = median_gt_depth(&s.samples, left_gt, p.max_depth) as f32;
            let r = evaluate_stereo(&s.samples, &p, left_gt, &mut |x| {
                Ok(DepthMap {
                    width: x.left.width,
                    height: x.left.height,
                    data: vec![c; (x.left.width * x.left.height) as usize],
                })
            })?;
            row.insert(s.group.name().to_string(), r);
        }
        suite.rows.push(("constant".into(), row));
        crate::rng::seed_torch(cfg.seed.wrapping_add(12345));
        let fresh = StereoLearner::new(cfg, learner.device)?;
        suite
            .rows
            .push(("untrained".into(), eval_rows(cfg, &fresh, sets)?));
    }
    suite
        .rows
        .push((name.to_string(), eval_rows(cfg, learner, sets)?));
    Ok(suite)
}

fn eval_rows(
    cfg: &Config,
    l: &StereoLearner,
    sets: &[TestSet],
) -> Result<BTreeMap<String, EvalResult>> {
    let left_gt = cfg.eval.stereo_left_gt;
    let mut row = BTreeMap::new();
    for s in sets {
        let p = protocol_for(cfg, s.group.indoor(), false);
        let r = evaluate_stereo(&s.samples, &p, left_gt, &mut |x| {
            l.predict_depth(x, left_gt)
        })?;
        row.insert(s.group.name().to_string(), r);
    }
    Ok(row)
}

/// Markdown: one table per test set (rows × metrics) and one per-domain AbsRel table.
pub fn suite_markdown(suite: &Suite, title: &str) -> String {
    let mut out = format!("## {title}\n\n");
    let sets: Vec<String> = suite
        .rows
        .first()
        .map(|r| r.1.keys().cloned().collect())
        .unwrap_or_default();
    for set in &sets {
        let rows: Vec<(String, crate::eval::Metrics)> = suite
            .rows
            .iter()
            .filter_map(|(n, m)| m.get(set).map(|r| (n.clone(), r.mean)))
            .collect();
        let frames = suite
            .rows
            .first()
            .and_then(|r| r.1.get(set))
            .map(|r| r.frames)
            .unwrap_or(0);
        out.push_str(&format!("### test set `{set}` ({frames} frames)\n\n"));
        out.push_str(&crate::report::metrics_table(&rows));
        out.push('\n');
        let domains: Vec<String> = suite
            .rows
            .first()
            .and_then(|r| r.1.get(set))
            .map(|r| r.per_domain.keys().cloned().collect())
            .unwrap_or_default();
        out.push_str("AbsRel per domain:\n\n| method |");
        for d in &domains {
            out.push_str(&format!(" {d} |"));
        }
        out.push_str("\n|---|");
        for _ in &domains {
            out.push_str("---:|");
        }
        out.push('\n');
        for (n, m) in &suite.rows {
            out.push_str(&format!("| {n} |"));
            for d in &domains {
                let v = m
                    .get(set)
                    .and_then(|r| r.per_domain.get(d))
                    .map(|x| x.abs_rel)
                    .unwrap_or(f64::NAN);
                out.push_str(&format!(" {v:.4} |"));
            }
            out.push('\n');
        }
        out.push('\n');
    }
    out
}
