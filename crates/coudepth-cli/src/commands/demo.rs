//! `coudepth demo`: the README's main job on the embedded synthetic world — a look at every
//! domain, then the stereo and the SfM experiment (pre-train once, cached; online with FT,
//! COMODA and Prop.; TDP/NDP tables, plots, qualitative strips).

use crate::common::{RunOptions, mkdir};
use anyhow::Result;
use coudepth::data::io;
use coudepth::data::synthetic::{Domain, Look, SceneKind, Sequence};
use coudepth::experiment::Spec;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `coudepth demo`.
#[derive(clap::Args)]
pub struct Args {
    /// Output directory.
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Online seeds of every method: each run's start (the demo's `online.weight_jitter`) and,
    /// for COMODA and Prop., its replay draws.
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Run one half only: stereo or sfm (default: both).
    #[arg(long, value_enum)]
    only: Option<coudepth::Mode>,
    /// Pre-train both networks here instead of starting from the weights shipped in
    /// `weights/demo-stereo/` and `weights/demo-sfm/` (which this produced; on 2 CPU cores
    /// 15–28 min more for stereo, 871 s and 1678 s measured on two days, and about 25 min for
    /// SfM).
    #[arg(long)]
    from_scratch: bool,
    #[command(flatten)]
    opts: RunOptions,
}

const STEREO: &str = include_str!("../../../../experiments/demo_stereo.toml");
const SFM: &str = include_str!("../../../../experiments/demo_sfm.toml");

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    let t0 = Instant::now();
    mkdir(&a.out)?;
    // 1. The world: one frame and its depth per scene family, and the looks on one scene.
    let mut tiles = Vec::new();
    for k in SceneKind::ALL {
        let v = Sequence::new(Domain { kind: k, look: Look::Clear }, 7, 20).render(10, 0, 256, 160);
        tiles.push(v.rgb);
        tiles.push(io::colorize_depth_auto(&v.depth));
    }
    io::save_rgb(&io::contact_sheet(&tiles, 4), &a.out.join("world.png"))?;
    let looks: Vec<_> =
        Look::ALL.iter().map(|&l| Sequence::new(Domain { kind: SceneKind::City, look: l }, 7, 20).render(10, 0, 256, 160).rgb).collect();
    io::save_rgb(&io::contact_sheet(&looks, 3), &a.out.join("looks.png"))?;
    println!(
        "synthetic world: {} (scene families: image | depth), {} (looks)",
        a.out.join("world.png").display(),
        a.out.join("looks.png").display()
    );
    // 2. The experiments.
    let mut report = String::from(
        "# coudepth demo\n\nSynthetic world: `world.png` (scene families, image and depth), `looks.png` (appearance variants).\n\n",
    );
    for (mode, text) in [(coudepth::Mode::Stereo, STEREO), (coudepth::Mode::Sfm, SFM)] {
        if a.only.is_some_and(|m| m != mode) {
            continue;
        }
        let name = mode.name();
        let mut spec: Spec = toml::from_str(text)?;
        spec.seeds = (0..a.seeds.max(1)).collect();
        spec.set.extend(a.opts.overrides.iter().cloned());
        let out = a.out.join(name);
        let origin = shipped_start(mode, &spec, &out, a.from_scratch)?;
        let md = super::run::run_spec(spec, &out, a.opts.device.as_deref(), a.opts.threads)?;
        println!("{md}");
        report.push_str(&origin);
        report.push_str(&md);
        report.push_str(&format!("\nFigures of this experiment are in `{name}/`.\n\n"));
    }
    let _ = write_time(&mut report, t0.elapsed().as_secs_f64());
    std::fs::write(a.out.join("report.md"), &report)?;
    println!("report: {} (wall time {:.0} s)", a.out.join("report.md").display(), t0.elapsed().as_secs_f64());
    Ok(())
}

/// Where a half's pre-trained network comes from: the weights shipped for it, installed into
/// `out/pretrain/` unless `from_scratch`, a `--set` changes what pre-training would do, or the
/// folder already holds a pre-training. Returns the report's line saying which.
fn shipped_start(mode: coudepth::Mode, spec: &Spec, out: &std::path::Path, from_scratch: bool) -> Result<String> {
    use coudepth::train::shipped::{DEMO_SFM, DEMO_STEREO};
    let (shipped, what, minutes) = match mode {
        coudepth::Mode::Stereo => (DEMO_STEREO, "Stereo", "15–28 min"),
        coudepth::Mode::Sfm => (DEMO_SFM, "SfM", "about 25 min"),
    };
    let name = mode.name();
    let pre = out.join("pretrain");
    let installed = pre.join("SHIPPED.md").exists();
    let from_shipped =
        format!("{what} pre-training: the weights shipped in `weights/{}/` (see `{name}/pretrain/SHIPPED.md`).\n\n", shipped.name);
    if from_scratch && installed {
        anyhow::bail!("{} holds the shipped weights; give --from-scratch another --out", pre.display());
    }
    if coudepth::train::checkpoint::exists(&pre.join("checkpoint"), "state.json") {
        return Ok(if installed { from_shipped } else { format!("{what} pre-training: trained in this folder.\n\n") });
    }
    if from_scratch {
        return Ok(format!("{what} pre-training: from scratch (`--from-scratch`).\n\n"));
    }
    let cfg = spec.config()?;
    let differ = shipped.differences(&cfg)?;
    if !differ.is_empty() {
        println!(
            "{name}: {} differ from the shipped weights' pre-training; pre-training from scratch ({minutes} on 2 CPU cores)",
            differ.join(", ")
        );
        return Ok(format!("{what} pre-training: from scratch ({} differ from the shipped weights').\n\n", differ.join(", ")));
    }
    mkdir(&pre)?;
    shipped.install(&cfg, &pre)?;
    println!("{name}: starting from the weights shipped in weights/{} (`--from-scratch` re-trains them)", shipped.name);
    Ok(from_shipped)
}

fn write_time(s: &mut String, secs: f64) -> std::fmt::Result {
    use std::fmt::Write;
    writeln!(s, "Wall time {secs:.0} s.")
}
