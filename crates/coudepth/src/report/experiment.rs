//! The report of an experiment: the paper's table shapes (methods × {TDP, NDP}, mean ± std, best
//! in bold), per-domain AbsRel, forgetting after each domain, replay and speed, plots and
//! qualitative strips. Written as `report.md`, `results.csv` and PNGs.

use super::TableRow;
use super::plots::{self, Series};
use crate::config::{Config, Mode};
use crate::error::{Error, Result};
use crate::eval::Metrics;
use crate::experiment::{Outcome, per_domain, table_rows, test_sets};
use crate::train::online::{StepRecord, read_log};
use crate::train::{Learner, RunDir};
use std::fmt::Write as _;
use std::path::Path;

fn metric_table(rows: &[(String, Metrics, Metrics, usize)]) -> String {
    let rows: Vec<TableRow> =
        rows.iter().map(|(name, mean, sd, runs)| TableRow { name: name.clone(), mean: *mean, sd: *sd, runs: *runs }).collect();
    super::table(&rows, true)
}

/// Every mean result of `o` in CSV order: (method, seed, "tdp"/"ndp", metrics), the pre-trained
/// model first as method "none", seed 0.
fn each_result(o: &Outcome, mut f: impl FnMut(&str, u64, &str, &Metrics)) {
    f("none", 0, "tdp", &o.none.0.mean);
    f("none", 0, "ndp", &o.none.1.mean);
    for c in &o.cells {
        f(c.method.name(), c.seed, "tdp", &c.tdp.mean);
        f(c.method.name(), c.seed, "ndp", &c.ndp.mean);
    }
}

/// The seven metrics as CSV fields (abs_rel … a3).
fn metrics_csv(x: &Metrics) -> String {
    format!("{},{},{},{},{},{},{}", x.abs_rel, x.sq_rel, x.rmse, x.rmse_log, x.a1, x.a2, x.a3)
}

/// The paper's name of a `model.network`: "Proposed" (resnet18) or "DiffNet".
pub fn network_label(n: &str) -> &str {
    match n {
        "resnet18" => "Proposed",
        "diffnet" => "DiffNet",
        other => other,
    }
}

/// The paper's table with one row per (method, network) — e.g. "Prop. · DiffNet" — from the
/// outcomes of one experiment run with several networks (`[(network, outcome)]`), TDP then
/// NDP. Writes `out/report.md` and `out/results.csv` (with a `network` column) and returns
/// the markdown.
pub fn write_comparison(spec_name: &str, outcomes: &[(String, &Outcome)], out: &Path) -> Result<String> {
    let mut rows = Vec::new();
    let mut csv = String::from("network,method,set,abs_rel,sq_rel,rmse,rmse_log,a1,a2,a3\n");
    for (n, o) in outcomes {
        for r in table_rows(o) {
            rows.push((format!("{} · {}", r.0, network_label(n)), r));
        }
        each_result(o, |m, _, set, x| {
            let _ = writeln!(csv, "{n},{m},{set},{}", metrics_csv(x));
        });
    }
    let mut md = format!(
        "# {spec_name}: networks compared\n\nRows are method · network (Proposed = ResNet18 encoder + monodepth2-style decoder; DiffNet = HRNet encoder + fusion decoder). Each network's full report is in its folder ({}).\n\n## TDP\n\n",
        outcomes.iter().map(|(n, _)| format!("`{n}/report.md`")).collect::<Vec<_>>().join(", ")
    );
    md.push_str(&metric_table(&rows.iter().map(|(l, r)| (l.clone(), r.1, r.2, r.5)).collect::<Vec<_>>()));
    md.push_str("\n## NDP\n\n");
    md.push_str(&metric_table(&rows.iter().map(|(l, r)| (l.clone(), r.3, r.4, r.5)).collect::<Vec<_>>()));
    std::fs::write(out.join("results.csv"), csv).map_err(|e| Error::io(out.join("results.csv"), e))?;
    std::fs::write(out.join("report.md"), &md).map_err(|e| Error::io(out.join("report.md"), e))?;
    Ok(md)
}

