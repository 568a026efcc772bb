//! Command-line front end of equirl: clap definitions and glue that turns
//! arguments into library calls, the progress bars those calls report to,
//! and the report's renderers ([`report`]: tables and plots of what
//! `equirl_experiments::report` reads). No algorithm lives here.
//! The top of the workspace: may use every crate, and no crate uses it.
#![warn(missing_docs)]

use std::ffi::OsString;

use clap::{Parser, Subcommand};

pub mod cmd;
pub mod report;

/// Process exit codes, one meaning each.
pub mod exit_code {
    /// The command did what it was asked.
    pub const OK: i32 = 0;
    /// The command ran and failed (bad data, I/O, a diverged run).
    pub const FAILURE: i32 = 1;
    /// The command line itself was wrong.
    pub const USAGE: i32 = 2;
    /// Stopped by Ctrl-C or SIGTERM after a checkpoint (128 + SIGINT, as
    /// shells report it): not complete, `--resume` continues it.
    pub const INTERRUPTED: i32 = 130;
}

/// The parser of every `u64` option (seeds, updates, steps): at most
/// 2^63 − 1, the largest integer TOML holds, so a value that passes the
/// command line also passes the configuration it is written into.
pub fn toml_u64() -> clap::builder::RangedU64ValueParser<u64> {
    clap::value_parser!(u64).range(..=i64::MAX as u64)
}

/// `--device`, shared by every command that runs networks.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct DeviceArg {
    /// Where the networks run: cpu (burn's Flex, the default), wgpu[:N|:cpu],
    /// vulkan[:N|:cpu] or cuda[:N]; the GPU ones need equirl built with the
    /// cargo feature of that name. Environments always run on CPU threads.
    #[arg(id = "device", long = "device", default_value = "cpu", value_parser = device_arg)]
    pub spec: equirl_agents::device::DeviceSpec,
}

impl DeviceArg {
    /// The burn device (the spec was checked when parsed).
    pub fn device(&self) -> burn::tensor::Device {
        self.spec.device().expect("checked by device_arg")
    }
}

/// Parses `--device`, refusing a device this build lacks (the message names
/// the cargo feature to enable).
fn device_arg(text: &str) -> Result<equirl_agents::device::DeviceSpec, String> {
    let spec: equirl_agents::device::DeviceSpec = text.parse().map_err(|e| format!("{e}"))?;
    spec.device().map_err(|e| format!("{e}"))?;
    Ok(spec)
}

/// The error a command returns when it stopped on Ctrl-C / SIGTERM after
/// saving what it had; its message is already printed, the exit status is
/// [`exit_code::INTERRUPTED`].
#[derive(Debug)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted")
    }
}

impl std::error::Error for Interrupted {}

/// Equivariant offline reinforcement learning for robotic manipulation.
#[derive(Debug, Parser)]
#[command(name = "equirl", version, about, long_about = None)]
pub struct Cli {
    /// The command to run.
    #[command(subcommand)]
    pub command: Command,
}

/// The `equirl` commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Simulator: roll out policies, render observations.
    #[command(subcommand)]
    Sim(cmd::sim::SimCommand),
    /// Equivariant layers: inspect an R2Conv.
    #[command(subcommand)]
    Nn(cmd::nn::NnCommand),
    /// Print speed figures of a crate.
    #[command(subcommand)]
    Bench(cmd::bench::BenchCommand),
    /// Record datasets from the simulator (Minari-compatible directories).
    #[command(subcommand)]
    Collect(cmd::collect::CollectCommand),
    /// Inspect datasets on disk.
    #[command(subcommand)]
    Data(cmd::data::DataCommand),
    /// Networks of an algorithm: parameter counts and measured equivariance at 90° and 45°.
    Nets(cmd::nets::NetsArgs),
    /// Train an offline RL agent on a dataset (CQL, IQL or BC).
    Train(cmd::train::TrainArgs),
    /// Evaluate a checkpoint greedily; optionally write an episode as a GIF.
    Eval(cmd::eval::EvalArgs),
    /// Run a grid of trainings (tasks × datasets × variants × seeds) from a sweep spec.
    Sweep(cmd::sweep::SweepArgs),
    /// Tables (Markdown, LaTeX, CSV) and learning curves of a sweep or a folder of runs.
    Report(cmd::report::ReportArgs),
    /// Analyses of trained agents (the invariant-critic analysis).
    #[command(subcommand)]
    Analyze(cmd::analyze::AnalyzeCommand),
    /// Collect demos, train Equi-IQL and IQL, evaluate and compare: the system in minutes.
    Quickstart(cmd::quickstart::QuickstartArgs),
}

/// Parses `args` and runs the command; errors come back with their context chain.
pub fn run<I, T>(args: I) -> anyhow::Result<()>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = Cli::try_parse_from(args)?;
    match cli.command {
        Command::Sim(c) => cmd::sim::run(c),
        Command::Nn(c) => cmd::nn::run(c),
        Command::Bench(c) => cmd::bench::run(c),
        Command::Collect(c) => cmd::collect::run(c),
        Command::Data(c) => cmd::data::run(c),
        Command::Nets(a) => cmd::nets::nets(&a),
        Command::Train(a) => cmd::train::run(&a),
        Command::Eval(a) => cmd::eval::run(&a),
        Command::Sweep(a) => cmd::sweep::run(&a),
        Command::Report(a) => cmd::report::run(&a),
        Command::Analyze(c) => cmd::analyze::run(c),
        Command::Quickstart(a) => cmd::quickstart::run(&a),
    }
}

/// Entry point of the binary: runs [`run`] on the process arguments, prints
/// any error chain once and maps it to an exit code.
pub fn main_impl() -> i32 {
    match run(std::env::args_os()) {
        Ok(()) => exit_code::OK,
        Err(err) => match err.downcast_ref::<clap::Error>() {
            Some(clap_err) => {
                let _ = clap_err.print();
                if clap_err.use_stderr() {
                    exit_code::USAGE
                } else {
                    exit_code::OK
                }
            }
            None if err.downcast_ref::<Interrupted>().is_some() => exit_code::INTERRUPTED,
            None => {
                eprintln!("error: {err:#}");
                exit_code::FAILURE
            }
        },
    }
}
