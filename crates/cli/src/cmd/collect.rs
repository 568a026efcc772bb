//! `equirl collect …`: record datasets from the simulator into Minari-compatible directories.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{ArgGroup, Args, Subcommand};
use equirl_data::collect::{CollectConfig, Limit, collect_expert};
use equirl_data::minari::write_dataset;

use super::sim::EnvArgs;

/// Dataset collection commands.
#[derive(Debug, Subcommand)]
pub enum CollectCommand {
    /// Record the task's scripted expert in parallel environments.
    Expert(ExpertArgs),
}

/// Arguments of `collect expert`.
#[derive(Debug, Args)]
#[command(group(ArgGroup::new("limit").required(true).args(["episodes", "transitions"])))]
pub struct ExpertArgs {
    #[command(flatten)]
    pub env: EnvArgs,
    /// Number of episodes to record (episode i is reset with seed + i).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Record exactly this many transitions instead; the last episode is cut
    /// at the budget and marked truncated.
    #[arg(long)]
    pub transitions: Option<usize>,
    /// Base seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Dataset directory to create (Minari layout: PATH/data/…).
    #[arg(long)]
    pub out: PathBuf,
    /// Parallel environments, one per thread (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Minari dataset id (default: equirl/<task>-expert-v0).
    #[arg(long)]
    pub dataset_id: Option<String>,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub force: bool,
}

/// Runs a collect subcommand.
pub fn run(cmd: CollectCommand) -> Result<()> {
    match cmd {
        CollectCommand::Expert(args) => expert(&args),
    }
}

fn expert(args: &ExpertArgs) -> Result<()> {
    let env = args.env.config()?;
    let limit = match (args.episodes, args.transitions) {
        (Some(0), _) => bail!("--episodes 0: expected at least 1 episode"),
        (_, Some(0)) => bail!("--transitions 0: expected at least 1 transition"),
        (Some(n), None) => Limit::Episodes(n),
        (None, Some(m)) => Limit::Transitions(m),
        _ => bail!("give exactly one of --episodes and --transitions"),
    };
    // Refuse early, before spending time collecting.
    if args.out.exists() && !args.force {
        bail!(
            "{} already exists; refusing to overwrite it (use --force to replace it)",
            args.out.display()
        );
    }
    let threads = if args.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        args.threads
    };
    let (total, unit) = match limit {
        Limit::Episodes(n) => (n, "episodes"),
        Limit::Transitions(m) => (m, "transitions"),
    };
    let description = format!(
        "{} expert {unit} of {} at {} px, seed {}, recorded by equirl",
        total, env.task, env.obs_size, args.seed
    );
    let config = CollectConfig {
        env,
        limit,
        seed: args.seed,
        threads,
        dataset_id: args.dataset_id.clone(),
        description,
    };
    let bar = indicatif::ProgressBar::new(total as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(&format!(
        "{{bar:40}} {{pos}}/{{len}} {unit} [{{elapsed_precise}} < {{eta_precise}}]"
    )) {
        bar.set_style(style);
    }
    let start = std::time::Instant::now();
    let dataset = collect_expert(&config, |done, _| bar.set_position(done as u64))
        .context("collecting expert episodes")?;
    bar.finish_and_clear();
    let seconds = start.elapsed().as_secs_f64();
    write_dataset(&args.out, &dataset, args.force)
        .with_context(|| format!("writing the dataset to {}", args.out.display()))?;
    println!("{}", dataset.summary());
    println!(
        "wrote {} in {seconds:.1} s ({:.0} env steps/s)",
        args.out.display(),
        dataset.total_steps() as f64 / seconds
    );
    Ok(())
}
