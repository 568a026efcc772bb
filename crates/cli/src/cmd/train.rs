//! `equirl train`: offline training of one agent on one dataset.
//!
//! Every dedicated flag (`--algo`, `--updates`, `--seed`, `--no-augment`,
//! `--eval-every`, `--eval-episodes`) is turned into a `dotted.key=value`
//! override, applied before the `--set` ones, so there is one path from the
//! command line to the configuration and `run.json` records it.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use equirl_agents::run::RunSummary;
use equirl_agents::train::{Phase, RunSpec, StartMode, TrainPlan, TrainProgress, train};
use equirl_experiments::stop::stop_flag;

/// Arguments of `train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Preset (paper, cpu, tiny) or path to a TOML config (optional with --resume).
    #[arg(long)]
    pub preset: Option<String>,
    /// Algorithm: cql, iql or bc (override of `algo`).
    #[arg(long)]
    pub algo: Option<String>,
    /// Dataset directory (Minari layout; optional with --resume).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Run directory (metrics, summary, checkpoints).
    #[arg(long)]
    pub out: PathBuf,
    /// Override a config key, e.g. `--set train.lr=3e-4` (repeatable, applied last).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Gradient updates (override of `train.updates`).
    #[arg(long, value_parser = crate::toml_u64())]
    pub updates: Option<u64>,
    /// Master seed (override of `seed`).
    #[arg(long, value_parser = crate::toml_u64())]
    pub seed: Option<u64>,
    /// Turn the random rotation of sampled transitions off (`augment.enabled=false`).
    #[arg(long)]
    pub no_augment: bool,
    /// Evaluate every K updates (override of `eval.every`).
    #[arg(long, value_parser = crate::toml_u64())]
    pub eval_every: Option<u64>,
    /// Episodes per evaluation (override of `eval.episodes`).
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// Worker threads for training and evaluation (0: one per core). Same seed and
    /// threads give the same numbers.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Where the networks run.
    #[command(flatten)]
    pub device: crate::DeviceArg,
    /// Continue the run in --out from its latest checkpoint (preset, dataset and
    /// overrides default to the run's own; flags given are appended).
    #[arg(long, conflicts_with = "force")]
    pub resume: bool,
    /// Replace an earlier run in --out.
    #[arg(long)]
    pub force: bool,
    /// Read the dataset and the checkpoint to resume from without checking
    /// their recorded checksums.
    #[arg(long)]
    pub no_verify: bool,
    /// Print no progress bar.
    #[arg(long)]
    pub quiet: bool,
}

impl TrainArgs {
    /// The dedicated flags as overrides, then the `--set` ones.
    pub fn overrides(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(algo) = &self.algo {
            out.push(format!("algo={algo}"));
        }
        if let Some(n) = self.updates {
            out.push(format!("train.updates={n}"));
        }
        if let Some(s) = self.seed {
            out.push(format!("seed={s}"));
        }
        if self.no_augment {
            out.push("augment.enabled=false".into());
        }
        if let Some(k) = self.eval_every {
            out.push(format!("eval.every={k}"));
        }
        if let Some(n) = self.eval_episodes {
            out.push(format!("eval.episodes={n}"));
        }
        out.extend(self.set.iter().cloned());
        out
    }

    /// The run request: from the flags, or for `--resume` from the run's
    /// `run.json` with the flags given on top.
    pub fn spec(&self) -> Result<RunSpec> {
        if self.resume {
            let mut spec = RunSpec::of_run_dir(&self.out).with_context(|| {
                format!("reading how the run in {} was started", self.out.display())
            })?;
            if let Some(p) = &self.preset {
                spec.source = p.clone();
            }
            if let Some(d) = &self.dataset {
                spec.dataset = d.clone();
            }
            spec.overrides.extend(self.overrides());
            if self.threads != 0 {
                spec.threads = self.threads;
            }
            spec.skip_checksums = self.no_verify;
            return Ok(spec);
        }
        let (Some(source), Some(dataset)) = (&self.preset, &self.dataset) else {
            bail!("--preset and --dataset are required (unless --resume continues a run)");
        };
        Ok(RunSpec {
            source: source.clone(),
            overrides: self.overrides(),
            dataset: dataset.clone(),
            run_dir: self.out.clone(),
            start: if self.force {
                StartMode::Replace
            } else {
                StartMode::Fresh
            },
            threads: self.threads,
            skip_checksums: self.no_verify,
        })
    }
}

