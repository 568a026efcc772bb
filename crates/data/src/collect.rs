//! Recording datasets from the simulator: episodes played across the sim's
//! parallel environments by any batched policy (the scripted expert here;
//! the agents crate passes its greedy SACfD policy for sub-optimal data).
//!
//! Episode `i` is reset with seed `seed + i` whatever env slot plays it
//! (docs/conventions.md), so a dataset depends on the seed only, not on the
//! thread count.
//!
//! Two protocols decide which steps of those episodes a dataset of N
//! episodes keeps ([`Protocol`], SPEC §5): N whole episodes, or the paper
//! authors' lock-step collection, in which [`AUTHORS_ENVS`] environments step
//! together with auto-reset and every transition is kept until N episodes
//! have finished. The second is computed on a virtual timeline
//! ([`lock_step_plan`]) from whole episodes played as usual, so it too
//! depends on the seed only.
//!
//! The environment's view ([`EnvConfig::view`]) decides what is recorded:
//! top-down heightmaps, or side-view RGB-D frames. The policy acts on the
//! state the same way whatever the camera (the scripted expert never looks
//! at the observation), so the two views of a seed hold the same actions.

use std::fmt;
use std::str::FromStr;

use equirl_sim::{Action, EnvConfig, PolicyInput, SimError, VecEnv, expert_policy, run_episodes};
use serde::{Deserialize, Serialize};

use crate::dataset::{Dataset, DatasetMeta};
use crate::episode::{Episode, Frame};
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

/// Environments the paper authors' collect script steps in lock step.
pub const AUTHORS_ENVS: usize = 5;

/// Which steps a dataset of N episodes ([`Limit::Episodes`]) keeps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// Exactly N whole episodes, seeds `seed..seed + N` (also what a
    /// [`Limit::Transitions`] budget plays, cutting only its last episode).
    #[default]
    WholeEpisodes,
    /// The paper authors' collect script: [`AUTHORS_ENVS`] environments step
    /// in lock step with auto-reset, every transition of every environment
    /// is kept, and collection stops at the first step at which N episodes
    /// have finished in total. The episodes still running then are kept up
    /// to that step, marked truncated (cause [`crate::Truncation::Budget`]):
    /// "1 demo" is one finished episode plus the partial episodes of the
    /// other four (whole too if they finished on the same step).
    Authors,
}

impl Protocol {
    /// Both protocols.
    pub const ALL: [Self; 2] = [Self::WholeEpisodes, Self::Authors];

    /// The command-line name: `whole-episodes` or `authors`.
    pub fn cli_name(self) -> &'static str {
        match self {
            Self::WholeEpisodes => "whole-episodes",
            Self::Authors => "authors",
        }
    }

    /// The name in spec and metadata files: `whole_episodes` or `authors`.
    pub fn name(self) -> &'static str {
        match self {
            Self::WholeEpisodes => "whole_episodes",
            Self::Authors => "authors",
        }
    }
}

impl fmt::Display for Protocol {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.cli_name())
    }
}

impl FromStr for Protocol {
    type Err = DataError;

    /// Accepts the command-line (`whole-episodes`) and file (`whole_episodes`) spellings.
    fn from_str(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|p| s == p.cli_name() || s == p.name())
            .ok_or_else(|| {
                DataError::Usage(format!(
                    "unknown collection protocol {s:?}: expected whole-episodes or authors"
                ))
            })
    }
}

/// How a dataset's episodes were collected, as its metadata records it
/// (`"collection"` under `equirl` in `metadata.json`; datasets written
/// before it was recorded read as [`Collection::WholeEpisodes`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(tag = "protocol", rename_all = "snake_case", deny_unknown_fields)]
pub enum Collection {
    /// [`Protocol::WholeEpisodes`]: whole episodes in seed order (a
    /// transition budget cuts the last one).
    #[default]
    WholeEpisodes,
    /// [`Protocol::Authors`]: `envs` environments in lock step with
    /// auto-reset, stopped at the first step at which `until_finished`
    /// episodes had finished in total.
    Authors {
        /// Environments stepped together.
        envs: usize,
        /// N, the number of finished episodes that stopped the collection
        /// (the dataset's nominal number of demos).
        until_finished: usize,
    },
}

impl Collection {
    /// What collecting `limit` with `protocol` records.
    ///
    /// # Errors
    /// [`DataError::Usage`] for [`Protocol::Authors`] with a transition budget.
    pub fn of(protocol: Protocol, limit: Limit) -> Result<Self> {
        match (protocol, limit) {
            (Protocol::WholeEpisodes, _) => Ok(Self::WholeEpisodes),
            (Protocol::Authors, Limit::Episodes(n)) => Ok(Self::Authors {
                envs: AUTHORS_ENVS,
                until_finished: n,
            }),
            (Protocol::Authors, Limit::Transitions(m)) => Err(DataError::Usage(format!(
                "the authors' protocol stops after a number of finished episodes, not at a \
                 transition budget ({m} transitions); collect episodes, or whole episodes up \
                 to the budget"
            ))),
        }
    }

