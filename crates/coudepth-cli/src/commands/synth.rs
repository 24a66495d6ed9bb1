//! `coudepth synth`: list the synthetic domains or render a sequence to disk.

use crate::common::{bar, mkdir};
use anyhow::{Result, bail};
use coudepth::data::folder::{FolderWriter, SequenceMeta};
use coudepth::data::io;
use coudepth::data::synthetic::{Domain, Sequence, all_domain_names};
use std::path::PathBuf;

/// Arguments of `coudepth synth`.
#[derive(clap::Args)]
pub struct Args {
    /// Print the domain names, one per line, and exit.
    #[arg(long)]
    list: bool,
    /// Domain to render (`kind` or `kind-look`, see --list).
    #[arg(long)]
    domain: Option<String>,
    /// Number of frames.
    #[arg(long, default_value_t = 100)]
    frames: usize,
    /// Output directory (layout documented in `coudepth::data::folder`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Scene seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image width, pixels.
    #[arg(long, default_value_t = 320)]
    width: u32,
    /// Image height, pixels.
    #[arg(long, default_value_t = 256)]
    height: u32,
}

/// Runs the command.
pub fn run(a: Args) -> Result<()> {
    if a.list {
        for n in all_domain_names() {
            println!("{n}");
        }
        return Ok(());
    }
    let (Some(name), Some(out)) = (a.domain.as_deref(), a.out.as_ref()) else {
        bail!("give --list, or --domain NAME --out DIR (see coudepth synth --help)");
    };
    if a.frames < 1 || a.width == 0 || a.height == 0 {
        bail!("--frames, --width and --height must be positive");
    }
    let domain = Domain::parse(name)?;
    mkdir(out)?;
    let seq = Sequence::new(domain, a.seed, a.frames);
    let meta = SequenceMeta::of_synthetic(&seq, a.width, a.height);
    let mut w = FolderWriter::create(out, meta)?;
    let pb = bar(a.frames as u64, "render");
    let mut sheet = Vec::new();
    let every = (a.frames / 6).max(1);
    for i in 0..a.frames {
        let s = seq.stereo(i, a.width, a.height);
        w.write(i, &s, seq.world_from_left(i))?;
        if i % every == 0 && sheet.len() < 12 {
            sheet.push(s.left.clone());
            if let Some(d) = &s.depth_left {
                sheet.push(io::colorize_depth_auto(d));
            }
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    w.finish()?;
    let cs = out.join("contact_sheet.png");
    io::save_rgb(&io::contact_sheet(&sheet, 2), &cs)?;
    println!("wrote {} frames of {} to {} (contact sheet: {})", a.frames, domain.name(), out.display(), cs.display());
    Ok(())
}
