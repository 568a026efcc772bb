//! The sub-optimal dataset protocol (SPEC §5): train SACfD online until its
//! greedy evaluation's mean discounted return exceeds a threshold
//! ([`equirl_agents::train::online`]), then record episodes or transitions with that policy
//! acting greedily (tanh of the mean) into a dataset of the data crate's
//! format, the threshold, the return reached, the environment steps and the
//! policy written into its metadata (`provenance`).
//!
//! One trained policy can record several datasets: the policy is the
//! checkpoint kept in the run's `reached/` folder, and re-running the
//! protocol on the same run directory with `--resume` finds the run already
//! at its threshold and only records ([`record_suboptimal`] can also be
//! called on the run directory directly).

use std::path::{Path, PathBuf};
use std::str::FromStr;

use burn::tensor::Device;
use equirl_data::collect::{CollectConfig, Limit, Protocol, collect};
use equirl_data::minari::write_dataset;
use equirl_data::{Dataset, DatasetMeta};
use serde::{Deserialize, Serialize};

use equirl_agents::checkpoint::Checkpoints;
use equirl_agents::eval::{batched, sim_env_config};
use equirl_agents::run::{REACHED_DIR, RunError};
use equirl_agents::train::online::{OnlineStatus, OnlineSummary};

/// The paper's named thresholds of the mean discounted evaluation return.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Level {
    /// Return threshold 0.2.
    NearRandom,
    /// Return threshold 0.4.
    Medium,
}

impl Level {
    /// Every level, in increasing threshold.
    pub const ALL: [Level; 2] = [Level::NearRandom, Level::Medium];

    /// The mean discounted return the evaluation must exceed (SPEC §5).
    pub fn threshold(self) -> f64 {
        match self {
            Level::NearRandom => 0.2,
            Level::Medium => 0.4,
        }
    }

    /// The command-line name (`near-random`, `medium`).
    pub fn name(self) -> &'static str {
        match self {
            Level::NearRandom => "near-random",
            Level::Medium => "medium",
        }
    }

    /// The level whose threshold is `threshold`, if any.
    pub fn of_threshold(threshold: f64) -> Option<Level> {
        Level::ALL.into_iter().find(|l| l.threshold() == threshold)
    }
}

impl FromStr for Level {
    type Err = RunError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Level::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| {
                RunError::Usage(format!(
                    "unknown level `{s}`: expected near-random (0.2) or medium (0.4)"
                ))
            })
    }
}

/// The `policy` field of a sub-optimal dataset's metadata.
pub const POLICY_NAME: &str = "sacfd-greedy";

/// The default dataset id: `equirl/<task>-sacfd-<level>-v0`, the level named
/// (`near_random`, `medium`) or given as the threshold in hundredths (`r25`).
pub fn default_dataset_id(task: equirl_sim::TaskKind, threshold: f64) -> String {
    let level = match Level::of_threshold(threshold) {
        Some(l) => l.name().replace('-', "_"),
        None => format!("r{:.0}", threshold * 100.0),
    };
    DatasetMeta::default_id(task, &format!("sacfd-{level}"))
}

/// What to record with a trained policy.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSpec {
    /// Episodes or transitions.
    pub limit: Limit,
    /// Episode i resets with `seed + i`.
    pub seed: u64,
    /// The dataset directory to write.
    pub out: PathBuf,
    /// Replace an existing dataset at `out`.
    pub overwrite: bool,
    /// Minari dataset id (default: [`default_dataset_id`]).
    pub dataset_id: Option<String>,
    /// Parallel environments / threads (at least 1).
    pub threads: usize,
}

/// How the recording policy was obtained, stored as the dataset's
/// `provenance` (under `equirl` in `metadata.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// `sub-optimal (SPEC §5)`.
    pub protocol: String,
    /// The mean discounted return the evaluation had to exceed.
    pub threshold: f64,
    /// Its name, for the paper's levels.
    pub level: Option<Level>,
    /// The evaluation that exceeded it: mean discounted return.
    pub reached_return: f64,
    /// Its success rate.
    pub reached_success: f64,
    /// Evaluation episodes it averaged.
    pub eval_episodes: usize,
    /// Environment steps of online training (expert seeding excluded).
    pub env_steps: u64,
    /// Gradient updates applied.
    pub updates: u64,
    /// Expert episodes that seeded the replay buffer.
    pub expert_episodes: usize,
    /// Wall-clock seconds of training.
    pub train_wall_s: f64,
    /// The policy: algorithm, network kinds, checkpoint.
    pub policy: PolicyInfo,
    /// The online run directory.
    pub run_dir: PathBuf,
}