    /// The protocol it records.
    pub fn protocol(self) -> Protocol {
        match self {
            Self::WholeEpisodes => Protocol::WholeEpisodes,
            Self::Authors { .. } => Protocol::Authors,
        }
    }
}

impl fmt::Display for Collection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::WholeEpisodes => f.write_str("whole episodes"),
            Self::Authors {
                envs,
                until_finished,
            } => write!(
                f,
                "authors' ({envs} lock-step environments with auto-reset, stopped when \
                 {until_finished} episode{} had finished)",
                if *until_finished == 1 { "" } else { "s" }
            ),
        }
    }
}

/// The authors' lock-step collection on a virtual timeline (see
/// [`lock_step_plan`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LockStepPlan {
    /// T_stop: the 0-based step at which the N-th episode finished.
    pub stop_step: usize,
    /// Step at which episode `i` (seed `seed + i`) started, for each kept episode.
    pub starts: Vec<usize>,
    /// Steps kept of episode `i`: all of them if it finished by T_stop, else
    /// its first `T_stop − start + 1`. The kept episodes are a prefix of the
    /// seeds.
    pub keep: Vec<usize>,
}

/// Lays out episodes of the given lengths (`lengths[i]` transitions for
/// seed `seed + i`) on `envs` environments stepping in lock step with
/// auto-reset, and stops at the first step at which `finished` episodes
/// have ended in total.
///
/// Env slots `0..envs` start episodes `0..envs` at step 0; a slot whose
/// episode's last step is `t` starts the next unused episode at step
/// `t + 1` (slots freed on the same step take them in slot order). An
/// episode ending after T_stop is kept up to T_stop; episodes starting
/// after it are not kept. At most `finished + envs − 1` episodes ever
/// start by T_stop, so that many lengths are needed.
///
/// # Errors
/// [`DataError::Usage`] for zero `envs` or `finished`, an episode of length
/// 0, or fewer than `finished + envs − 1` lengths.
pub fn lock_step_plan(lengths: &[usize], envs: usize, finished: usize) -> Result<LockStepPlan> {
    if envs == 0 || finished == 0 {
        return Err(DataError::Usage(format!(
            "a lock-step collection needs at least one environment and one episode to finish \
             ({envs} environments, {finished} episodes)"
        )));
    }
    let needed = finished + envs - 1;
    if lengths.len() < needed {
        return Err(DataError::Usage(format!(
            "{} episode lengths for {envs} lock-step environments until {finished} finish; \
             {needed} are needed",
            lengths.len()
        )));
    }
    if let Some(i) = lengths.iter().position(|&l| l == 0) {
        return Err(DataError::Usage(format!(
            "episode {i} has no steps; every episode has at least one"
        )));
    }
    let lengths = &lengths[..needed];
    // The step at which each slot is next free; the earliest free slot
    // (lowest index among equals) takes the next episode.
    let mut free = vec![0usize; envs];
    let mut starts = Vec::with_capacity(needed);
    for &len in lengths {
        let (slot, &at) = free
            .iter()
            .enumerate()
            .min_by_key(|&(k, &t)| (t, k))
            .expect("envs > 0");
        starts.push(at);
        free[slot] = at + len;
    }
    let mut ends: Vec<usize> = starts.iter().zip(lengths).map(|(s, l)| s + l - 1).collect();
    ends.sort_unstable();
    // Episodes past the first `needed` start after `finished` others ended,
    // so end after this step too.
    let stop_step = ends[finished - 1];
    let kept = starts.iter().take_while(|&&s| s <= stop_step).count();
    let keep = starts[..kept]
        .iter()
        .zip(lengths)
        .map(|(&s, &l)| l.min(stop_step - s + 1))
        .collect();
    starts.truncate(kept);
    Ok(LockStepPlan {
        stop_step,
        starts,
        keep,
    })
}

