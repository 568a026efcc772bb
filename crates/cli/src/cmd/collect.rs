//! `equirl collect …`: record datasets from the simulator into Minari-compatible directories.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{ArgGroup, Args, Subcommand, ValueEnum};
use equirl_agents::run::RunError;
use equirl_agents::train::StartMode;
use equirl_agents::train::online::{
    OnlinePhase, OnlinePlan, OnlineProgress, OnlineSpec, OnlineStatus, branch_run, train_online,
};
use equirl_data::collect::{AUTHORS_ENVS, CollectConfig, Limit, Protocol, collect_expert};
use equirl_data::lock::{FileLock, lock_dataset_output};
use equirl_data::minari::write_dataset;
use equirl_experiments::suboptimal::{Level, RecordSpec, record_suboptimal};
use equirl_sim::ObsView;

use super::sim::EnvArgs;
use equirl_experiments::stop::stop_flag;

/// Dataset collection commands.
#[derive(Debug, Subcommand)]
pub enum CollectCommand {
    /// Record the task's scripted expert in parallel environments.
    Expert(ExpertArgs),
    /// Train SACfD online until its greedy evaluation return exceeds a threshold,
    /// then record episodes or transitions with that policy (SPEC §5).
    Suboptimal(SuboptimalArgs),
}

/// Arguments of `collect expert`.
#[derive(Debug, Args)]
pub struct ExpertArgs {
    /// The simulator options.
    #[command(flatten)]
    pub env: EnvArgs,
    /// Camera of the recorded observations: top-down (the gripper-centred depth
    /// heightmap: depth, holding) or side (the fixed RGB-D camera: R, G, B, depth,
    /// holding). The expert's actions do not depend on it.
    #[arg(long, default_value = "top-down", value_parser = parse_view)]
    pub view: ObsView,
    /// How much to record.
    #[command(flatten)]
    pub limit: LimitArgs,
    /// Which steps of the --episodes N to keep (recorded in the dataset's metadata).
    #[arg(long, value_enum, default_value_t = ProtocolArg::WholeEpisodes)]
    pub protocol: ProtocolArg,
    /// Base seed.
    #[arg(long, value_parser = crate::toml_u64(), default_value_t = 0)]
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

/// Parses a view name (`top-down`, `side`).
fn parse_view(s: &str) -> Result<ObsView, String> {
    s.parse().map_err(|e: equirl_sim::SimError| e.to_string())
}

/// `--protocol` of `collect expert` (SPEC §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ProtocolArg {
    /// Exactly N whole episodes, seeds seed..seed+N-1.
    WholeEpisodes,
    /// The paper authors' collect script: 5 environments step in lock step with
    /// auto-reset, every transition is kept, and collection stops at the first
    /// step at which N episodes have finished in total; the episodes still
    /// running are kept up to that step, marked truncated (1 demo ≈ 5 episodes'
    /// worth of transitions). Only with --episodes.
    Authors,
}

impl From<ProtocolArg> for Protocol {
    fn from(p: ProtocolArg) -> Self {
        match p {
            ProtocolArg::WholeEpisodes => Protocol::WholeEpisodes,
            ProtocolArg::Authors => Protocol::Authors,
        }
    }
}