/// A line for each of the TDP and NDP test sets (`none` = the pre-trained model's results on
/// them, in that order) on which the pre-trained model has collapsed to a constant depth
/// ([`crate::eval::EvalResult::collapsed`]): every method starts from it, so the set's numbers
/// are a constant depth's before online learning, and what follows is not forgetting of a scene.
pub fn pretrained_collapse_lines(none: &(crate::eval::EvalResult, crate::eval::EvalResult)) -> String {
    let mut md = String::new();
    for (set, r) in [("TDP", &none.0), ("NDP", &none.1)] {
        if r.collapsed() {
            let _ = write!(
                md,
                "**The pre-trained model predicts one depth for every pixel of a {set} frame** ({}): it has collapsed to a constant depth there, so every method starts from a constant on that set, and its {set} numbers do not measure forgetting of a learned scene.\n\n",
                r.spread
            );
        }
    }
    md
}

/// Writes the report of `o` (run in `out` with config `cfg`) and returns its markdown.
pub fn write(o: &Outcome, cfg: &Config, out: &Path) -> Result<String> {
    let sp = &o.spec;
    let mut md = format!(
        "# {}: {} online on `{}`, NDP on `{}` ({} preset)\n\nTDP = test set of the group trained online; NDP = the other group's test set; `none` = the pre-trained model before online learning. Mean ± population std over {} online seed(s); {} {}\n\n",
        sp.name,
        sp.mode,
        sp.online_group,
        sp.other_group,
        sp.preset,
        sp.seeds.len(),
        if cfg.online.weight_jitter > 0.0 {
            format!(
                "every method runs with every seed, each from the pre-trained weights jittered by its own relative N(0, {:e}²) (`online.weight_jitter`), so FT and Reg. have a spread too.",
                cfg.online.weight_jitter
            )
        } else {
            "FT and Reg. run once (no randomness online: no replay draws, no admissions).".to_string()
        },
        if sp.mode == Mode::Sfm {
            "SfM depth is median-scaled per frame."
        } else {
            "Stereo depth is metric (f_x·B / disparity), unscaled."
        }
    );
    let mut rows = table_rows(o);
    if !o.baselines.is_empty() {
        let names: Vec<&str> = o.baselines.iter().map(|b| b.0.as_str()).collect();
        let _ = write!(
            md,
            "Baselines, not trained online ({}): `constant` = the test set's median ground-truth depth everywhere; `mean map` = the per-pixel geometric mean of the group's pre-training ground truth (Eigen et al. 2014's \"mean\": what image position alone tells); `untrained` = the network at its initialisation.\n\n",
            names.join(", ")
        );
        for (name, (t, n)) in &o.baselines {
            rows.push((format!("{name} (baseline)"), t.mean, Metrics::default(), n.mean, Metrics::default(), 1));
        }
    }
    md.push_str(&pretrained_collapse_lines(&o.none));
    md.push_str("## TDP\n\n");
    md.push_str(&metric_table(&rows.iter().map(|r| (r.0.clone(), r.1, r.2, r.5)).collect::<Vec<_>>()));
    md.push_str("\n## NDP\n\n");
    md.push_str(&metric_table(&rows.iter().map(|r| (r.0.clone(), r.3, r.4, r.5)).collect::<Vec<_>>()));
    for (ndp, title) in [(false, "TDP"), (true, "NDP")] {
        let (domains, drows) = per_domain(o, ndp);
        let _ = write!(md, "\n## AbsRel per domain ({title} test set)\n\n");
        md.push_str(&super::domain_table(&domains, &drows));
        let png = out.join(format!("per_domain_{}.png", title.to_lowercase()));
        let r = plots::bars(&png, &format!("AbsRel per domain, {title} test set (lower is better)"), "AbsRel", &domains, &drows);
        if let Err(e) = r {
            tracing::warn!("{e}");
        }
    }
    // Forgetting: NDP and TDP AbsRel after each domain of the stream (first seed of each method).
    md.push_str("\n## After each domain of the stream (AbsRel, first seed)\n\n| method | set | pre-trained |");
    let first_cells: Vec<&crate::experiment::Cell> = sp.methods.iter().filter_map(|m| o.cells.iter().find(|c| &c.method == m)).collect();
    let doms: Vec<String> = first_cells.first().map(|c| c.after_domain.iter().map(|d| d.0.clone()).collect()).unwrap_or_default();
    for d in &doms {
        let _ = write!(md, " after {d} |");
    }
    md.push_str("\n|---|---|---:|");
    for _ in &doms {
        md.push_str("---:|");
    }
    md.push('\n');
    let mut forget_series: Vec<Series> = Vec::new();
    for c in &first_cells {
        let label = c.method.label();
        for (set, idx, none) in [("NDP", 2usize, o.none.1.mean.abs_rel), ("TDP", 1, o.none.0.mean.abs_rel)] {
            let _ = write!(md, "| {label} | {set} | {none:.4} |");
            let mut pts = vec![(0.0, none)];
            for (k, d) in c.after_domain.iter().enumerate() {
                let v = if idx == 1 { d.1 } else { d.2 };
                let _ = write!(md, " {v:.4} |");
                pts.push(((k + 1) as f64, v));
            }
            md.push('\n');
            if set == "NDP" {
                forget_series.push((label.to_string(), pts));
            }
        }
    }
    let fpng = out.join("forgetting.png");
    if let Err(e) = plots::lines(
        &fpng,
        "NDP AbsRel after each online domain (0 = pre-trained); rising = forgetting",
        "domains of the stream completed",
        "NDP AbsRel",
        &forget_series,
        &[],
        &[],
    ) {
        tracing::warn!("{e}");
    }
    // Replay and speed.
    md.push_str(
        "\n## Replay memory and speed\n\n| method | seed | stored frames | memory MB | mean step ms |\n|---|---:|---:|---:|---:|\n",
    );
    for c in &o.cells {
        let _ = writeln!(md, "| {} | {} | {} | {:.2} | {:.1} |", c.method, c.seed, c.stored, c.memory_bytes as f64 / 1e6, c.mean_step_ms);
    }
    novelty_sections(o, out, &mut md);
    // Stream plots per method (first seed): loss, D_t, admissions, memory.
    let mut mem_series: Vec<Series> = Vec::new();
    for c in &first_cells {
        let csv = out.join("online").join(format!("{}-s{}", c.method, c.seed)).join("online.csv");
        let rows = match read_log(&csv) {
            Ok(r) if !r.is_empty() => r,
            Ok(_) => continue,
            Err(e) => {
                tracing::warn!("no stream plots for {}: {e}", c.method);
                continue;
            }
        };
        let pos = |r: &StepRecord| r.position as f64;
        let online: Vec<_> = rows.iter().filter(|r| !r.replay).collect();
        let loss: Series = ("loss L_t (online steps)".into(), online.iter().map(|r| (pos(r), r.loss)).collect());
        let dt: Series = ("D_t (online steps)".into(), online.iter().map(|r| (pos(r), r.d_t.min(50.0))).collect());
        let stored: Series = ("stored (D_t > 1)".into(), rows.iter().filter(|r| r.stored).map(|r| (pos(r), r.d_t.min(50.0))).collect());
        // Guides: D_t = 1 (admission) and the top-10 % level a change's spike must reach.
        let (x0, x1) = (0.0, rows.last().map(pos).unwrap_or(1.0));
        let top = crate::eval::boundaries::fire_level(&rows, TOP_FRACTION).unwrap_or(1.0);
        let one: Series = ("D_t = 1 (admission)".into(), vec![(x0, 1.0), (x1, 1.0)]);
        let top_line: Series =
            (format!("top {:.0} % of online D_t ({top:.2})", TOP_FRACTION * 100.0), vec![(x0, top.min(50.0)), (x1, top.min(50.0))]);
        let vl: Vec<f64> = c.boundaries.iter().map(|&b| b as f64).collect();
        let p = out.join(format!("stream_{}.png", c.method));
        let label = c.method.label();
        if let Err(e) = plots::lines(
            &p,
            &format!("{label}: novelty D_t over the stream (grey = true domain changes, capped at 50)"),
            "stream position (frame)",
            "D_t",
            &[dt, one, top_line],
            &vl,
            &[stored],
        ) {
            tracing::warn!("{e}");
        }
        let p = out.join(format!("loss_{}.png", c.method));
        if let Err(e) = plots::lines(
            &p,
            &format!("{label}: self-supervised loss over the stream (grey = true domain changes)"),
            "stream position (frame)",
            "loss",
            &[loss],
            &vl,
            &[],
        ) {
            tracing::warn!("{e}");
        }
        mem_series.push((label.to_string(), rows.iter().map(|r| (pos(r), r.memory_frames as f64)).collect()));
    }
    if !mem_series.is_empty()
        && let Err(e) = plots::lines(
            &out.join("memory.png"),
            "Replay memory over the stream",
            "stream position (frame)",
            "stored frames",
            &mem_series,
            &[],
            &[],
        )
    {
        tracing::warn!("{e}");
    }
    // Qualitative strips: image, GT, pre-trained, each method's final model (first seed).
    let sets = test_sets(cfg)?;
    let mut models: Vec<(String, Learner)> = Vec::new();
    models.push(("none".into(), RunDir::new(out.join("pretrain")).learner(cfg)?));
    for c in &first_cells {
        let l = RunDir::new(out.join("online").join(format!("{}-s{}", c.method, c.seed))).learner(cfg)?;
        models.push((c.method.name().to_string(), l));
    }
    let left = cfg.eval.stereo_left_gt;
    let mut strip = Vec::new();
    for s in &sets {
        let n = s.samples.len();
        for i in [n / 5, 3 * n / 5] {
            let Some(x) = s.samples.get(i) else { continue };
            let Some(gt) = x.gt(left) else { continue };
            let mut preds = Vec::new();
            for (_, l) in &models {
                let p = l.predict_depth(x, left)?;
                preds.push(if sp.mode == Mode::Sfm { crate::eval::median_scaled(&p, gt) } else { p });
            }
            strip.push((x.image(left).clone(), gt.clone(), preds));
        }
    }
    crate::data::io::save_rgb(&super::qualitative(&strip), &out.join("qualitative.png"))?;
    let names: Vec<&str> = models.iter().map(|m| m.0.as_str()).collect();
    let _ = write!(
        md,
        "\n## Figures\n\n- `per_domain_tdp.png`, `per_domain_ndp.png`: AbsRel per domain and method\n- `forgetting.png`: NDP AbsRel after each domain of the stream\n- `stream_<method>.png`, `loss_<method>.png`: D_t and loss over the stream, true domain changes in grey, admissions as dots\n- `memory.png`: replay memory over the stream\n- `qualitative.png`: columns image, ground truth, then {}\n",
        names.join(", ")
    );
    // CSV of every cell.
    let mut csv = String::from("method,seed,set,abs_rel,sq_rel,rmse,rmse_log,a1,a2,a3\n");
    each_result(o, |m, seed, set, x| {
        let _ = writeln!(csv, "{m},{seed},{set},{}", metrics_csv(x));
    });
    std::fs::write(out.join("results.csv"), csv).map_err(|e| Error::io(out.join("results.csv"), e))?;
    std::fs::write(out.join("report.md"), &md).map_err(|e| Error::io(out.join("report.md"), e))?;
    Ok(md)
}

