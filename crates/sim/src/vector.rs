//! [`VecEnv`]: N environments stepped in parallel on a thread pool, with Gymnasium's
//! SAME_STEP auto-reset, and [`run_episodes`], which plays exactly one episode per seed.
//!
//! Each environment owns its generator and physics, and every cross-env decision (which
//! seed an auto-reset gets, which slot plays which episode) is taken in slot order on the
//! calling thread, so results do not depend on the number of threads.

use rayon::prelude::*;

use crate::SimError;
use crate::env::{Env, EnvConfig, Info};
use crate::spaces::{Action, Observation};

/// Applies `f` to every environment and its item, in parallel on `pool` — or on the calling
/// thread when the pool has one thread, where handing the work over and waiting for it would
/// only add two thread switches per call. Each environment is independent, so the results
/// are the same either way.
fn for_each_env<T, R, F>(pool: &rayon::ThreadPool, envs: &mut [Env], items: &[T], f: F) -> Vec<R>
where
    T: Sync,
    R: Send,
    F: Fn(&mut Env, &T) -> R + Sync + Send,
{
    if pool.current_num_threads() == 1 {
        envs.iter_mut()
            .zip(items)
            .map(|(env, item)| f(env, item))
            .collect()
    } else {
        pool.install(|| {
            envs.par_iter_mut()
                .zip(items.par_iter())
                .map(|(env, item)| f(env, item))
                .collect()
        })
    }
}

/// Resets the environments whose entry in `seeds` is set, as [`for_each_env`] does, and
/// hands nothing to the pool when none is.
fn reset_where(
    pool: &rayon::ThreadPool,
    envs: &mut [Env],
    seeds: &[Option<u64>],
) -> Vec<Option<(Observation, Info)>> {
    if seeds.iter().all(Option::is_none) {
        return vec![None; seeds.len()];
    }
    for_each_env(pool, envs, seeds, |env, seed| {
        seed.map(|s| env.reset(Some(s)))
    })
}

/// The batched result of one [`VecEnv::step`].
#[derive(Debug, Clone, PartialEq)]
pub struct VecStep {
    /// Per env: the observation after the step, or the reset observation where the episode
    /// ended (SAME_STEP auto-reset).
    pub obs: Vec<Observation>,
    /// Per env reward.
    pub rewards: Vec<f32>,
    /// Per env: the episode ended by success.
    pub terminated: Vec<bool>,
    /// Per env: the episode hit the time limit.
    pub truncated: Vec<bool>,
    /// Per env info (of the new episode where one was reset).
    pub infos: Vec<Info>,
    /// Per env: the last observation of the episode that ended in this step.
    pub final_obs: Vec<Option<Observation>>,
    /// Per env: the last info of the episode that ended in this step.
    pub final_info: Vec<Option<Info>>,
}

/// Observations stacked as `N × C × H × H` (docs/conventions.md layout; `C` =
/// [`Observation::channels`]: 2 top-down, 5 side view).
///
/// # Panics
/// If the observations differ in size or view.
pub fn stack_observations(obs: &[Observation]) -> Vec<f32> {
    let Some(first) = obs.first() else {
        return Vec::new();
    };
    let per = first.channels() * first.size * first.size;
    let mut out = vec![0.0; per * obs.len()];
    for (o, chunk) in obs.iter().zip(out.chunks_mut(per)) {
        o.write_channels(chunk);
    }
    out
}

/// N environments of one configuration.
///
/// # Example
/// ```
/// use equirl_sim::{Action, EnvConfig, TaskKind, VecEnv};
/// let config = EnvConfig { obs_size: 32, ..EnvConfig::for_task(TaskKind::BlockInBowl) };
/// let mut envs = VecEnv::new(config, 3, 2)?;
/// let (obs, _) = envs.reset(10);
/// assert_eq!(obs.len(), 3);
/// let step = envs.step(&vec![Action::default(); 3])?;
/// assert_eq!(step.rewards.len(), 3);
/// # Ok::<(), equirl_sim::SimError>(())
/// ```
pub struct VecEnv {
    envs: Vec<Env>,
    pool: rayon::ThreadPool,
    base_seed: u64,
    next_episode: u64,
}