/// Arguments of `collect suboptimal`.
///
/// One trained policy can record several datasets: run again with the same
/// `--run-dir` and `--resume` (and another `--out`, `--episodes` or
/// `--transitions`, `--seed`); a run that already reached its threshold is
/// not trained further, its `reached/` checkpoint records at once.
#[derive(Debug, Args)]
#[command(group(ArgGroup::new("target").required(true).args(["threshold", "level"])))]
pub struct SuboptimalArgs {
    /// Task: drawer_opening, block_in_bowl or block_stacking (override of `env.task`).
    #[arg(long)]
    pub task: String,
    /// Stop training once the mean discounted evaluation return exceeds this.
    #[arg(long, allow_negative_numbers = true)]
    pub threshold: Option<f64>,
    /// A named threshold: near-random (0.2) or medium (0.4).
    #[arg(long)]
    pub level: Option<String>,
    /// How much to record.
    #[command(flatten)]
    pub limit: LimitArgs,
    /// Seed of the recording (episode i resets with seed + i) and, for a new
    /// run, its master seed (override of `seed`).
    #[arg(long, value_parser = crate::toml_u64(), default_value_t = 0)]
    pub seed: u64,
    /// Dataset directory to create (Minari layout).
    #[arg(long)]
    pub out: PathBuf,
    /// Preset (paper, cpu, tiny) or path to a TOML config of a new run.
    #[arg(long, default_value = "cpu")]
    pub preset: String,
    /// Online algorithm of a new run: sacfd or sac (override of `algo`).
    #[arg(long, default_value = "sacfd")]
    pub algo: String,
    /// Override a config key of a new run, e.g. `--set online.eval_every=500` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// The online run directory (default: the --out path with `-run` appended).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Continue the run in --run-dir (or only record, if it reached the threshold).
    #[arg(long, conflicts_with = "force_run")]
    pub resume: bool,
    /// Continue the run in this directory, stopped at a lower threshold (say
    /// near-random), in a copy at --run-dir up to this threshold, as a run
    /// started for it would have gone on (past the evaluation that stopped
    /// the original, even if it exceeded this threshold too: each level gets
    /// its own policy); the original stays as it was.
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["resume", "force_run"])]
    pub from_run: Option<PathBuf>,
    /// Give up after this many environment steps (override of `online.max_env_steps`;
    /// with --resume it extends the run).
    #[arg(long, value_parser = crate::toml_u64())]
    pub max_env_steps: Option<u64>,
    /// Worker threads for training, evaluation and recording (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Where the networks run.
    #[command(flatten)]
    pub device: crate::DeviceArg,
    /// Minari dataset id (default: equirl/<task>-sacfd-<level>-v0).
    #[arg(long)]
    pub dataset_id: Option<String>,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub force: bool,
    /// Replace an earlier run in --run-dir.
    #[arg(long)]
    pub force_run: bool,
    /// Print no progress bar.
    #[arg(long)]
    pub quiet: bool,
}

impl SuboptimalArgs {
    fn threshold(&self) -> Result<f64> {
        match (&self.level, self.threshold) {
            (Some(name), None) => Ok(name.parse::<Level>()?.threshold()),
            (None, Some(t)) if t.is_finite() => Ok(t),
            (None, Some(t)) => bail!("--threshold {t}: expected a finite number"),
            _ => bail!("give exactly one of --threshold and --level"),
        }
    }

    fn run_dir(&self) -> PathBuf {
        self.run_dir.clone().unwrap_or_else(|| {
            let mut name = self.out.as_os_str().to_os_string();
            name.push("-run");
            PathBuf::from(name)
        })
    }

    /// The online run request.
    fn spec(&self, threshold: f64) -> Result<OnlineSpec> {
        let run_dir = self.from_run.clone().unwrap_or_else(|| self.run_dir());
        let mut spec = if self.resume || self.from_run.is_some() {
            let mut spec = OnlineSpec::of_run_dir(&run_dir).with_context(|| {
                format!("reading how the run in {} was started", run_dir.display())
            })?;
            if self.threads != 0 {
                spec.threads = self.threads;
            }
            spec
        } else {
            let mut overrides = vec![
                format!("algo={}", self.algo),
                format!("env.task={}", self.task),
                format!("seed={}", self.seed),
            ];
            overrides.extend(self.set.iter().cloned());
            OnlineSpec {
                source: self.preset.clone(),
                overrides,
                run_dir,
                start: if self.force_run {
                    StartMode::Replace
                } else {
                    StartMode::Fresh
                },
                threads: self.threads,
                threshold: Some(threshold),
            }
        };
        if let Some(x) = self.max_env_steps {
            spec.overrides.push(format!("online.max_env_steps={x}"));
        }
        // A resumed run must have been started for this threshold (checked with the plan).
        spec.threshold = Some(threshold);
        Ok(spec)
    }
}

/// Runs a collect subcommand.
pub fn run(cmd: CollectCommand) -> Result<()> {
    match cmd {
        CollectCommand::Expert(args) => expert(&args),
        CollectCommand::Suboptimal(args) => suboptimal(&args),
    }
}