/// Frames after a true change in which its D_t spike is looked for.
pub const CHANGE_WINDOW: usize = 5;
/// A spike fires when it ranks in this top fraction of the stream's online D_t values.
pub const TOP_FRACTION: f64 = 0.1;

/// The novelty score at the true domain changes of every run, and the paper's three claims per
/// seed (FT forgets, Prop. undoes it, Prop.'s TDP is not worse), appended to `md`.
fn novelty_sections(o: &Outcome, out: &Path, md: &mut String) {
    if !o.stream_levels.is_empty() {
        md.push_str(&format!("\n## The stream's domain changes\n\nThe pre-trained model's online loss on each domain of the stream (batch 1, no learning; mean ± std over up to {} evenly spaced frames) — a change is a real shift when the level moves by more than the spread:\n\n| domain | loss | change from the previous domain (in its std) |\n|---|---:|---:|\n", crate::experiment::LEVEL_FRAMES));
        let mut prev: Option<f64> = None;
        for l in &o.stream_levels {
            let jump = match prev {
                Some(p) if l.std > 0.0 => format!("{:+.4} ({:+.1} σ)", l.mean - p, (l.mean - p) / l.std),
                _ => "–".into(),
            };
            let _ = writeln!(md, "| {} | {:.4} ± {:.4} | {jump} |", l.domain, l.mean, l.std);
            prev = Some(l.mean);
        }
    }
    let _ = write!(
        md,
        "\n## Novelty D_t at the true domain changes (every run)\n\nFor each change: the mean online loss L_t of the {w} frames before and after it, the largest D_t of the online steps in the {w} frames after it, its rank among the stream's online D_t values, and whether it *fires*: D_t > 1 and in the top {p:.0} % (D_t > 1 alone holds for about a third of in-distribution frames, D_t being a squared z-score). Admission = the online frame was stored (Rep., Prop.). A replay step skips its online frame (coin mixing), so a window may hold no online step at all (probability 2^-{w} per change): such a change does not fire, and its row gives the first online step after the window.\n\n| method | seed | change at | new domain | L_t before → after | max D_t | rank | fires | \n|---|---:|---:|---|---:|---:|---:|---|\n",
        w = CHANGE_WINDOW,
        p = TOP_FRACTION * 100.0
    );
    let mut summary = format!(
        "\n| method | seed | changes fired | admission rate within {CHANGE_WINDOW} frames after a change | elsewhere | stored at the end |\n|---|---:|---:|---:|---:|---:|\n",
    );
    for c in &o.cells {
        let csv = out.join("online").join(format!("{}-s{}", c.method, c.seed)).join("online.csv");
        let log = match read_log(&csv) {
            Ok(l) => l,
            Err(e) => {
                tracing::warn!("no novelty table for {} seed {}: {e}", c.method, c.seed);
                continue;
            }
        };
        let n = crate::eval::boundaries::novelty(&log, &c.boundaries, CHANGE_WINDOW, TOP_FRACTION);
        let label = c.method.label();
        // One row per change, in stream order; a change whose window was replayed throughout
        // is shown as such, not left out.
        let mut rows: Vec<(usize, String)> = n
            .changes
            .iter()
            .map(|ch| {
                let s = &ch.spike;
                let row = format!(
                    "| {label} | {} | {} | {} | {} → {} | {:.2} | {} of {} | {} |",
                    c.seed,
                    s.position,
                    s.domain,
                    mean_or_dash(ch.loss_before),
                    mean_or_dash(ch.loss_after),
                    s.max_d_t,
                    s.rank,
                    ch.online_steps,
                    if ch.fires { "yes" } else { "no" }
                );
                (s.position, row)
            })
            .collect();
        for u in &n.unseen {
            let next = match u.next {
                Some((p, d, rank)) => format!("; the first online step, at {p}, has D_t {d:.2}, rank {rank}"),
                None => String::new(),
            };
            let row = format!(
                "| {label} | {} | {} | {} | {} → – | – | – | no: every frame of the window replayed{next} |",
                c.seed,
                u.position,
                u.domain,
                mean_or_dash(u.loss_before)
            );
            rows.push((u.position, row));
        }
        rows.sort_by_key(|r| r.0);
        for (_, row) in rows {
            let _ = writeln!(md, "{row}");
        }
        let (a, b) = n.admission_rates();
        let rate =
            |r: f64, (steps, k): (usize, usize)| if r.is_nan() { "–".to_string() } else { format!("{:.0} % ({k}/{steps})", r * 100.0) };
        let unseen = match n.unseen.len() {
            0 => String::new(),
            k => format!(" ({k} with every frame of its window replayed)"),
        };
        let _ = writeln!(
            summary,
            "| {label} | {} | {} of {}{unseen} | {} | {} | {} |",
            c.seed,
            n.fired(),
            c.boundaries.len(),
            rate(a, n.inside),
            rate(b, n.outside),
            c.stored
        );
    }
    md.push_str(&summary);
    // The claims, per seed: forgetting is NDP AbsRel above the pre-trained model's.
    let none_ndp = o.none.1.mean.abs_rel;
    let fts: Vec<&crate::experiment::Cell> = o.cells.iter().filter(|c| c.method == crate::config::Method::Ft).collect();
    if fts.is_empty() {
        return;
    }
    // FT's mean over its runs (one unless `online.weight_jitter` seeds it).
    let n_ft = fts.len() as f64;
    let ft_ndp = fts.iter().map(|c| c.ndp.mean.abs_rel).sum::<f64>() / n_ft;
    let ft_tdp = fts.iter().map(|c| c.tdp.mean.abs_rel).sum::<f64>() / n_ft;
    let (which, spread) = if fts.len() > 1 {
        let range = |f: fn(&crate::experiment::Cell) -> f64| {
            let v: Vec<f64> = fts.iter().map(|c| f(c)).collect();
            (v.iter().cloned().fold(f64::INFINITY, f64::min), v.iter().cloned().fold(f64::NEG_INFINITY, f64::max))
        };
        let (n0, n1) = range(|c| c.ndp.mean.abs_rel);
        let (t0, t1) = range(|c| c.tdp.mean.abs_rel);
        (format!("FT's mean NDP AbsRel over its {} runs", fts.len()), format!(" (its runs: NDP {n0:.4}–{n1:.4}, TDP {t0:.4}–{t1:.4})"))
    } else {
        ("FT's NDP AbsRel".to_string(), String::new())
    };
    let _ = write!(
        md,
        "\n## Forgetting and its prevention, per seed\n\n{which} is {:.3} × the pre-trained model's ({ft_ndp:.4} vs {none_ndp:.4}){spread}. For each other run: the share of FT's NDP forgetting it undoes, (FT − run) / (FT − pre-trained), and its TDP AbsRel against FT's ({ft_tdp:.4}).\n\n| method | seed | NDP AbsRel | forgetting undone | TDP AbsRel | TDP not worse than FT |\n|---|---:|---:|---:|---:|---|\n",
        ft_ndp / none_ndp,
    );
    for c in o.cells.iter().filter(|c| c.method != crate::config::Method::Ft) {
        let undone = if ft_ndp > none_ndp {
            format!("{:.0} %", 100.0 * (ft_ndp - c.ndp.mean.abs_rel) / (ft_ndp - none_ndp))
        } else {
            "– (FT does not forget)".into()
        };
        let _ = writeln!(
            md,
            "| {} | {} | {:.4} | {undone} | {:.4} | {} |",
            c.method.label(),
            c.seed,
            c.ndp.mean.abs_rel,
            c.tdp.mean.abs_rel,
            if c.tdp.mean.abs_rel <= ft_tdp { "yes" } else { "no" }
        );
    }
}

/// A window's mean online loss to 4 decimals, or "–" when no online step fell in the window
/// (under coin mixing every one of its frames can be a replay step).
fn mean_or_dash(x: f64) -> String {
    if x.is_finite() { format!("{x:.4}") } else { "–".to_string() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{EvalResult, Spread};

    #[test]
    fn a_pretrained_model_collapsed_on_one_set_is_named_for_that_set_only() {
        let r = |pred: f64| EvalResult { frames: 40, spread: Spread { pred, gt: 0.3 }, ..Default::default() };
        let md = pretrained_collapse_lines(&(r(0.0), r(0.25)));
        assert!(md.contains("a TDP frame** (within-frame std of ln depth 0.000 against the truth's 0.300)"), "{md}");
        assert!(!md.contains("NDP"), "{md}");
        assert_eq!(pretrained_collapse_lines(&(r(0.1), r(0.25))), "");
    }
}
