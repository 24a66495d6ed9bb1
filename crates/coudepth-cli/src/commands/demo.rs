//! `coudepth demo`: the README's main job on the embedded synthetic world: a look at every
//! domain, then stereo pre-training (cached) and evaluation against baselines.

use crate::common::{ConfigArgs, bar, mkdir};
use anyhow::Result;
use coudepth::data::io;
use coudepth::data::splits::Group;
use coudepth::data::synthetic::{Domain, Look, SceneKind, Sequence};
use coudepth::train::pretrain::pretrain_stereo;
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `coudepth demo`.
#[derive(clap::Args)]
pub struct Args {
    /// Output directory.
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    #[command(flatten)]
    cfg: ConfigArgs,
}

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    let t0 = Instant::now();
    mkdir(&a.out)?;
    // 1. The world: one frame and its depth per scene family, and the looks on one scene.
    let mut tiles = Vec::new();
    for k in SceneKind::ALL {
        let s = Sequence::new(
            Domain {
                kind: k,
                look: Look::Clear,
            },
            7,
            20,
        );
        let v = s.render(10, 0, 256, 160);
        tiles.push(v.rgb);
        tiles.push(io::colorize_depth_auto(&v.depth));
    }
    let world = a.out.join("world.png");
    io::save_rgb(&io::contact_sheet(&tiles, 4), &world)?;
    let mut looks = Vec::new();
    for l in Look::ALL {
        looks.push(
            Sequence::new(
                Domain {
                    kind: SceneKind::City,
                    look: l,
                },
                7,
                20,
            )
            .render(10, 0, 256, 160)
            .rgb,
        );
    }
    io::save_rgb(&io::contact_sheet(&looks, 3), &a.out.join("looks.png"))?;
    println!(
        "synthetic world: {} (scene families), {} (looks)",
        world.display(),
        a.out.join("looks.png").display()
    );

    // 2. Stereo: pre-train on outdoor + weather groups, evaluate on both test sets.
    let mut cfg = a.cfg.resolve()?;
    let user_set_group = a
        .cfg
        .overrides
        .iter()
        .any(|s| s.starts_with("data.other_group"));
    if !user_set_group {
        cfg.data.other_group = "weather".into();
    }
    cfg.mode = coudepth::Mode::Stereo;
    let run = a.out.join("stereo");
    let pb = bar(1, "pretrain");
    let (learner, state) = pretrain_stereo(&cfg, &run, None, &mut |p| {
        pb.set_length(p.total as u64);
        pb.set_position(p.step as u64);
        pb.set_message(format!("e{} {:.3}", p.epoch, p.loss));
    })?;
    pb.finish_and_clear();
    println!(
        "stereo pre-training: {} steps (cached in {})",
        state.step,
        run.display()
    );
    let groups = [
        Group::parse(&cfg.data.online_group)?,
        Group::parse(&cfg.data.other_group)?,
    ];
    let md = super::eval::evaluate_into(&cfg, &learner, &groups, true, &run.join("eval"))?;
    println!("{md}");
    let report = format!(
        "# coudepth demo\n\nSynthetic world: `world.png`, `looks.png`.\n\n{md}\nQualitative (image, GT, prediction): `stereo/eval/qualitative.png`.\n\nWall time {:.0} s.\n",
        t0.elapsed().as_secs_f64()
    );
    std::fs::write(a.out.join("report.md"), report)?;
    println!(
        "report: {} (wall time {:.0} s)",
        a.out.join("report.md").display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
