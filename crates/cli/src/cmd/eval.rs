//! `equirl eval`: greedy evaluation of a checkpoint, optionally with a GIF of one episode.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use equirl_agents::eval::{EvalSettings, evaluate, record_episode, sim_env_config};
use equirl_agents::load_checkpoint;
use equirl_experiments::gif::{default_scale, write_gif};
use equirl_sim::TaskKind;

/// Arguments of `eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// A checkpoint folder (…/checkpoints/step-N), a checkpoints folder or a run
    /// directory (its latest checkpoint), or a run's `best` folder.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Task to evaluate on (default: the trained task; another one is allowed).
    #[arg(long)]
    pub task: Option<String>,
    /// Episodes (default: the run's eval.episodes).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Episode i resets with seed-base + i (default: the run's eval.seed_base).
    #[arg(long, value_parser = crate::toml_u64())]
    pub seed_base: Option<u64>,
    /// Parallel environments (default: the run's eval.envs).
    #[arg(long)]
    pub envs: Option<usize>,
    /// Worker threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Write one episode's depth observations as an animated GIF here.
    #[arg(long)]
    pub gif: Option<PathBuf>,
    /// Which episode goes into the GIF (its seed is seed-base + K).
    #[arg(long, default_value_t = 0, requires = "gif")]
    pub gif_episode: usize,
    /// GIF upscaling factor (default: about 256 px wide).
    #[arg(long, requires = "gif")]
    pub gif_scale: Option<usize>,
    /// Print the result as JSON (per-episode returns, lengths, successes).
    #[arg(long)]
    pub json: bool,
    /// Where the networks run.
    #[command(flatten)]
    pub device: crate::DeviceArg,
}

/// The checkpoint folder `path` designates (see
/// [`equirl_agents::checkpoint::find_checkpoint`]).
pub(crate) fn checkpoint_dir(path: &Path) -> Result<PathBuf> {
    Ok(equirl_agents::checkpoint::find_checkpoint(path)?)
}

/// Runs `equirl eval`.
pub fn run(args: &EvalArgs) -> Result<()> {
    let dir = checkpoint_dir(&args.checkpoint)?;
    let device = args.device.device();
    let loaded = load_checkpoint(&dir, &device)
        .with_context(|| format!("loading the checkpoint {}", dir.display()))?;
    let mut config = loaded.config.clone();
    if let Some(task) = &args.task {
        let task: TaskKind = task.parse().context("--task")?;
        if task != config.env.task {
            eprintln!(
                "warning: the policy was trained on {:?} and is evaluated on {task:?}",
                config.env.task
            );
        }
        config.env.task = task;
    }
    let threads = equirl_sim::limits::resolve_threads(args.threads).context("--threads")?;
    let mut settings = EvalSettings::from_config(&config, threads);
    if let Some(n) = args.episodes {
        settings.episodes = n;
    }
    if let Some(s) = args.seed_base {
        settings.seed_base = s;
    }
    if let Some(e) = args.envs {
        settings.envs = e;
    }
    let env = sim_env_config(&config.env);
    env.validate().context("the evaluation environment")?;
    let policy = loaded.agent.policy();
    let bar = indicatif::ProgressBar::new(settings.episodes as u64);
    if let Ok(style) =
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes [{elapsed_precise}]")
    {
        bar.set_style(style);
    }
    let start = std::time::Instant::now();
    let result = evaluate(&policy, &env, &settings, |done, _| {
        bar.set_position(done as u64)
    })
    .context("evaluating")?;
    bar.finish_and_clear();
    let seconds = start.elapsed().as_secs_f64();
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "checkpoint": dir,
                "step": loaded.agent.step(),
                "algo": config.algo.name(),
                "task": env.task.to_string(),
                "settings": settings,
                "result": result,
            }))
            .context("serialising the result")?
        );
    } else {
        println!(
            "{} (update {}) on {}: mean discounted return {:.4}, success {:.1}% ({} of {}), \
             mean length {:.1} steps, {:.1} s",
            dir.display(),
            loaded.agent.step(),
            env.task,
            result.mean_return,
            100.0 * result.success_rate,
            result.successes.iter().filter(|&&s| s).count(),
            settings.episodes,
            result.mean_length,
            seconds
        );
    }
    if let Some(path) = &args.gif {
        let k = args.gif_episode;
        let seed = settings.seed_base.wrapping_add(k as u64);
        let episode = record_episode(&policy, &env, seed).context("recording the GIF episode")?;
        let scale = args
            .gif_scale
            .unwrap_or_else(|| default_scale(env.obs_size));
        write_gif(path, &episode.observations, scale)
            .with_context(|| format!("writing {}", path.display()))?;
        let ret = episode.discounted_return(settings.gamma);
        eprintln!(
            "wrote {} ({} frames, episode {k}, seed {seed}: {}, return {ret:.4})",
            path.display(),
            episode.observations.len(),
            if episode.terminated {
                "success"
            } else {
                "no success"
            },
        );
        if let Some(&scored) = result.returns.get(k)
            && scored != ret
        {
            eprintln!(
                "warning: the evaluation scored episode {k} {scored:.6}, its replay {ret:.6}"
            );
        }
    }
    Ok(())
}
