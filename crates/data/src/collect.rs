//! Recording datasets from the simulator: episodes played across the sim's
//! parallel environments by any batched policy (the scripted expert here;
//! the agents crate passes its greedy SACfD policy for sub-optimal data).
//!
//! Episode `i` is reset with seed `seed + i` whatever env slot plays it
//! (docs/conventions.md), so a dataset depends on the seed only, not on the
//! thread count.

use equirl_sim::{Action, EnvConfig, PolicyInput, SimError, VecEnv, expert_policy, run_episodes};

use crate::dataset::{Dataset, DatasetMeta};
use crate::episode::Episode;
use crate::error::{DataError, Result};

/// How much to record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Limit {
    /// Exactly this many whole episodes.
    Episodes(usize),
    /// Exactly this many transitions: whole episodes in seed order, the last
    /// one cut at the budget (marked truncated, cause
    /// [`crate::Truncation::Budget`]) unless it ends there by itself.
    Transitions(usize),
}

/// What to collect and how.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectConfig {
    /// The simulator configuration (task, observation size, drot, …).
    pub env: EnvConfig,
    /// Episodes or transitions to record.
    pub limit: Limit,
    /// Base seed: episode `i` is reset with `seed + i`.
    pub seed: u64,
    /// Parallel environments, one per worker thread (at least 1).
    pub threads: usize,
    /// Minari dataset id; `None` gives [`DatasetMeta::default_id`].
    pub dataset_id: Option<String>,
    /// Free-text description stored with the dataset.
    pub description: String,
}

/// Records expert episodes (`policy` = "expert").
///
/// `progress(done, total)` counts episodes (or transitions, for
/// [`Limit::Transitions`]) as they are recorded.
///
/// # Errors
/// [`DataError::Usage`] for a zero limit or thread count, [`DataError::Sim`]
/// if the simulator fails, [`DataError::Episode`] if a recorded episode
/// breaks an invariant.
pub fn collect_expert(
    config: &CollectConfig,
    progress: impl FnMut(usize, usize),
) -> Result<Dataset> {
    let slots = config.threads.max(1);
    collect(
        config,
        "expert",
        expert_policy(&config.env, slots),
        progress,
    )
}

/// Records episodes of `policy` (named `policy_name` in the metadata), a
/// batched callback as the simulator's [`run_episodes`] takes it.
///
/// # Errors
/// As [`collect_expert`].
pub fn collect<P>(
    config: &CollectConfig,
    policy_name: &str,
    mut policy: P,
    mut progress: impl FnMut(usize, usize),
) -> Result<Dataset>
where
    P: FnMut(&PolicyInput<'_>) -> Result<Vec<Action>, SimError>,
{
    if config.threads == 0 {
        return Err(DataError::Usage(
            "collection needs at least one thread".into(),
        ));
    }
    // No more environments than episodes to play.
    let envs = match config.limit {
        Limit::Episodes(n) => config.threads.min(n.max(1)),
        Limit::Transitions(_) => config.threads,
    };
    let mut vec_env = VecEnv::new(config.env.clone(), envs, config.threads)?;
    let obs_size = config.env.obs_size;
    let mut episodes = Vec::new();
    match config.limit {
        Limit::Episodes(0) | Limit::Transitions(0) => {
            return Err(DataError::Usage(
                "nothing to collect: the limit is 0".into(),
            ));
        }
        Limit::Episodes(n) => {
            let seeds: Vec<u64> = (0..n as u64).map(|i| config.seed.wrapping_add(i)).collect();
            let played = run_episodes(&mut vec_env, &seeds, true, &mut policy, &mut progress)?;
            for ep in &played {
                episodes.push(from_sim(ep, obs_size, None)?);
            }
        }
        Limit::Transitions(budget) => {
            // Play one episode per slot at a time, in seed order, until the
            // budget is met; episodes past it are discarded unplayed or cut.
            let mut recorded = 0usize;
            let mut next_seed = config.seed;
            while recorded < budget {
                let seeds: Vec<u64> = (0..envs as u64)
                    .map(|i| next_seed.wrapping_add(i))
                    .collect();
                next_seed = next_seed.wrapping_add(seeds.len() as u64);
                let played = run_episodes(&mut vec_env, &seeds, true, &mut policy, |_, _| {})?;
                for ep in &played {
                    if recorded >= budget {
                        break;
                    }
                    let keep = (budget - recorded).min(ep.len());
                    episodes.push(from_sim(ep, obs_size, Some(keep))?);
                    recorded += keep;
                }
                progress(recorded, budget);
            }
        }
    }
    let meta = DatasetMeta {
        dataset_id: config
            .dataset_id
            .clone()
            .unwrap_or_else(|| DatasetMeta::default_id(config.env.task, policy_name)),
        task: config.env.task,
        obs_size,
        policy: policy_name.into(),
        seed: config.seed,
        env_config: serde_json::to_value(&config.env)
            .map_err(|e| DataError::Usage(format!("cannot serialise the simulator config: {e}")))?,
        description: config.description.clone(),
        provenance: serde_json::Value::Null,
    };
    Dataset::new(meta, episodes)
}

/// Converts one simulator episode (played with observations recorded) into
/// a validated [`Episode`], keeping its first `keep` steps when given (a
/// budget cut). Actions are stored as the environment executed them: the
/// simulator clamps finite out-of-range components to [-1, 1].
///
/// # Errors
/// [`DataError::Episode`] if the episode has no observations recorded or
/// breaks an invariant; [`DataError::Sim`] for a non-finite action.
pub fn from_sim(ep: &equirl_sim::Episode, obs_size: usize, keep: Option<usize>) -> Result<Episode> {
    if ep.observations.len() != ep.len() + 1 {
        return Err(DataError::Episode(format!(
            "simulator episode (seed {}) has {} observations for {} actions; record observations",
            ep.seed,
            ep.observations.len(),
            ep.len()
        )));
    }
    let steps = keep.unwrap_or(ep.len()).min(ep.len());
    let o0 = &ep.observations[0];
    let mut b = Episode::builder(obs_size, &o0.depth, o0.holding)?;
    for t in 0..steps {
        let last = t + 1 == ep.len();
        let next = &ep.observations[t + 1];
        b.push(
            ep.actions[t].clamped()?,
            ep.rewards[t],
            last && ep.terminated,
            last && ep.truncated,
            &next.depth,
            next.holding,
        )?;
    }
    if steps < ep.len() {
        b.cut(Some(ep.seed))
    } else {
        b.finish(Some(ep.seed))
    }
}

#[cfg(test)]
mod tests;
