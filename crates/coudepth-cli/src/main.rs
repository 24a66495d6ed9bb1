//! `coudepth`: the command line of the coudepth library. It only parses arguments and wires
//! library calls together; the method lives in the `coudepth` crate.

mod commands;
mod common;

use clap::{Parser, Subcommand};

/// Continual, online, self-supervised depth estimation (stereo and structure-from-motion).
#[derive(Parser)]
#[command(name = "coudepth", version, about, long_about = None)]
struct Cli {
    /// Log level; RUST_LOG (a full tracing filter) overrides it.
    #[arg(long, global = true, value_enum, default_value_t = LogLevel::Info)]
    log: LogLevel,
    #[command(subcommand)]
    command: Command,
}

/// The log levels `--log` takes (anything else is an error, not a silent target filter).
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum LogLevel {
    Error,
    Warn,
    Info,
    Debug,
    Trace,
}

impl LogLevel {
    fn filter(self) -> &'static str {
        match self {
            LogLevel::Error => "error",
            LogLevel::Warn => "warn",
            LogLevel::Info => "info",
            LogLevel::Debug => "debug",
            LogLevel::Trace => "trace",
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// The main job on the embedded synthetic world: stereo and SfM pre-training, online learning
    /// with FT / COMODA / Prop., TDP/NDP tables, plots and a report directory.
    Demo(commands::demo::Args),
    /// Render synthetic-world sequences to disk, or list the domains.
    Synth(commands::synth::Args),
    /// Self-supervised pre-training on the pre-training split.
    Pretrain(commands::pretrain::Args),
    /// Continual online learning over the ordered stream (FT, COMODA, Reg., Rep., Prop.).
    Online(commands::online::Args),
    /// Evaluate a checkpoint on the test split (AbsRel, SqRel, RMSE, RMSE-log, δ thresholds).
    Eval(commands::eval::Args),
    /// Run an experiment file end to end (pre-train, online per method and seed, TDP/NDP, report).
    Run(commands::run::Args),
    /// Print a run directory's metrics as tables.
    Report(commands::report::Args),
    /// Learn while deployed: depth for every frame of a folder, synthetic sequence or raw stdin
    /// stream, online learning under a real-time policy, persistent state (--state).
    Stream(commands::stream::Args),
    /// Benchmarks: renderer, training step, inference, FT vs Prop. online step, peak RSS.
    Bench(commands::bench::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(cli.log.filter()));
    tracing_subscriber::fmt().with_env_filter(filter).with_target(false).with_writer(std::io::stderr).init();
    let result = match cli.command {
        Command::Demo(a) => commands::demo::run(a),
        Command::Synth(a) => commands::synth::run(a),
        Command::Pretrain(a) => commands::pretrain::run(a),
        Command::Online(a) => commands::online::run(a),
        Command::Eval(a) => commands::eval::run(a),
        Command::Run(a) => commands::run::run(a),
        Command::Report(a) => commands::report::run(a),
        Command::Stream(a) => commands::stream::run(a),
        Command::Bench(a) => commands::bench::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
