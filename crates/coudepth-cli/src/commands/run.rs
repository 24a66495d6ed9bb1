//! `coudepth run EXPERIMENT.toml`: an experiment end to end (pre-train, online for each method
//! and seed, TDP/NDP evaluation, report), for each of its networks; resumable — finished cells
//! are not recomputed.

use crate::common::{RunOptions, bar};
use anyhow::Result;
use coudepth::experiment::{Event, Spec};
use indicatif::ProgressBar;
use std::path::{Path, PathBuf};

/// Arguments of `coudepth run`.
#[derive(clap::Args)]
pub struct Args {
    /// The experiment file (see experiments/).
    spec: PathBuf,
    /// Output directory (default runs/<name>).
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    opts: RunOptions,
}

/// Runs an experiment with progress bars and writes its report; returns the markdown.
pub fn run_spec(mut spec: Spec, out: &Path, device: Option<&str>, threads: usize) -> Result<String> {
    coudepth::device::set_threads(threads)?;
    if let Some(d) = device {
        spec.set.push(format!("runtime.device={d}"));
    }
    let mut pb: Option<ProgressBar> = None;
    let name = spec.name.clone();
    let outcomes = coudepth::experiment::run_networks(&spec, out, &mut |e| match e {
        Event::Pretrain(p) => {
            let b = pb.get_or_insert_with(|| bar(p.total as u64, "pretrain"));
            b.set_length(p.total as u64);
            b.set_position(p.step as u64);
            b.set_message(format!("{name} pretrain {:.3}", p.loss));
        }
        Event::CellStart(m, seed, n) => {
            if let Some(b) = pb.take() {
                b.finish_and_clear();
            }
            pb = Some(bar(n as u64, &format!("{m} s{seed}")));
        }
        Event::Online(r) => {
            if let Some(b) = &pb {
                b.set_position(r.position as u64 + 1);
            }
        }
        Event::Cached(m, seed) => tracing::info!("{m} seed {seed}: cached"),
        Event::Evaluating(what) => {
            if let Some(b) = pb.take() {
                b.finish_and_clear();
            }
            tracing::info!("evaluating {what}");
        }
    })?;
    if let Some(b) = pb.take() {
        b.finish_and_clear();
    }
    let mut mds = Vec::new();
    for (s, dir, o) in &outcomes {
        mds.push(coudepth::report::experiment::write(o, &s.config()?, dir)?);
    }
    if outcomes.len() == 1 {
        return Ok(mds.remove(0));
    }
    let named: Vec<(String, &coudepth::experiment::Outcome)> =
        outcomes.iter().map(|(s, _, o)| (s.networks[0].name().to_string(), o)).collect();
    Ok(coudepth::report::experiment::write_comparison(&name, &named, out)?)
}

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    let mut spec = Spec::load(&a.spec)?;
    spec.set.extend(a.opts.overrides.iter().cloned());
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(&spec.name));
    let md = run_spec(spec, &out, a.opts.device.as_deref(), a.opts.threads)?;
    println!("{md}");
    println!("report: {}", out.join("report.md").display());
    Ok(())
}