/// What to collect and how.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectConfig {
    /// The simulator configuration (task, observation size, view, drot, …).
    pub env: EnvConfig,
    /// Episodes or transitions to record.
    pub limit: Limit,
    /// Which steps of N episodes to keep ([`Protocol::Authors`] only with
    /// [`Limit::Episodes`]).
    pub protocol: Protocol,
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
/// [`Limit::Transitions`]) as they are recorded; with [`Protocol::Authors`]
/// the episodes played, of N + 4 (a few of the last may then be dropped).
///
/// # Errors
/// [`DataError::Usage`] for a zero limit or thread count, or
/// [`Protocol::Authors`] with a transition budget; [`DataError::Sim`]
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
    if matches!(config.limit, Limit::Episodes(0) | Limit::Transitions(0)) {
        return Err(DataError::Usage(
            "nothing to collect: the limit is 0".into(),
        ));
    }
    config.check()?;
    let collection = Collection::of(config.protocol, config.limit)?;
    // No more environments than episodes to play.
    let slots = match (collection, config.limit) {
        (Collection::Authors { envs, .. }, Limit::Episodes(n)) => config.threads.min(n + envs - 1),
        (_, Limit::Episodes(n)) => config.threads.min(n),
        (_, Limit::Transitions(_)) => config.threads,
    };
    let mut vec_env = VecEnv::new(config.env.clone(), slots, config.threads)?;
    let obs_size = config.env.obs_size;
    let mut episodes = Vec::new();
    match (config.limit, collection) {
        (Limit::Episodes(n), Collection::Authors { envs, .. }) => {
            // Play every episode that can start before N have finished, then
            // keep what the lock-step timeline keeps of each.
            let seeds: Vec<u64> = (0..(n + envs - 1) as u64)
                .map(|i| config.seed.wrapping_add(i))
                .collect();
            let played = run_episodes(&mut vec_env, &seeds, true, &mut policy, &mut progress)?;
            let lengths: Vec<usize> = played.iter().map(equirl_sim::Episode::len).collect();
            let plan = lock_step_plan(&lengths, envs, n)?;
            for (ep, &keep) in played.iter().zip(&plan.keep) {
                episodes.push(from_sim(ep, obs_size, Some(keep))?);
            }
        }
        (Limit::Episodes(n), Collection::WholeEpisodes) => {
            let seeds: Vec<u64> = (0..n as u64).map(|i| config.seed.wrapping_add(i)).collect();
            let played = run_episodes(&mut vec_env, &seeds, true, &mut policy, &mut progress)?;
            for ep in &played {
                episodes.push(from_sim(ep, obs_size, None)?);
            }
        }
        (Limit::Transitions(budget), _) => {
            // Play one episode per slot at a time, in seed order, until the
            // budget is met; episodes past it are discarded unplayed or cut.
            let mut recorded = 0usize;
            let mut next_seed = config.seed;
            while recorded < budget {
                let seeds: Vec<u64> = (0..slots as u64)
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
        view: config.env.view,
        policy: policy_name.into(),
        seed: config.seed,
        env_config: serde_json::to_value(&config.env)
            .map_err(|e| DataError::Usage(format!("cannot serialise the simulator config: {e}")))?,
        description: config.description.clone(),
        provenance: serde_json::Value::Null,
        collection,
    };
    Dataset::new(meta, episodes)
}

impl CollectConfig {
    /// Refuses, before any environment is built, a collection whose recorded
    /// observations could not fit in memory — counting each episode as one
    /// step (a lower bound: what is refused surely fails) — and thread
    /// counts beyond [`equirl_sim::limits::max_threads`]. [`collect`] checks
    /// this first; a caller may check it before creating any output.
    ///
    /// # Errors
    /// [`DataError::Usage`] naming the limit.
    pub fn check(&self) -> Result<()> {
        check_collection_fits(self)
    }
}

fn check_collection_fits(config: &CollectConfig) -> Result<()> {
    let too_large = |e: SimError| DataError::Usage(e.to_string());
    equirl_sim::limits::check_threads(config.threads).map_err(too_large)?;
    let frame =
        (config.env.view.channels() * config.env.obs_size * config.env.obs_size * 4) as u128;
    let (what, steps) = match config.limit {
        Limit::Episodes(n) => (format!("{n} episodes"), n as u128 + AUTHORS_ENVS as u128),
        Limit::Transitions(m) => (format!("{m} transitions"), m as u128),
    };
    equirl_sim::limits::check_memory(
        &format!("collecting {what} (their observations and next observations, at least)"),
        steps * 2 * frame,
    )
    .map_err(too_large)
}

/// Converts one simulator episode (played with observations recorded) into
/// a validated [`Episode`] of the observations' view, keeping its first
/// `keep` steps when given (a budget cut). Actions are stored as the
/// environment executed them: the simulator clamps finite out-of-range
/// components to [-1, 1].
///
/// # Errors
/// [`DataError::Episode`] (naming the episode's seed) if the episode has no
/// observations recorded or breaks an invariant; [`DataError::Sim`] for a
/// non-finite action.
pub fn from_sim(ep: &equirl_sim::Episode, obs_size: usize, keep: Option<usize>) -> Result<Episode> {
    convert(ep, obs_size, keep).map_err(|e| match e {
        DataError::Episode(problem) => {
            DataError::Episode(format!("episode of seed {}: {problem}", ep.seed))
        }
        other => other,
    })
}

fn convert(ep: &equirl_sim::Episode, obs_size: usize, keep: Option<usize>) -> Result<Episode> {
    if ep.observations.len() != ep.len() + 1 {
        return Err(DataError::Episode(format!(
            "the simulator episode has {} observations for {} actions; record observations",
            ep.observations.len(),
            ep.len()
        )));
    }
    let steps = keep.unwrap_or(ep.len()).min(ep.len());
    let o0 = &ep.observations[0];
    let mut b = Episode::builder_from(obs_size, Frame::from(o0))?;
    for t in 0..steps {
        let last = t + 1 == ep.len();
        b.push_frame(
            ep.actions[t].clamped()?,
            ep.rewards[t],
            last && ep.terminated,
            last && ep.truncated,
            Frame::from(&ep.observations[t + 1]),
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
