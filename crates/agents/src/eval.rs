//! Greedy evaluation in the simulator on fixed seeds (SPEC §6).
//!
//! Episode `i` of an evaluation resets with seed `seed_base + i`, at every
//! evaluation of a run and whichever environment slot plays it
//! (docs/conventions.md), so successive points of a learning curve and
//! different runs are scored on the same scenes. The parallel environments
//! are stepped together and the policy answers all playing ones with one
//! batched actor forward per vector step.
//!
//! Same policy, seeds and thread count give the same numbers: the simulator
//! does not depend on the thread count at all, and the actor's forward pass
//! is deterministic for a given thread count.

use equirl_sim::{
    Action, EnvConfig, Episode, Observation, PolicyInput, SimError, VecEnv, run_episodes,
};
use serde::{Deserialize, Serialize};

use crate::config::{EnvSection, RunConfig};
use crate::policy::GreedyPolicy;
use crate::run::RunError;

/// How an evaluation is run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalSettings {
    /// Episodes to play (paper: 100).
    pub episodes: usize,
    /// Episode `i` resets with `seed_base + i`.
    pub seed_base: u64,
    /// Parallel environments (capped at `episodes`).
    pub envs: usize,
    /// Simulator threads (0: one per core).
    pub threads: usize,
    /// Discount of the reported return (SPEC: 0.99).
    pub gamma: f64,
}

impl EvalSettings {
    /// The `[eval]` section of a run configuration, γ from `[train]`.
    pub fn from_config(config: &RunConfig, threads: usize) -> Self {
        Self {
            episodes: config.eval.episodes,
            seed_base: config.eval.seed_base,
            envs: config.eval.envs,
            threads,
            gamma: config.train.gamma,
        }
    }

    /// The reset seeds, in episode order.
    pub fn seeds(&self) -> Vec<u64> {
        (0..self.episodes as u64)
            .map(|i| self.seed_base.wrapping_add(i))
            .collect()
    }
}

/// The outcome of an evaluation, per episode and averaged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    /// Mean discounted return Σ γ^t r_t over episodes.
    pub mean_return: f64,
    /// Fraction of episodes that ended in success.
    pub success_rate: f64,
    /// Mean episode length in steps.
    pub mean_length: f64,
    /// Discounted return of each episode, in seed order.
    pub returns: Vec<f64>,
    /// Length of each episode.
    pub lengths: Vec<usize>,
    /// Whether each episode succeeded.
    pub successes: Vec<bool>,
    /// The greedy actions of each episode, step by step (what `equirl eval
    /// --json` prints, so other front ends can be checked against it).
    #[serde(default)]
    pub actions: Vec<Vec<[f32; 5]>>,
}

impl EvalResult {
    /// Scores finished episodes with discount `gamma`.
    pub fn from_episodes(episodes: &[Episode], gamma: f64) -> Self {
        let returns: Vec<f64> = episodes
            .iter()
            .map(|e| e.discounted_return(gamma))
            .collect();
        let lengths: Vec<usize> = episodes.iter().map(Episode::len).collect();
        let successes: Vec<bool> = episodes.iter().map(|e| e.terminated).collect();
        let actions = episodes
            .iter()
            .map(|e| e.actions.iter().map(|a| a.0).collect())
            .collect();
        let n = episodes.len().max(1) as f64;
        Self {
            mean_return: returns.iter().sum::<f64>() / n,
            success_rate: successes.iter().filter(|&&s| s).count() as f64 / n,
            mean_length: lengths.iter().sum::<usize>() as f64 / n,
            returns,
            lengths,
            successes,
            actions,
        }
    }
}

/// Parallel environments kept across the evaluations of a training run
/// (building the scenes once).
pub struct Evaluator {
    vec_env: VecEnv,
    settings: EvalSettings,
    obs_size: usize,
}

impl Evaluator {
    /// Environments of `env` for `settings`.
    pub fn new(env: EnvConfig, settings: EvalSettings) -> Result<Self, RunError> {
        use crate::config::{MAX_ENVS, MAX_EVAL_EPISODES};
        if !(1..=MAX_EVAL_EPISODES).contains(&settings.episodes) {
            return Err(RunError::Usage(format!(
                "an evaluation of {} episodes: expected 1 to {MAX_EVAL_EPISODES}",
                settings.episodes
            )));
        }
        if settings.envs > MAX_ENVS {
            return Err(RunError::Usage(format!(
                "an evaluation on {} environments: expected at most {MAX_ENVS}",
                settings.envs
            )));
        }
        let obs_size = env.obs_size;
        let envs = settings.envs.clamp(1, settings.episodes);
        let vec_env = VecEnv::new(env, envs, settings.threads)?;
        Ok(Self {
            vec_env,
            settings,
            obs_size,
        })
    }

    /// The settings evaluations are run with.
    pub fn settings(&self) -> &EvalSettings {
        &self.settings
    }

    /// Plays every evaluation episode greedily; `progress(done, total)` counts
    /// finished episodes.
    pub fn run(
        &mut self,
        policy: &GreedyPolicy,
        progress: impl FnMut(usize, usize),
    ) -> Result<EvalResult, RunError> {
        let seeds = self.settings.seeds();
        let episodes = run_episodes(
            &mut self.vec_env,
            &seeds,
            false,
            batched(policy, self.obs_size),
            progress,
        )?;
        Ok(EvalResult::from_episodes(&episodes, self.settings.gamma))
    }
}

