//! `equirl bench …`: print speed figures measured by the library crates' `bench` modules.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use equirl_sim::{EnvConfig, ObsView, SimError};

/// Benchmarks, one per crate.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Simulator env steps/s with the expert policy, rendering included.
    Sim(SimBenchArgs),
    /// Equivariant encoders: forward/backward time and GFLOP/s, paper-actor build time.
    Nn(super::nn::NnBenchArgs),
    /// Data path: sampling, SO(2) augmentation, C8 expansion, dataset write/read.
    Data(super::data::DataBenchArgs),
    /// Agents: wall and CPU seconds, updates/s and GFLOP/s of CQL, IQL and BC updates.
    Agents(super::nets::AgentsBenchArgs),
}

/// Arguments of `bench sim`.
#[derive(Debug, Args)]
pub struct SimBenchArgs {
    /// Expert episodes per task and configuration.
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    /// Observation sizes to measure.
    #[arg(long, value_delimiter = ',', default_value = "64,128")]
    pub sizes: Vec<usize>,
    /// Threads of the "all threads" run (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Finger model: dynamic or kinematic.
    #[arg(long, default_value = "dynamic")]
    pub finger_model: String,
    /// Camera rendered every step: top-down (depth heightmap) or side (RGB-D).
    #[arg(long, default_value = "top-down", value_parser = |s: &str| s.parse::<ObsView>().map_err(|e: SimError| e.to_string()))]
    pub view: ObsView,
}

/// Runs a bench subcommand.
pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Sim(args) => {
            let threads = equirl_sim::limits::resolve_threads(args.threads).context("--threads")?;
            let finger_model = args.finger_model.parse().context("--finger-model")?;
            let base = EnvConfig {
                finger_model,
                view: args.view,
                ..EnvConfig::default()
            };
            println!(
                "{:<16} {:>8} {:>5} {:>8} {:>8} {:>10} {:>14}",
                "task", "view", "px", "threads", "steps", "steps/s", "steps/s/thread"
            );
            equirl_sim::bench::bench_sim(&base, &args.sizes, args.episodes, threads, |r| {
                println!(
                    "{:<16} {:>8} {:>5} {:>8} {:>8} {:>10.0} {:>14.0}",
                    r.task.name(),
                    r.view.name(),
                    r.obs_size,
                    r.threads,
                    r.steps,
                    r.steps_per_sec(),
                    r.steps_per_sec_per_thread()
                );
            })
            .context("benchmarking the simulator")?;
            Ok(())
        }
        BenchCommand::Nn(args) => super::nn::bench(&args),
        BenchCommand::Data(args) => super::data::bench(&args),
        BenchCommand::Agents(args) => super::nets::bench_agents(&args),
    }
}