impl VecEnv {
    /// `num_envs` environments stepped on `threads` threads (0: one per core).
    pub fn new(config: EnvConfig, num_envs: usize, threads: usize) -> Result<Self, SimError> {
        if num_envs == 0 {
            return Err(SimError::InvalidConfig {
                field: "num_envs",
                value: "0".into(),
                expected: "at least 1 environment",
            });
        }
        crate::limits::check_threads(threads)?;
        let envs = (0..num_envs)
            .map(|_| Env::new(config.clone()))
            .collect::<Result<Vec<_>, _>>()?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| SimError::InvalidConfig {
                field: "threads",
                value: format!("{threads} ({e})"),
                expected: "a thread count the system can start",
            })?;
        Ok(Self {
            envs,
            pool,
            base_seed: 0,
            next_episode: 0,
        })
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Always false: a `VecEnv` holds at least one environment.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Threads in the pool.
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// Read access to the environments (planners need privileged state).
    pub fn envs(&self) -> &[Env] {
        &self.envs
    }

    /// Resets every env: env `k` plays episode `k` with seed `base_seed + k`; later
    /// auto-resets take the next episode numbers in slot order.
    pub fn reset(&mut self, base_seed: u64) -> (Vec<Observation>, Vec<Info>) {
        self.base_seed = base_seed;
        self.next_episode = self.envs.len() as u64;
        let seeds: Vec<u64> = (0..self.envs.len() as u64)
            .map(|k| base_seed.wrapping_add(k))
            .collect();
        for_each_env(&self.pool, &mut self.envs, &seeds, |env, &s| {
            env.reset(Some(s))
        })
        .into_iter()
        .unzip()
    }

    /// Steps every env with its action; a finished env is reset at once (SAME_STEP) with
    /// the next episode's seed, and reports the finished episode in `final_obs`/`final_info`.
    pub fn step(&mut self, actions: &[Action]) -> Result<VecStep, SimError> {
        if actions.len() != self.envs.len() {
            return Err(SimError::BatchSize {
                what: "actions",
                got: actions.len(),
                expected: self.envs.len(),
            });
        }
        let steps = for_each_env(&self.pool, &mut self.envs, actions, |env, a| env.step(a))
            .into_iter()
            .collect::<Result<Vec<_>, _>>()?;
        // Seeds for the envs that finished, in slot order.
        let mut reset_seeds = vec![None; steps.len()];
        for (k, s) in steps.iter().enumerate() {
            if s.terminated || s.truncated {
                reset_seeds[k] = Some(self.base_seed.wrapping_add(self.next_episode));
                self.next_episode += 1;
            }
        }
        let resets = reset_where(&self.pool, &mut self.envs, &reset_seeds);
        let n = steps.len();
        let mut out = VecStep {
            obs: Vec::with_capacity(n),
            rewards: Vec::with_capacity(n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            infos: Vec::with_capacity(n),
            final_obs: Vec::with_capacity(n),
            final_info: Vec::with_capacity(n),
        };
        for (s, reset) in steps.into_iter().zip(resets) {
            out.rewards.push(s.reward);
            out.terminated.push(s.terminated);
            out.truncated.push(s.truncated);
            match reset {
                Some((obs, info)) => {
                    out.final_obs.push(Some(s.obs));
                    out.final_info.push(Some(s.info));
                    out.obs.push(obs);
                    out.infos.push(info);
                }
                None => {
                    out.final_obs.push(None);
                    out.final_info.push(None);
                    out.obs.push(s.obs);
                    out.infos.push(s.info);
                }
            }
        }
        Ok(out)
    }
}

/// One finished episode as played by [`run_episodes`].
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// The reset seed.
    pub seed: u64,
    /// Observations `o_0 … o_T` (the final one included), empty unless recorded.
    pub observations: Vec<Observation>,
    /// Actions `a_0 … a_{T−1}`.
    pub actions: Vec<Action>,
    /// Rewards `r_0 … r_{T−1}`.
    pub rewards: Vec<f32>,
    /// Infos after reset and after each step (`T + 1` entries).
    pub infos: Vec<Info>,
    /// The episode ended by success.
    pub terminated: bool,
    /// The episode ended by the time limit.
    pub truncated: bool,
}

impl Episode {
    /// Number of steps T.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// True for an episode of no steps (never produced by [`run_episodes`]).
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Discounted return Σ γ^t r_t.
    pub fn discounted_return(&self, gamma: f64) -> f64 {
        self.rewards
            .iter()
            .rev()
            .fold(0.0, |acc, &r| r as f64 + gamma * acc)
    }
}

/// What [`run_episodes`] hands the policy each step: the slots that are playing, their
/// environments and current observations, in slot order.
pub struct PolicyInput<'a> {
    /// Slot index of each row.
    pub slots: &'a [usize],
    /// Index into the seed list of the episode each row plays.
    pub episodes: &'a [usize],
    /// The environments (privileged state for planners).
    pub envs: Vec<&'a Env>,
    /// Current observations.
    pub obs: Vec<&'a Observation>,
}