/// The recording policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyInfo {
    /// `sac` or `sacfd`.
    pub algo: String,
    /// Actor kind (`equivariant` or `cnn`).
    pub actor: String,
    /// Critic kind.
    pub critic: String,
    /// How it acts: `greedy: tanh(mean)`.
    pub acting: String,
    /// The update step of its checkpoint.
    pub checkpoint_step: u64,
    /// The checkpoint folder.
    pub checkpoint: PathBuf,
    /// The run's master seed.
    pub seed: u64,
    /// The run's observation size.
    pub obs_size: usize,
}

/// Records a dataset with the greedy policy of an online run that reached
/// its threshold, and writes it to `spec.out`; `progress(done, total)`
/// counts recorded episodes (or transitions).
pub fn record_suboptimal(
    run_dir: &Path,
    spec: &RecordSpec,
    device: &Device,
    progress: impl FnMut(usize, usize),
) -> Result<Dataset, RunError> {
    let summary = OnlineSummary::read(run_dir)?;
    let (Some(threshold), Some(reached), OnlineStatus::Reached) =
        (summary.threshold, summary.reached, summary.status)
    else {
        return Err(RunError::Usage(format!(
            "{} has not reached a return threshold (status {:?}, threshold {:?}); nothing to \
             record from",
            run_dir.display(),
            summary.status,
            summary.threshold
        )));
    };
    let reached_dir = run_dir.join(REACHED_DIR);
    let loaded = Checkpoints::new(&reached_dir, 1)
        .load_latest(device)?
        .ok_or_else(|| RunError::NothingToResume {
            path: reached_dir.clone(),
        })?;
    let config = &loaded.config;
    let env = sim_env_config(&config.env);
    let policy = loaded.agent.policy();
    let task = env.task;
    let dataset_id = spec
        .dataset_id
        .clone()
        .unwrap_or_else(|| default_dataset_id(task, threshold));
    let unit = match spec.limit {
        Limit::Episodes(n) => format!("{n} episodes"),
        Limit::Transitions(m) => format!("{m} transitions"),
    };
    let collect_config = CollectConfig {
        env: env.clone(),
        limit: spec.limit,
        protocol: Protocol::WholeEpisodes,
        seed: spec.seed,
        threads: spec.threads.max(1),
        dataset_id: Some(dataset_id),
        description: format!(
            "{unit} of {task} at {} px, seed {}, by the greedy {} policy that first exceeded a \
             mean discounted evaluation return of {threshold} ({:.4} after {} environment \
             steps), recorded by equirl",
            env.obs_size,
            spec.seed,
            config.algo.name(),
            reached.mean_return,
            reached.step
        ),
    };
    let dataset = collect(
        &collect_config,
        POLICY_NAME,
        batched(&policy, env.obs_size),
        progress,
    )
    .map_err(|e| RunError::Record {
        path: spec.out.clone(),
        source: e,
    })?;
    let kind = |k: equirl_agents::config::NetKind| equirl_agents::config::name_of(&k);
    let provenance = Provenance {
        protocol: "sub-optimal (SPEC §5)".into(),
        threshold,
        level: Level::of_threshold(threshold),
        reached_return: reached.mean_return,
        reached_success: reached.success_rate,
        eval_episodes: config.eval.episodes,
        env_steps: reached.step,
        updates: loaded.agent.step(),
        expert_episodes: config.online.expert_episodes,
        train_wall_s: summary.wall_s,
        policy: PolicyInfo {
            algo: config.algo.name().into(),
            actor: kind(config.nets.actor),
            critic: kind(config.nets.critic),
            acting: "greedy: tanh(mean)".into(),
            checkpoint_step: loaded.agent.step(),
            checkpoint: loaded.dir.clone(),
            seed: config.seed,
            obs_size: config.env.obs_size,
        },
        run_dir: run_dir.to_path_buf(),
    };
    let (mut meta, episodes) = dataset.into_parts();
    meta.provenance = serde_json::to_value(&provenance).map_err(|e| {
        RunError::Agent(equirl_agents::error::AgentError::Json {
            action: "serialise the provenance of",
            path: spec.out.clone(),
            source: e,
        })
    })?;
    let dataset = Dataset::new(meta, episodes).map_err(|e| RunError::Record {
        path: spec.out.clone(),
        source: e,
    })?;
    write_dataset(&spec.out, &dataset, spec.overwrite).map_err(|e| RunError::Record {
        path: spec.out.clone(),
        source: e,
    })?;
    Ok(dataset)
}

#[cfg(test)]
mod tests {
    use super::*;
    use equirl_agents::testutil::online::{plan, quiet, run_dir, spec};
    use equirl_agents::train::StartMode;
    use equirl_agents::train::online::{OnlinePlan, train_online};
    use equirl_data::minari::{Expect, read_dataset};

