//! Reports: markdown tables in the paper's shape, JSON, and qualitative image strips.

pub mod experiment;
pub mod plots;

use crate::data::io;
use crate::data::sample::{DepthMap, Frame};
use crate::eval::Metrics;
use crate::eval::suite::Suite;

/// A markdown table: one row per (name, metrics), the best value of each column in bold
/// (lowest for errors, highest for δ accuracies).
pub fn metrics_table(rows: &[(String, Metrics)]) -> String {
    let rows: Vec<TableRow> = rows.iter().map(|(n, m)| TableRow { name: n.clone(), mean: *m, sd: Metrics::default(), runs: 1 }).collect();
    table(&rows, false)
}

/// One row of a metrics table: the mean over `runs` runs and its standard deviation.
pub struct TableRow {
    /// Row label.
    pub name: String,
    /// Mean metrics.
    pub mean: Metrics,
    /// Their standard deviation (shown as `± sd` when `runs > 1`).
    pub sd: Metrics,
    /// Runs averaged.
    pub runs: usize,
}

/// The one metrics-table writer: a row per [`TableRow`] (with a `runs` column if asked), each
/// column's best value in bold when there are several rows (lowest for errors, highest for δ
/// accuracies; NaN cells are never best).
pub fn table(rows: &[TableRow], runs_column: bool) -> String {
    use std::fmt::Write as _;
    let cols = Metrics::default().columns();
    let mut s = String::from(if runs_column { "| method | runs |" } else { "| method |" });
    for (n, _) in cols {
        let _ = write!(s, " {n} |");
    }
    s.push_str(if runs_column { "\n|---|---:|" } else { "\n|---|" });
    for _ in cols {
        s.push_str("---:|");
    }
    s.push('\n');
    let best: Vec<f64> = (0..cols.len())
        .map(|c| {
            let it = rows.iter().map(|r| r.mean.columns()[c].1);
            if c >= 4 { it.fold(f64::NEG_INFINITY, f64::max) } else { it.fold(f64::INFINITY, f64::min) }
        })
        .collect();
    for r in rows {
        let _ = write!(s, "| {} |", r.name);
        if runs_column {
            let _ = write!(s, " {} |", r.runs);
        }
        for (c, (_, v)) in r.mean.columns().iter().enumerate() {
            let text = if r.runs > 1 { format!("{v:.4} ± {:.4}", r.sd.columns()[c].1) } else { format!("{v:.4}") };
            if rows.len() > 1 && *v == best[c] {
                let _ = write!(s, " **{text}** |");
            } else {
                let _ = write!(s, " {text} |");
            }
        }
        s.push('\n');
    }
    s
}

/// Markdown: one table per test set (rows × metrics) and one per-domain AbsRel table.
pub fn suite_markdown(suite: &Suite, title: &str) -> String {
    let mut out = format!("## {title}\n\n");
    let sets: Vec<String> = suite.rows.first().map(|r| r.1.keys().cloned().collect()).unwrap_or_default();
    for set in &sets {
        let rows: Vec<(String, crate::eval::Metrics)> =
            suite.rows.iter().filter_map(|(n, m)| m.get(set).map(|r| (n.clone(), r.mean))).collect();
        let first = suite.rows.first().and_then(|r| r.1.get(set));
        let (frames, dropped) = first.map(|r| (r.frames, r.dropped)).unwrap_or((0, 0));
        let left_out = if dropped > 0 { format!("; {dropped} left out without ground truth") } else { String::new() };
        out.push_str(&format!("### test set `{set}` ({frames} frames{left_out})\n\n"));
        out.push_str(&metrics_table(&rows));
        out.push('\n');
        out.push_str(&collapse_lines(suite, set));
        let domains: Vec<String> =
            suite.rows.first().and_then(|r| r.1.get(set)).map(|r| r.per_domain.keys().cloned().collect()).unwrap_or_default();
        out.push_str("AbsRel per domain:\n\n");
        let rows: Vec<(String, Vec<f64>)> = suite
            .rows
            .iter()
            .map(|(n, m)| {
                (
                    n.clone(),
                    domains.iter().map(|d| m.get(set).and_then(|r| r.per_domain.get(d)).map(|x| x.abs_rel).unwrap_or(f64::NAN)).collect(),
                )
            })
            .collect();
        out.push_str(&domain_table(&domains, &rows));
        out.push('\n');
    }
    out
}