/// The recording budget of both collectors: `--episodes` or `--transitions`.
#[derive(Debug, Args)]
#[group(required = true, multiple = false)]
pub struct LimitArgs {
    /// Episodes to record (episode i is reset with seed + i).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Record exactly this many transitions instead; the last episode is cut
    /// at the budget and marked truncated.
    #[arg(long)]
    pub transitions: Option<usize>,
}

impl LimitArgs {
    fn limit(&self) -> Result<Limit> {
        Ok(match (self.episodes, self.transitions) {
            (Some(0), _) => bail!("--episodes 0: expected at least 1 episode"),
            (_, Some(0)) => bail!("--transitions 0: expected at least 1 transition"),
            (Some(n), None) => Limit::Episodes(n),
            (None, Some(m)) => Limit::Transitions(m),
            _ => bail!("give exactly one of --episodes and --transitions"),
        })
    }
}

/// Claims the dataset output for this process, early, before spending time
/// collecting: refuses one that another collection writes, or that exists
/// (without `--force`), and clears what killed collections left next to it.
fn claim_out(out: &Path, force: bool) -> Result<FileLock> {
    let (lock, removed) = lock_dataset_output(out, false)?;
    for path in removed {
        eprintln!(
            "removed {}, left by a collection that was killed",
            path.display()
        );
    }
    if out.exists() && !force {
        bail!(
            "{} already exists; refusing to overwrite it (use --force to replace it)",
            out.display()
        );
    }
    Ok(lock)
}

/// A bar counting recorded episodes or transitions.
fn record_bar(limit: Limit, quiet: bool) -> (indicatif::ProgressBar, usize, &'static str) {
    let (total, unit) = match limit {
        Limit::Episodes(n) => (n, "episodes"),
        Limit::Transitions(m) => (m, "transitions"),
    };
    let bar = super::progress_bar(
        total as u64,
        quiet,
        &format!("{{bar:40}} {{pos}}/{{len}} {unit} [{{elapsed_precise}} < {{eta_precise}}]"),
    );
    (bar, total, unit)
}