    #[test]
    fn levels_are_the_papers_thresholds() {
        assert_eq!("near-random".parse::<Level>().unwrap().threshold(), 0.2);
        assert_eq!("medium".parse::<Level>().unwrap().threshold(), 0.4);
        let e = "expert".parse::<Level>().unwrap_err().to_string();
        assert!(e.contains("expert") && e.contains("near-random"), "{e}");
        assert_eq!(Level::of_threshold(0.4), Some(Level::Medium));
        assert_eq!(Level::of_threshold(0.3), None);
        use equirl_sim::TaskKind;
        assert_eq!(
            default_dataset_id(TaskKind::DrawerOpening, 0.2),
            "equirl/drawer_opening-sacfd-near_random-v0"
        );
        assert_eq!(
            default_dataset_id(TaskKind::BlockInBowl, 0.25),
            "equirl/block_in_bowl-sacfd-r25-v0"
        );
    }

    /// A run stops at the first evaluation above its threshold, a resumed
    /// one records without training further, and the recorded episodes are
    /// that policy's greedy episodes: recorded on the evaluation seeds, they
    /// score exactly the evaluation's return. The metadata says how the
    /// policy was obtained; a run below its threshold records nothing.
    #[test]
    fn a_run_that_reached_its_threshold_records_datasets_with_their_provenance() {
        let dir = run_dir("protocol");
        let extra = [
            "online.max_env_steps=40",
            "online.eval_every=10",
            "eval.episodes=2",
        ];
        // Every return is ≥ 0 > −1: the first evaluation reaches it.
        let s = train_online(
            &plan(spec(&dir, &extra, StartMode::Fresh, Some(-1.0))),
            &mut quiet,
        )
        .unwrap();
        assert_eq!(s.status, OnlineStatus::Reached);
        let reached = s.reached.unwrap();
        assert_eq!((reached.step, s.env_steps, s.evaluations), (10, 10, 1));
        let again = train_online(
            &plan(spec(&dir, &extra, StartMode::Resume, Some(-1.0))),
            &mut quiet,
        )
        .unwrap();
        assert_eq!(
            (again.status, again.env_steps, again.updates),
            (s.status, 10, s.updates)
        );
        // A lower threshold is refused (a higher one continues the run: see
        // online's raising_the_threshold test).
        let e = OnlinePlan::new(
            spec(&dir, &extra, StartMode::Resume, Some(-2.0)),
            Device::flex(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("threshold"), "{e}");

        let device = Device::flex();
        let record = |limit, seed, name: &str| {
            let out = dir.with_extension(name);
            let _ = std::fs::remove_dir_all(&out);
            let spec = RecordSpec {
                limit,
                seed,
                out: out.clone(),
                overwrite: false,
                dataset_id: None,
                threads: 1,
            };
            record_suboptimal(&dir, &spec, &device, |_, _| {}).unwrap();
            let back = read_dataset(&out, &Expect::default()).unwrap();
            std::fs::remove_dir_all(&out).unwrap();
            back
        };
        let ds = record(Limit::Transitions(7), 5, "seven");
        assert_eq!(ds.total_steps(), 7);
        let meta = ds.meta();
        assert_eq!(meta.policy, POLICY_NAME);
        assert_eq!(meta.dataset_id, "equirl/block_in_bowl-sacfd-r-100-v0");
        let p: Provenance = serde_json::from_value(meta.provenance.clone()).unwrap();
        assert_eq!((p.threshold, p.level, p.env_steps), (-1.0, None, 10));
        assert_eq!(
            (p.reached_return, p.reached_success),
            (reached.mean_return, reached.success_rate)
        );
        assert_eq!(
            (p.updates, p.policy.checkpoint_step),
            (s.updates, s.updates)
        );
        assert_eq!(
            (p.policy.algo.as_str(), p.policy.actor.as_str()),
            ("sacfd", "cnn")
        );
        assert_eq!(p.expert_episodes, 2);
        let config = equirl_agents::run::read_run_config(&dir).unwrap();
        let on_eval_seeds = record(Limit::Episodes(2), config.eval.seed_base, "eval");
        assert!(
            (on_eval_seeds.mean_return() - reached.mean_return).abs() < 1e-12,
            "{} vs {}",
            on_eval_seeds.mean_return(),
            reached.mean_return
        );

        let below = run_dir("below");
        let s = train_online(
            &plan(spec(
                &below,
                &[
                    "online.max_env_steps=4",
                    "online.eval_every=2",
                    "eval.episodes=1",
                ],
                StartMode::Fresh,
                Some(10.0),
            )),
            &mut quiet,
        )
        .unwrap();
        assert_eq!((s.status, s.evaluations), (OnlineStatus::Exhausted, 2));
        let spec = RecordSpec {
            limit: Limit::Episodes(1),
            seed: 0,
            out: below.with_extension("none"),
            overwrite: false,
            dataset_id: None,
            threads: 1,
        };
        let e = record_suboptimal(&below, &spec, &device, |_, _| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("has not reached"), "{e}");
        assert!(!spec.out.exists());
        for d in [dir, below] {
            std::fs::remove_dir_all(d).unwrap();
        }
    }
}