/// Runs `equirl train`.
pub fn run(args: &TrainArgs) -> Result<()> {
    let spec = args.spec()?;
    let plan = TrainPlan::new(spec, args.device.device())
        .context("preparing the training run")?
        .with_stop(stop_flag());
    for note in &plan.launch.notes {
        eprintln!("note: {note}");
    }
    let cfg = &plan.config;
    eprintln!(
        "training {} on {} ({} transitions, {} px) for {} updates, seed {}, {} thread{} → {}",
        cfg.algo.name(),
        plan.dataset.meta().dataset_id,
        plan.dataset.total_steps(),
        cfg.env.obs_size,
        cfg.train.updates,
        cfg.seed,
        plan.launch.threads,
        if plan.launch.threads == 1 { "" } else { "s" },
        plan.spec.run_dir.display()
    );

    let bar = super::progress_bar(
        cfg.train.updates,
        args.quiet,
        "{bar:30} {pos}/{len} updates [{elapsed_precise} < {eta_precise}] {msg}",
    );
    let mut on_progress = |p: &TrainProgress| {
        bar.set_position(p.step);
        let eval = super::eval_suffix(p.last_eval, None);
        let doing = match p.phase {
            Phase::Updating => format!("{:.1} updates/s", p.updates_per_s),
            Phase::Evaluating { done, total } => format!("evaluating {done}/{total}"),
        };
        bar.set_message(format!("{doing}{eval}"));
    };
    let result = train(&plan, &mut on_progress);
    bar.finish_and_clear();
    let summary = result.context("training")?;
    print_summary(&summary, &plan);
    if summary.status == equirl_agents::RunStatus::Interrupted {
        return Err(crate::Interrupted.into());
    }
    Ok(())
}

fn print_summary(s: &RunSummary, plan: &TrainPlan) {
    println!("run directory: {}", plan.spec.run_dir.display());
    println!(
        "status: {:?} at update {}/{} ({} evaluations, {:.1} updates/s, {:.0} s wall)",
        s.status, s.step, s.updates, s.evaluations, s.updates_per_s, s.wall_s
    );
    let show = |label: &str, e: Option<equirl_agents::EvalRecord>| match e {
        Some(e) => println!(
            "{label}: return {:.4}, success {:.1}%, length {:.1} (update {})",
            e.mean_return,
            100.0 * e.success_rate,
            e.mean_length,
            e.step
        ),
        None => println!("{label}: -"),
    };
    show("best evaluation", s.best_eval);
    show("final evaluation", s.final_eval);
    if s.status == equirl_agents::RunStatus::Interrupted {
        println!(
            "interrupted after a checkpoint; continue with: equirl train --out {} --resume",
            plan.spec.run_dir.display()
        );
    }
}

#[cfg(test)]
mod tests {
    use equirl_agents::run::{RunStatus, RunSummary};

