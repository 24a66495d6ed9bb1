//! Pieces shared by the commands: config resolution and progress bars.

use anyhow::{Context, Result};
use coudepth::Config;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// The named starting configurations.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// 96×64, narrow networks: tests and the demo.
    Tiny,
    /// The paper's setting: 256×320, ResNet18 + monodepth2 decoder.
    Paper,
}

impl Preset {
    /// The name [`Config::preset`] knows it by.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Paper => "paper",
        }
    }
}

/// Config options every learning command takes.
#[derive(clap::Args, Clone, Debug)]
pub struct ConfigArgs {
    /// Preset to start from: `tiny` (tests, demo) or `paper` (256×320, ResNet18).
    #[arg(long, value_enum, default_value_t = Preset::Tiny)]
    pub preset: Preset,
    /// A TOML config file (overrides the preset).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override any config key, e.g. `--set pretrain.lr=1e-4` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Device: cpu, cuda or cuda:N (overrides runtime.device).
    #[arg(long)]
    pub device: Option<String>,
    /// libtorch CPU threads, 0 = all cores (overrides runtime.threads).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Master seed (overrides `seed`).
    #[arg(long)]
    pub seed: Option<u64>,
}

impl ConfigArgs {
    /// The resolved config: preset or file, then `--set` overrides, then the flags.
    pub fn resolve(&self) -> Result<Config> {
        let mut c = match &self.config {
            Some(p) => Config::load(p)?,
            None => Config::preset(self.preset.name())?,
        };
        if let Some(s) = self.seed {
            c.seed = s;
        }
        self.apply(c)
    }

    /// `--set` overrides, `--device` and `--threads` on top of `c`; validates and sets libtorch's
    /// thread count.
    pub fn apply(&self, mut c: Config) -> Result<Config> {
        for s in &self.overrides {
            c.set(s)?;
        }
        if let Some(d) = &self.device {
            c.runtime.device = d.clone();
        }
        if let Some(t) = self.threads {
            c.runtime.threads = t;
        }
        c.validate()?;
        coudepth::device::set_threads(c.runtime.threads)?;
        Ok(c)
    }
}

/// The config of a run folder (`FROM/config.toml`) with the command line's overrides, or the
/// `--config`/preset resolution when a config file is given explicitly.
pub fn config_of_run(from: &std::path::Path, a: &ConfigArgs) -> Result<Config> {
    if a.config.is_some() {
        return a.resolve();
    }
    let c = coudepth::train::RunDir::new(from).config().with_context(|| format!("reading {}/config.toml", from.display()))?;
    a.apply(c)
}

/// `--mode` of a command that starts from a run must be the run's own mode (its networks were
/// built for it): a clear error naming both, instead of a missing-tensor message from loading.
pub fn check_mode(from: &std::path::Path, cfg: &Config, mode: Option<coudepth::Mode>) -> Result<()> {
    let Some(m) = mode else { return Ok(()) };
    let have = cfg.mode;
    if m != have {
        anyhow::bail!("--mode {m}, but {} is a {have} run (its networks are {have} networks)", from.display());
    }
    Ok(())
}

/// A progress bar with a uniform style (hidden when stderr is not a terminal).
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta} {per_sec}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// Creates a directory (and parents), naming it on failure.
pub fn mkdir(p: &std::path::Path) -> Result<()> {
    std::fs::create_dir_all(p).with_context(|| format!("creating {}", p.display()))
}

/// Options shared by the commands that run experiment files (`run`, `demo`).
#[derive(clap::Args, Clone, Debug)]
pub struct RunOptions {
    /// Extra config overrides `key=value` (repeatable), after the experiment's own.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Device: cpu, cuda or cuda:N.
    #[arg(long)]
    pub device: Option<String>,
    /// libtorch CPU threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// Points `cfg` at a real dataset on disk: `kitti` (KITTI raw; the Eigen split file defaults to
/// `ROOT/eigen_test_files.txt` or `ROOT/splits/eigen/test_files.txt` when present), `vkitti`
/// (Virtual KITTI 2) or `nyu` (rectified NYU v2). Returns the group it plays.
pub fn use_real_dataset(cfg: &mut Config, dataset: RealDataset, root: &std::path::Path) -> coudepth::config::Group {
    use coudepth::config::Group;
    let r = Some(root.to_path_buf());
    let g = match dataset {
        RealDataset::Kitti => {
            cfg.data.kitti_root = r;
            if cfg.data.kitti_eigen_list.is_none() {
                cfg.data.kitti_eigen_list =
                    [root.join("eigen_test_files.txt"), root.join("splits/eigen/test_files.txt")].into_iter().find(|c| c.exists());
            }
            Group::Outdoor
        }
        RealDataset::Vkitti => {
            cfg.data.vkitti_root = r;
            Group::Weather
        }
        RealDataset::Nyu => {
            cfg.data.nyu_root = r;
            Group::Indoor
        }
    };
    cfg.data.dataset = coudepth::config::Dataset::Real;
    g
}

/// A real dataset read from its standard layout under `--root`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RealDataset {
    /// KITTI raw (the `outdoor` group).
    Kitti,
    /// Virtual KITTI 2 (the `weather` group).
    Vkitti,
    /// Rectified NYU v2 (the `indoor` group).
    Nyu,
}
