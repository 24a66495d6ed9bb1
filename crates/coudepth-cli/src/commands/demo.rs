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
    /// Online seeds for COMODA and Prop. (FT runs once: it has no randomness online).
    #[arg(long, default_value_t = 3)]
    seeds: u64,
    /// Run one half only: stereo or sfm (default: both).
    #[arg(long, value_enum)]
    only: Option<coudepth::Mode>,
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
        let md = super::run::run_spec(spec, &out, a.opts.device.as_deref(), a.opts.threads)?;
        println!("{md}");
        report.push_str(&md);
        report.push_str(&format!("\nFigures of this experiment are in `{name}/`.\n\n"));
    }
    let _ = write_time(&mut report, t0.elapsed().as_secs_f64());
    std::fs::write(a.out.join("report.md"), &report)?;
    println!("report: {} (wall time {:.0} s)", a.out.join("report.md").display(), t0.elapsed().as_secs_f64());
    Ok(())
}

fn write_time(s: &mut String, secs: f64) -> std::fmt::Result {
    use std::fmt::Write;
    writeln!(s, "Wall time {secs:.0} s.")
}