    /// A device this build lacks is refused when the command line is read,
    /// naming the cargo feature that provides it.
    #[test]
    #[cfg(not(feature = "vulkan"))]
    fn a_device_not_built_names_its_feature() {
        let err = crate::run(["equirl", "train", "--out", "x", "--device", "vulkan"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("--features vulkan"), "{err}");
        let err = crate::run(["equirl", "train", "--out", "x", "--device", "tpu"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("expected cpu, wgpu"), "{err}");
    }

    /// Trained on the GPU (wgpu: lavapipe in CI) for 20 updates of the tiny
    /// preset, a run records its device and its checkpoint evaluates on the
    /// CPU; resuming it on the CPU says it is no longer bitwise.
    #[test]
    #[cfg(feature = "wgpu")]
    fn a_run_trained_on_the_gpu_evaluates_on_the_cpu() {
        let dir = equirl_agents::testutil::empty_temp_dir("cli-gpu-train");
        let (data, out) = (dir.join("bowl"), dir.join("run"));
        let (data_s, out_s) = (data.to_str().unwrap(), out.to_str().unwrap());
        crate::run([
            "equirl",
            "collect",
            "expert",
            "--task",
            "block_in_bowl",
            "--episodes",
            "2",
            "--obs-size",
            "32",
            "--threads",
            "1",
            "--out",
            data_s,
        ])
        .unwrap();
        crate::run([
            "equirl",
            "train",
            "--preset",
            "tiny",
            "--algo",
            "iql",
            "--dataset",
            data_s,
            "--out",
            out_s,
            "--updates",
            "20",
            "--eval-every",
            "20",
            "--eval-episodes",
            "2",
            "--threads",
            "1",
            "--quiet",
            "--device",
            "wgpu",
        ])
        .unwrap();
        let summary = RunSummary::read(&out).unwrap();
        assert_eq!((summary.status, summary.step), (RunStatus::Complete, 20));
        let origin = equirl_agents::run::RunOrigin::read(&out).unwrap();
        assert_ne!(origin.device, "cpu", "{origin:?}");
        crate::run([
            "equirl",
            "eval",
            "--checkpoint",
            out_s,
            "--episodes",
            "2",
            "--threads",
            "1",
            "--device",
            "cpu",
            "--json",
        ])
        .unwrap();
        let spec = equirl_agents::train::RunSpec::of_run_dir(&out).unwrap();
        let plan =
            equirl_agents::train::TrainPlan::new(spec, burn::tensor::Device::flex()).unwrap();
        assert!(
            plan.launch
                .notes
                .iter()
                .any(|n| n.contains("no longer bitwise")),
            "{:?}",
            plan.launch.notes
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The real entry point end to end: collect a tiny dataset, train on it,
    /// refuse a second fresh start, resume a finished run, evaluate the
    /// checkpoint with a GIF, and reject a task mismatch.
    #[test]
    fn train_resume_and_eval_through_the_cli() {
        let dir = std::env::temp_dir().join(format!("equirl-cli-train-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let data = dir.join("bowl");
        let out = dir.join("run");
        let gif = dir.join("episode.gif");
        let (data_s, out_s, gif_s) = (
            data.to_str().unwrap(),
            out.to_str().unwrap(),
            gif.to_str().unwrap(),
        );
        crate::run([
            "equirl",
            "collect",
            "expert",
            "--task",
            "block_in_bowl",
            "--episodes",
            "2",
            "--obs-size",
            "32",
            "--threads",
            "1",
            "--out",
            data_s,
        ])
        .unwrap();
        let train_args = |extra: &[&str]| {
            let mut a = vec![
                "equirl",
                "train",
                "--preset",
                "tiny",
                "--algo",
                "bc",
                "--dataset",
                data_s,
                "--out",
                out_s,
                "--updates",
                "6",
                "--eval-every",
                "3",
                "--eval-episodes",
                "2",
                "--seed",
                "4",
                "--no-augment",
                "--threads",
                "1",
                "--quiet",
                "--set",
                "nets.actor=cnn",
                "--set",
                "nets.critic=cnn",
                "--set",
                "nets.value=cnn",
            ];
            a.extend_from_slice(extra);
            crate::run(a)
        };
        train_args(&[]).unwrap();
        let summary = RunSummary::read(&out).unwrap();
        assert_eq!(summary.status, RunStatus::Complete);
        assert_eq!((summary.step, summary.evaluations, summary.seed), (6, 2, 4));
        let config = equirl_agents::run::read_run_config(&out).unwrap();
        assert!(!config.augment.enabled);
        assert_eq!(config.eval.episodes, 2);
        let err = format!("{:#}", train_args(&[]).unwrap_err());
        assert!(
            err.contains("not empty") && err.contains("--force"),
            "{err}"
        );
        // Resume needs only the run directory.
        crate::run(["equirl", "train", "--out", out_s, "--resume", "--quiet"]).unwrap();
        assert_eq!(RunSummary::read(&out).unwrap().step, 6);
        let err = format!(
            "{:#}",
            train_args(&["--set", "env.task=drawer_opening", "--force"]).unwrap_err()
        );
        assert!(
            err.contains("env.task") && err.contains("block_in_bowl"),
            "{err}"
        );

        crate::run([
            "equirl",
            "eval",
            "--checkpoint",
            out_s,
            "--episodes",
            "2",
            "--threads",
            "1",
            "--gif",
            gif_s,
            "--gif-episode",
            "1",
            "--json",
        ])
        .unwrap();
        let bytes = std::fs::read(&gif).unwrap();
        let mut decoder = gif::DecodeOptions::new()
            .read_info(bytes.as_slice())
            .unwrap();
        assert_eq!(decoder.width(), 256);
        let mut frames = 0;
        while decoder.read_next_frame().unwrap().is_some() {
            frames += 1;
        }
        assert!(frames >= 2, "{frames} frames");
        let best = out.join("best");
        crate::run([
            "equirl",
            "eval",
            "--checkpoint",
            best.to_str().unwrap(),
            "--episodes",
            "1",
            "--task",
            "block_stacking",
            "--threads",
            "1",
        ])
        .unwrap();
        let err = format!(
            "{:#}",
            crate::run(["equirl", "eval", "--checkpoint", data_s]).unwrap_err()
        );
        assert!(err.contains("not a checkpoint"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