/// Plays exactly one episode per seed across `vec_env`'s slots and returns them in seed
/// order. Free slots take the next seed in slot order, so which slot plays an episode never
/// changes its result. `policy` gets every playing slot at once (batched inference lives
/// upstream) and returns one action per row; `progress(done, total)` is called as episodes
/// finish. Observations are stored only when `record_observations` is set.
pub fn run_episodes<P, G>(
    vec_env: &mut VecEnv,
    seeds: &[u64],
    record_observations: bool,
    mut policy: P,
    mut progress: G,
) -> Result<Vec<Episode>, SimError>
where
    P: FnMut(&PolicyInput<'_>) -> Result<Vec<Action>, SimError>,
    G: FnMut(usize, usize),
{
    let n_slots = vec_env.len();
    let mut episodes: Vec<Option<Episode>> = vec![None; seeds.len()];
    let mut playing: Vec<Option<(usize, Episode, Observation)>> =
        (0..n_slots).map(|_| None).collect();
    let mut next = 0usize;
    let mut done = 0usize;
    let pool = &vec_env.pool;
    let envs = &mut vec_env.envs;
    loop {
        // Fill free slots in slot order.
        let mut to_reset = vec![None; n_slots];
        for (k, slot) in playing.iter().enumerate() {
            if slot.is_none() && next < seeds.len() {
                to_reset[k] = Some(next);
                next += 1;
            }
        }
        let reset_seeds: Vec<Option<u64>> = to_reset.iter().map(|e| e.map(|e| seeds[e])).collect();
        let resets = reset_where(pool, envs, &reset_seeds);
        for (k, r) in resets.into_iter().enumerate() {
            if let (Some((obs, info)), Some(e)) = (r, to_reset[k]) {
                let mut ep = Episode {
                    seed: seeds[e],
                    observations: Vec::new(),
                    actions: Vec::new(),
                    rewards: Vec::new(),
                    infos: vec![info],
                    terminated: false,
                    truncated: false,
                };
                if record_observations {
                    ep.observations.push(obs.clone());
                }
                playing[k] = Some((e, ep, obs));
            }
        }
        let slots: Vec<usize> = (0..n_slots).filter(|&k| playing[k].is_some()).collect();
        if slots.is_empty() {
            break;
        }
        let actions = {
            let input = PolicyInput {
                slots: &slots,
                episodes: &slots
                    .iter()
                    .map(|&k| playing[k].as_ref().map_or(0, |p| p.0))
                    .collect::<Vec<_>>(),
                envs: slots.iter().map(|&k| &envs[k]).collect(),
                obs: slots
                    .iter()
                    .map(|&k| &playing[k].as_ref().expect("playing slot").2)
                    .collect(),
            };
            policy(&input)?
        };
        if actions.len() != slots.len() {
            return Err(SimError::BatchSize {
                what: "policy actions",
                got: actions.len(),
                expected: slots.len(),
            });
        }
        let mut slot_action = vec![None; n_slots];
        for (&k, a) in slots.iter().zip(actions) {
            slot_action[k] = Some(a);
        }
        let steps = for_each_env(pool, envs, &slot_action, |env, a| {
            a.as_ref().map(|a| env.step(a))
        });
        for (k, s) in steps.into_iter().enumerate() {
            let Some(s) = s else { continue };
            let s = s?;
            let (e, mut ep, _) = playing[k].take().expect("stepped slot is playing");
            ep.actions
                .push(slot_action[k].expect("stepped slot has an action"));
            ep.rewards.push(s.reward);
            ep.infos.push(s.info);
            if record_observations {
                ep.observations.push(s.obs.clone());
            }
            if s.terminated || s.truncated {
                ep.terminated = s.terminated;
                ep.truncated = s.truncated;
                episodes[e] = Some(ep);
                done += 1;
                progress(done, seeds.len());
            } else {
                playing[k] = Some((e, ep, s.obs));
            }
        }
    }
    Ok(episodes
        .into_iter()
        .map(|e| e.expect("every seed played"))
        .collect())
}

/// A policy for [`run_episodes`] that runs one [`crate::ExpertPlanner`] per slot.
pub fn expert_policy(
    config: &EnvConfig,
    num_slots: usize,
) -> impl FnMut(&PolicyInput<'_>) -> Result<Vec<Action>, SimError> + use<> {
    let mut planners: Vec<_> = (0..num_slots)
        .map(|_| crate::ExpertPlanner::new(config.task, config.drot))
        .collect();
    move |input| {
        Ok(input
            .slots
            .iter()
            .zip(&input.envs)
            .map(|(&k, env)| planners[k].act(env))
            .collect())
    }
}