/// Evaluates `policy` on `env` once (see [`Evaluator`] to evaluate repeatedly).
pub fn evaluate(
    policy: &GreedyPolicy,
    env: &EnvConfig,
    settings: &EvalSettings,
    progress: impl FnMut(usize, usize),
) -> Result<EvalResult, RunError> {
    Evaluator::new(env.clone(), *settings)?.run(policy, progress)
}

/// Plays the single episode of reset seed `seed` greedily with its
/// observations recorded (for GIFs). It is the same episode an evaluation
/// plays on that seed: the policy's answer for an observation does not
/// depend on the other rows of its batch.
pub fn record_episode(
    policy: &GreedyPolicy,
    env: &EnvConfig,
    seed: u64,
) -> Result<Episode, RunError> {
    let mut vec_env = VecEnv::new(env.clone(), 1, 1)?;
    let mut episodes = run_episodes(
        &mut vec_env,
        &[seed],
        true,
        batched(policy, env.obs_size),
        |_, _| {},
    )?;
    Ok(episodes.remove(0))
}

/// The batched callback [`run_episodes`] calls: one actor forward for all
/// playing environments. The observations are stacked `[n, C, H, H]` with
/// the channels C of their view (every environment of a vector shares it:
/// 2 top-down, 5 side).
pub fn batched(
    policy: &GreedyPolicy,
    obs_size: usize,
) -> impl FnMut(&PolicyInput<'_>) -> Result<Vec<Action>, SimError> + '_ {
    let mut stacked = Vec::new();
    move |input| {
        let n = input.obs.len();
        Observation::stack(input.obs.iter().copied(), &mut stacked);
        let actions = policy
            .act_slices(&stacked, n, obs_size)
            .map_err(|e| SimError::Policy(e.to_string()))?;
        actions
            .chunks(crate::nets::ACTION_DIM)
            .map(Action::from_slice)
            .collect()
    }
}

/// The simulator configuration of a run's `[env]` section (the simulator's
/// defaults for what the section does not set: sub-steps, solver iterations).
pub fn sim_env_config(env: &EnvSection) -> EnvConfig {
    EnvConfig {
        task: env.task,
        obs_size: env.obs_size,
        drot: env.drot as f32,
        max_steps: env.max_steps.min(u32::MAX as usize) as u32,
        finger_model: env.finger_model,
        view: env.view,
        ..EnvConfig::for_task(env.task)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algos::Agent;
    use crate::config::AlgoKind;
    use crate::testutil::tiny_config;
    use burn::tensor::Device;
    use equirl_sim::{FingerModel, TaskKind};

    fn tiny_policy(seed: u64) -> (RunConfig, GreedyPolicy) {
        let cfg = tiny_config(AlgoKind::Cql, &[&format!("seed={seed}")]);
        let agent = Agent::new(&cfg, &Device::flex()).unwrap();
        (cfg, agent.policy())
    }

    /// Same settings → the same numbers; per-episode figures add up; the
    /// result is the same whichever slot plays an episode, and a recorded
    /// replay of one seed is the episode the evaluation scored.
    #[test]
    fn evaluation_is_deterministic_and_consistent() {
        let (cfg, policy) = tiny_policy(3);
        let env = sim_env_config(&cfg.env);
        let settings = EvalSettings {
            episodes: 3,
            seed_base: 500,
            envs: 2,
            threads: 2,
            gamma: 0.99,
        };
        let mut calls = Vec::new();
        let a = evaluate(&policy, &env, &settings, |d, t| calls.push((d, t))).unwrap();
        assert_eq!(calls, [(1, 3), (2, 3), (3, 3)]);
        let b = evaluate(&policy, &env, &settings, |_, _| {}).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.returns.len(), 3);
        for ((&r, &len), &success) in a.returns.iter().zip(&a.lengths).zip(&a.successes) {
            let expected = if success {
                0.99f64.powi(len as i32 - 1)
            } else {
                0.0
            };
            assert!((r - expected).abs() < 1e-12, "{r} vs {expected}");
            assert!(len >= 1 && len <= cfg.env.max_steps);
            assert!(success || len == cfg.env.max_steps);
        }
        let mean = a.returns.iter().sum::<f64>() / 3.0;
        assert!((a.mean_return - mean).abs() < 1e-15);

        // One env, one thread: every episode played by slot 0, in turn.
        let serial = EvalSettings {
            envs: 1,
            threads: 1,
            ..settings
        };
        let c = evaluate(&policy, &env, &serial, |_, _| {}).unwrap();
        assert_eq!(a, c);
        let replay = record_episode(&policy, &env, 501).unwrap();
        assert_eq!(replay.len(), a.lengths[1]);
        assert_eq!(replay.observations.len(), replay.len() + 1);
        assert_eq!(replay.discounted_return(0.99), a.returns[1]);
    }

    #[test]
    fn config_sections_map_onto_the_simulator() {
        let mut cfg = tiny_config(AlgoKind::Bc, &["env.task=drawer_opening"]);
        cfg.env.finger_model = FingerModel::Kinematic;
        let env = sim_env_config(&cfg.env);
        assert_eq!(env.task, TaskKind::DrawerOpening);
        assert_eq!(env.obs_size, 32);
        assert_eq!(env.max_steps, 50);
        assert_eq!(env.finger_model, FingerModel::Kinematic);
        assert!((f64::from(env.drot) - std::f64::consts::FRAC_PI_8).abs() < 1e-7);
        let e = Evaluator::new(
            env,
            EvalSettings {
                episodes: 0,
                seed_base: 0,
                envs: 1,
                threads: 1,
                gamma: 0.99,
            },
        )
        .err()
        .unwrap();
        assert!(e.to_string().contains("0 episodes: expected 1 to"), "{e}");
    }
}