/// For each predictor of `suite` but the constant baseline that has collapsed on test set
/// `set` ([`crate::eval::EvalResult::collapsed`]), a line saying so, with its within-frame
/// spread against the truth's: its metrics there are a constant depth's, whatever they are.
pub fn collapse_lines(suite: &Suite, set: &str) -> String {
    let mut out = String::new();
    for (name, results) in suite.rows.iter().filter(|(n, _)| n != "constant") {
        if let Some(r) = results.get(set).filter(|r| r.collapsed()) {
            out.push_str(&format!(
                "**`{name}` predicts one depth for every pixel of a frame here** ({}): it has collapsed to a constant depth, so its metrics on this set are a constant's, not a scene's.\n\n",
                r.spread
            ));
        }
    }
    out
}

/// A markdown table of one number per (row, domain), 4 decimals: `| method | d1 | d2 | … |`.
pub fn domain_table(domains: &[String], rows: &[(String, Vec<f64>)]) -> String {
    use std::fmt::Write as _;
    let mut s = String::from("| method |");
    for d in domains {
        let _ = write!(s, " {d} |");
    }
    s.push_str("\n|---|");
    for _ in domains {
        s.push_str("---:|");
    }
    s.push('\n');
    for (n, v) in rows {
        let _ = write!(s, "| {n} |");
        for x in v {
            let _ = write!(s, " {x:.4} |");
        }
        s.push('\n');
    }
    s
}

/// A qualitative strip: for each frame, its image, the colour-mapped ground truth and the
/// colour-mapped predictions (same colour range as the ground truth), side by side, one row per
/// frame.
pub fn qualitative(rows: &[(Frame, DepthMap, Vec<DepthMap>)]) -> Frame {
    let mut tiles = Vec::new();
    let mut cols = 2;
    for (img, gt, preds) in rows {
        let mut v: Vec<f32> = gt.data.iter().copied().filter(|&d| DepthMap::valid(d)).collect();
        v.sort_by(|a, b| a.total_cmp(b));
        let (lo, hi) = if v.is_empty() { (0.5, 80.0) } else { (v[v.len() * 2 / 100].max(1e-3), v[(v.len() * 98 / 100).min(v.len() - 1)]) };
        tiles.push(img.clone());
        // Depth maps may be at another resolution than the image (KITTI's raw-size GT).
        let (w, h) = (img.width, img.height);
        tiles.push(io::colorize_depth(gt, lo, hi.max(lo * 1.01)).resized(w, h));
        for p in preds {
            tiles.push(io::colorize_depth(p, lo, hi.max(lo * 1.01)).resized(w, h));
        }
        cols = 2 + preds.len();
    }
    io::contact_sheet(&tiles, cols)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn best_values_are_bold() {
        let a = Metrics { abs_rel: 0.1, a1: 0.9, ..Default::default() };
        let b = Metrics { abs_rel: 0.2, a1: 0.95, ..Default::default() };
        let t = metrics_table(&[("a".into(), a), ("b".into(), b)]);
        assert!(t.contains("| a | **0.1000** |"), "{t}");
        assert!(t.contains("**0.9500**"), "{t}");
    }

    #[test]
    fn a_collapsed_predictor_is_named_under_its_test_set() {
        use crate::eval::{EvalResult, Spread};
        let result = |pred: f64| EvalResult { frames: 2, spread: Spread { pred, gt: 0.318 }, ..Default::default() };
        let row = |name: &str, pred: f64| (name.to_string(), std::iter::once(("indoor".to_string(), result(pred))).collect());
        // The constant baseline is constant by construction and is never named; a network at
        // 0.31× the truth's spread is flat, not collapsed.
        let suite = Suite { rows: vec![row("constant", 0.0), row("untrained", 0.099), row("pretrained", 0.0)] };
        let md = suite_markdown(&suite, "t");
        assert!(md.contains("**`pretrained` predicts one depth for every pixel of a frame here** (within-frame std of ln depth 0.000 against the truth's 0.318)"), "{md}");
        assert!(!md.contains("`constant` predicts") && !md.contains("`untrained` predicts"), "{md}");
        assert_eq!(collapse_lines(&suite, "outdoor"), "");
    }
}