fn suboptimal(args: &SuboptimalArgs) -> Result<()> {
    let threshold = args.threshold()?;
    let limit = args.limit.limit()?;
    let _out = claim_out(&args.out, args.force)?;
    let device = args.device.device();
    let mut spec = args.spec(threshold)?;
    if let Some(from) = &args.from_run {
        OnlinePlan::new(spec.clone(), device.clone())
            .with_context(|| format!("checking the run to continue in {}", from.display()))?;
        let to = args.run_dir();
        branch_run(from, &to)
            .with_context(|| format!("copying the run {} to {}", from.display(), to.display()))?;
        spec.run_dir = to;
    }
    let plan = OnlinePlan::new(spec, device.clone())
        .context("preparing the online run")?
        .with_stop(stop_flag());
    for note in &plan.launch.notes {
        eprintln!("note: {note}");
    }
    let cfg = &plan.config;
    if cfg.env.task != task_of(&args.task)? {
        bail!(
            "--task {} but the run in {} is of {:?}",
            args.task,
            plan.spec.run_dir.display(),
            cfg.env.task
        );
    }
    eprintln!(
        "online {} on {} ({} px, {} and {} nets) until the evaluation return exceeds \
         {threshold}, at most {} env steps, seed {}, {} thread(s) → {}",
        cfg.algo.name(),
        args.task,
        cfg.env.obs_size,
        format!("{:?}", cfg.nets.actor).to_lowercase(),
        format!("{:?}", cfg.nets.critic).to_lowercase(),
        cfg.online.max_env_steps,
        cfg.seed,
        plan.launch.threads,
        plan.spec.run_dir.display()
    );
    let bar = super::progress_bar(
        cfg.online.max_env_steps,
        args.quiet,
        "{bar:30} {pos}/{len} env steps [{elapsed_precise}] {msg}",
    );
    let mut on_progress = |p: &OnlineProgress| {
        bar.set_position(p.env_steps);
        let eval = super::eval_suffix(p.last_eval, Some(threshold));
        let doing = match p.phase {
            OnlinePhase::Seeding { done, total } => format!("expert episodes {done}/{total}"),
            OnlinePhase::Restoring => "replaying the environments".into(),
            OnlinePhase::Training => format!(
                "{:.1} env steps/s, {:.2} updates/s",
                p.env_steps_per_s, p.updates_per_s
            ),
            OnlinePhase::Evaluating { done, total } => format!("evaluating {done}/{total}"),
        };
        bar.set_message(format!("{doing}{eval}"));
    };
    let result = train_online(&plan, &mut on_progress);
    bar.finish_and_clear();
    let summary = result.context("online training")?;
    let dir = plan.spec.run_dir.display();
    let show = |e: Option<equirl_agents::EvalRecord>| {
        e.map_or("-".to_string(), |e| {
            format!(
                "return {:.4}, success {:.1}% at {} env steps",
                e.mean_return,
                100.0 * e.success_rate,
                e.step
            )
        })
    };
    match summary.status {
        OnlineStatus::Reached => {}
        OnlineStatus::Interrupted => {
            println!(
                "interrupted after a checkpoint at {} env steps; continue with the same command \
                 and --resume --run-dir {dir}",
                summary.env_steps
            );
            return Ok(());
        }
        status => {
            return Err(RunError::ThresholdNotReached {
                run_dir: plan.spec.run_dir.clone(),
                threshold,
                env_steps: summary.env_steps,
                best: format!("{} ({status:?})", show(summary.best_eval)),
            }
            .into());
        }
    }
    println!(
        "reached: {} ({} updates, {:.0} s wall: {:.0} s updates, {:.0} s acting, {:.0} s evaluating)",
        show(summary.reached),
        summary.updates,
        summary.wall_s,
        summary.train_s,
        summary.env_s,
        summary.eval_s
    );

    let (bar, _, unit) = record_bar(limit, args.quiet);
    let start = std::time::Instant::now();
    let spec = RecordSpec {
        limit,
        seed: args.seed,
        out: args.out.clone(),
        overwrite: args.force,
        dataset_id: args.dataset_id.clone(),
        threads: plan.launch.threads,
    };
    let dataset = record_suboptimal(&plan.spec.run_dir, &spec, &device, |done, _| {
        bar.set_position(done as u64)
    })
    .with_context(|| format!("recording {unit} with the policy of {dir}"))?;
    bar.finish_and_clear();
    println!("{}", dataset.summary());
    println!(
        "wrote {} in {:.1} s",
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The config task of a `--task` name.
fn task_of(name: &str) -> Result<equirl_agents::config::TaskKind> {
    serde_json::from_value(serde_json::Value::String(name.to_string())).map_err(|_| {
        anyhow::anyhow!("--task {name}: expected drawer_opening, block_in_bowl or block_stacking")
    })
}

fn expert(args: &ExpertArgs) -> Result<()> {
    let env = equirl_sim::EnvConfig {
        view: args.view,
        ..args.env.config()?
    };
    let limit = args.limit.limit()?;
    let protocol = Protocol::from(args.protocol);
    if protocol == Protocol::Authors && matches!(limit, Limit::Transitions(_)) {
        bail!(
            "--protocol authors stops after N finished episodes: give --episodes N, not \
             --transitions"
        );
    }
    let threads = equirl_sim::limits::resolve_threads(args.threads).context("--threads")?;
    let (bar, total, unit) = record_bar(limit, false);
    let what = match protocol {
        Protocol::WholeEpisodes => format!("{total} expert {unit}"),
        Protocol::Authors => format!(
            "{total} expert demos by the authors' protocol ({AUTHORS_ENVS} lock-step \
             environments until {total} episodes finished)"
        ),
    };
    let view = match env.view {
        ObsView::TopDown => String::new(),
        view => format!(" ({view} view)"),
    };
    let description = format!(
        "{what} of {} at {} px{view}, seed {}, recorded by equirl",
        env.task, env.obs_size, args.seed
    );
    let config = CollectConfig {
        env,
        limit,
        protocol,
        seed: args.seed,
        threads,
        dataset_id: args.dataset_id.clone(),
        description,
    };
    config.check()?;
    let _out = claim_out(&args.out, args.force)?;
    let start = std::time::Instant::now();
    let dataset = collect_expert(&config, |done, total| {
        // The authors' protocol plays N + 4 episodes.
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })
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

#[cfg(test)]
mod tests {
    use equirl_data::minari::{Expect, read_dataset};

    /// `collect suboptimal` end to end on the tiny preset: train to a
    /// threshold every return exceeds, record episodes, record transitions
    /// from the same run with --resume (no further training), and fail
    /// clearly below an unreachable threshold.
    #[test]
    fn suboptimal_trains_records_and_records_again_from_the_same_run() {
        let dir = std::env::temp_dir().join(format!("equirl-cli-subopt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (run, eps, steps) = (dir.join("run"), dir.join("eps"), dir.join("steps"));
        let args = |out: &std::path::Path, extra: &[&str]| {
            let mut a: Vec<String> = [
                "equirl",
                "collect",
                "suboptimal",
                "--task",
                "block_in_bowl",
                "--threshold",
                "-1",
                "--seed",
                "3",
                "--preset",
                "tiny",
                "--threads",
                "1",
                "--quiet",
                "--set",
                "nets.actor=cnn",
                "--set",
                "nets.critic=cnn",
                "--set",
                "nets.value=cnn",
                "--set",
                "online.eval_every=10",
                "--set",
                "eval.episodes=2",
                "--run-dir",
            ]
            .map(String::from)
            .to_vec();
            a.push(run.display().to_string());
            a.push("--out".into());
            a.push(out.display().to_string());
            a.extend(extra.iter().map(|s| s.to_string()));
            a
        };
        crate::run(args(&eps, &["--episodes", "2"])).unwrap();
        let first = equirl_agents::train::online::OnlineSummary::read(&run).unwrap();
        assert_eq!(first.env_steps, 10);
        crate::run(args(&steps, &["--transitions", "5", "--resume"])).unwrap();
        let again = equirl_agents::train::online::OnlineSummary::read(&run).unwrap();
        assert_eq!((again.env_steps, again.updates), (10, first.updates));
        let (e, s) = (
            read_dataset(&eps, &Expect::default()).unwrap(),
            read_dataset(&steps, &Expect::default()).unwrap(),
        );
        assert_eq!((e.episodes().len(), s.total_steps()), (2, 5));
        for ds in [&e, &s] {
            assert_eq!(ds.meta().seed, 3);
            assert_eq!(ds.meta().provenance["threshold"], -1.0);
            assert_eq!(ds.meta().provenance["env_steps"], 10);
        }
        let err = format!(
            "{:#}",
            crate::run(args(&dir.join("x"), &["--episodes", "1"])).unwrap_err()
        );
        assert!(
            err.contains("not empty") && err.contains("--resume"),
            "{err}"
        );
        let unreachable = |extra: &[&str]| {
            let mut a = args(&dir.join("none"), extra);
            let i = a.iter().position(|x| x == "-1").unwrap();
            a[i] = "5".into();
            let j = a
                .iter()
                .position(|x| *x == run.display().to_string())
                .unwrap();
            a[j] = dir.join("run5").display().to_string();
            a
        };
        let err = format!(
            "{:#}",
            crate::run(unreachable(&["--episodes", "1", "--max-env-steps", "4"])).unwrap_err()
        );
        assert!(
            err.contains("no evaluation exceeded the return threshold 5"),
            "{err}"
        );
        assert!(!dir.join("none").exists());

        // Going on from the reached run, in a copy, towards a higher threshold.
        let mut a = unreachable(&["--episodes", "1", "--max-env-steps", "20"]);
        let i = a.iter().position(|x| x == "--run-dir").unwrap();
        a[i + 1] = dir.join("branch").display().to_string();
        a.extend(["--from-run".to_string(), run.display().to_string()]);
        let err = format!("{:#}", crate::run(a).unwrap_err());
        assert!(err.contains("threshold 5"), "{err}");
        let branch =
            equirl_agents::train::online::OnlineSummary::read(&dir.join("branch")).unwrap();
        assert_eq!(branch.env_steps, 20);
        assert!(dir.join("branch/reached--1").is_dir());
        let original = equirl_agents::train::online::OnlineSummary::read(&run).unwrap();
        assert_eq!((original.env_steps, original.threshold), (10, Some(-1.0)));
        assert!(run.join("reached").is_dir());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
