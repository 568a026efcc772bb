//! The online loop of SAC / SACfD (SPEC §4–5): parallel environments, a
//! replay buffer seeded with expert episodes, one update per vector step,
//! greedy evaluation every K environment steps, an optional return threshold
//! to stop at, checkpoints with exact resume.
//!
//! It mirrors the offline loop ([`super::offline`]) and shares its pieces: the
//! batch draw of update `u` ([`equirl_data::BatchDraw`], `online.batch_size`
//! transitions, augmented as configured), the plan's start checks, the
//! recorder (evaluator, checkpoints, metrics, logging window) and the
//! run-directory files.
//!
//! # The loop
//! The buffer (`online.buffer_capacity`, oldest evicted first) starts with
//! `online.expert_episodes` expert episodes (episode i reset with
//! `online.expert_seed_base + i`), flagged expert for SACfD's BC term. Then
//! `online.envs` environments play together: at each vector step every
//! environment acts with an action sampled from π (one batched actor
//! forward), its transition enters the buffer unflagged (time-limit
//! truncations stay apart from terminations, so they bootstrap), a finished
//! episode is replaced by training episode k, reset with
//! `online.train_seed_base + k` (k counts the run's episodes in slot order),
//! and — once `online.warmup_env_steps` are played — one update is applied.
//! Every `online.log_every` environment steps the window's means are
//! recorded; every `online.eval_every` the greedy policy (tanh of the mean)
//! is evaluated on the fixed evaluation seeds (`[eval]`). The run ends when
//! an evaluation's mean discounted return exceeds the threshold (status
//! `reached`; its checkpoint is kept in `reached/`), or after
//! `online.max_env_steps` (status `exhausted` with a threshold, else
//! `complete`). Resuming with a higher threshold goes on past the stop, the
//! lower level's checkpoint moved to `reached-<threshold>/`;
//! [`branch_run`] does this in a copy, keeping the original. Every earlier
//! evaluation was below both thresholds, so this is the run started for the
//! higher one, bitwise — unless the stopping evaluation exceeded the higher
//! threshold too: it is not counted again, and the higher level is reached
//! by a later policy. Each level thus records its own policy (SPEC §5: the
//! paper's near-random and medium datasets differ; one SACfD run that jumps
//! past both thresholds at one evaluation would otherwise give both levels
//! the same data).
//!
//! Metrics rows are keyed by environment steps (`step`), with the update
//! count in `updates`.
//!
//! # Randomness and resume
//! Exploration noise of vector step v comes from a generator seeded by
//! `(seed, v)`, the batch of update u by `(seed, u)`, the agent's own draws
//! from its checkpointed generator. The environments are not serialised:
//! the checkpoint stores each one's reset seed and the actions of its
//! current episode, and resuming replays them (the simulator is
//! deterministic). The buffer is the append-only log `buffer.bin`
//! ([`ReplayLog`]: every transition pushed, in order); a checkpoint records
//! how many records it covers, and resuming pushes exactly those into a
//! fresh buffer — the same slots and eviction point — and cuts the log there. A resumed run thus
//! continues bitwise as the uninterrupted one (same thread count), except
//! for the `time/*` columns.
//!
//! # Cost
//! Per vector step: one actor forward on `online.envs` observations, as many
//! simulator steps, one SAC update on `online.batch_size` transitions (4
//! encoder passes, 2 backward, see [`crate::algos::sac`]) — the update
//! dominates. The log grows by `8·H² + 25` bytes per transition.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use equirl_data::collect::from_sim;
use equirl_data::{Frame, ReplayBuffer, ReplayLog, Transition, update_seed};
use equirl_sim::{Action, Env, Observation, VecEnv, expert_policy, run_episodes};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::plan::{Launch, StartMode, check_batch_fits, resolve_threads};
use super::recorder::{
    EvalHistory, Opened, Recorder, add_to_window, columns, drain_window, metrics_writer,
};
use super::resume::{
    Exact, StoredEval, check_same_setup, corrupt_state, decode_state, encode_state,
    resume_differences,
};
use crate::algos::Agent;
use crate::batch::TensorBatch;
use crate::checkpoint::Checkpoints;
use crate::config::{AlgoKind, RunConfig, load_config, name_of};
use crate::device::device_label;
use crate::dist::TanhGaussian;
use crate::error::AgentError;
use crate::eval::sim_env_config;
use crate::metrics::{MetricsWriter, TIME_WALL};
use crate::nets::ACTION_DIM;
use crate::run::{
    BUFFER_FILE, CONFIG_FILE, EvalRecord, REACHED_DIR, RUN_FILE, RunError, check_fresh_dir,
    read_json, write_json,
};

#[cfg(test)]
mod tests;

/// Updates applied so far (metrics column).
pub const UPDATES: &str = "updates";
/// Transitions in the replay buffer (metrics column).
pub const BUFFER_LEN: &str = "buffer/transitions";
/// Mean discounted return of the training episodes that ended in the window.
pub const TRAIN_RETURN: &str = "train/episode_return";
/// Success rate of the training episodes that ended in the window.
pub const TRAIN_SUCCESS: &str = "train/episode_success";
/// Training episodes that ended in the window.
pub const TRAIN_EPISODES: &str = "train/episodes";
/// Environment steps per second since the previous record.
pub const TIME_ENV_STEPS_PER_S: &str = "time/env_steps_per_s";

/// The online loop's columns after the agent's scalars.
const ONLINE_COLUMNS: &[&str] = &[
    UPDATES,
    BUFFER_LEN,
    TRAIN_RETURN,
    TRAIN_SUCCESS,
    TRAIN_EPISODES,
];

/// How exploration noise and batches are drawn; a checkpoint of another
/// scheme is refused rather than continued differently.
const SCHEME: &str = "exploration noise ChaCha8 seeded by (seed, vector step, 2); batches as \
                      train.rs by (seed, update); environments replayed from (reset seed, actions)";

/// Version of the loop state stored in a checkpoint's `extra`.
const STATE_FORMAT: u32 = 1;

/// What an online run is asked to do, before validation.
#[derive(Debug, Clone, PartialEq)]
pub struct OnlineSpec {
    /// Preset name or TOML path.
    pub source: String,
    /// `dotted.key=value` overrides, applied in order (`algo` must end up `sac` or `sacfd`).
    pub overrides: Vec<String>,
    /// The run directory.
    pub run_dir: PathBuf,
    /// Fresh, replace or resume.
    pub start: StartMode,
    /// Worker threads (0: one per core).
    pub threads: usize,
    /// Stop once an evaluation's mean discounted return exceeds this; `None`
    /// trains for `online.max_env_steps`.
    pub threshold: Option<f64>,
}

/// `run.json` of an online run: how it was asked for, so `--resume` can redo
/// the same resolution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct OnlineOrigin {
    source: String,
    overrides: Vec<String>,
    /// Exact, so a resumed run compares thresholds bit for bit.
    threshold: Option<Exact>,
    threads: usize,
    /// The device it trained on ([`crate::device::device_label`]).
    #[serde(default = "crate::device::cpu_label")]
    device: String,
    version: String,
}

impl OnlineSpec {
    /// The spec an existing online run was started with, to resume it.
    pub fn of_run_dir(run_dir: &Path) -> Result<Self, RunError> {
        let origin: OnlineOrigin = read_json(&run_dir.join(RUN_FILE))?;
        Ok(Self {
            source: origin.source,
            overrides: origin.overrides,
            run_dir: run_dir.to_path_buf(),
            start: StartMode::Resume,
            threads: origin.threads,
            threshold: origin.threshold.map(|t| t.0),
        })
    }
}

/// A validated online run.
#[derive(Debug, Clone)]
pub struct OnlinePlan {
    /// The request.
    pub spec: OnlineSpec,
    /// The resolved configuration.
    pub config: RunConfig,
    /// Threads, device, stop flag (checked at every vector step), resume
    /// point and notes.
    pub launch: Launch,
}

impl OnlinePlan {
    /// Resolves the configuration and checks the run directory for the start
    /// mode. Nothing is written.
    pub fn new(spec: OnlineSpec, device: Device) -> Result<Self, RunError> {
        let config = load_config(&spec.source, &spec.overrides)?;
        if !matches!(config.algo, AlgoKind::Sac | AlgoKind::Sacfd) {
            return Err(RunError::Usage(format!(
                "online training runs sac or sacfd, not algo = {}",
                config.algo.name()
            )));
        }
        if let Some(t) = spec.threshold
            && !t.is_finite()
        {
            return Err(RunError::Usage(format!(
                "return threshold {t}: expected a finite number"
            )));
        }
        sim_env_config(&config.env).validate()?;
        let threads = resolve_threads(spec.threads)?;
        check_batch_fits(config.online.batch_size, config.env.obs_size)?;
        let label = device_label(&device);
        let launch = Launch::prepare(
            &spec.run_dir,
            spec.start,
            true,
            (threads, device),
            Vec::new(),
            |notes| check_resumable(&spec, &config, (threads, &label), notes),
        )?;
        Ok(Self {
            spec,
            config,
            launch,
        })
    }

    /// The same plan, stopping when `flag` is set.
    pub fn with_stop(mut self, flag: Arc<AtomicBool>) -> Self {
        self.launch.stop = Some(flag);
        self
    }
}

/// Where a run whose threshold is raised keeps the checkpoint that reached
/// the lower one.
fn raised_reached_dir(dir: &Path, threshold: f64) -> PathBuf {
    dir.join(format!("{REACHED_DIR}-{threshold}"))
}

/// Checks that the run directory holds an online run this setup continues:
/// the same configuration (but `online.max_env_steps`, which resuming may
/// extend) and the same threshold or a higher one (the run then goes on past
/// the evaluation that stopped it, so one run yields every level in turn).
fn check_resumable(
    spec: &OnlineSpec,
    config: &RunConfig,
    (threads, device): (usize, &str),
    notes: &mut Vec<String>,
) -> Result<(), RunError> {
    let dir = &spec.run_dir;
    let mut differences = resume_differences(dir, config, "online.max_env_steps")?;
    let origin: OnlineOrigin = read_json(&dir.join(RUN_FILE))?;
    let saved_threshold = origin.threshold.map(|t| t.0);
    match (saved_threshold, spec.threshold) {
        (saved, now) if saved == now => {}
        // Every evaluation before the stop was at most the lower threshold,
        // so a run started for the higher one would have passed them all and
        // gone on from the same checkpoint (see `raise_threshold` for the
        // stopping evaluation itself).
        (Some(saved), Some(now)) if now > saved => notes.push(format!(
            "the threshold rises from {saved} to {now}: the run goes on from its last \
             checkpoint, past the evaluation that reached {saved} (its policy is kept in {}), \
             so {now} is reached by a later policy",
            raised_reached_dir(dir, saved).display()
        )),
        (saved, now) => differences.push(format!(
            "threshold: saved {saved:?}, now {now:?} (a threshold can only be raised)"
        )),
    }
    check_same_setup(
        dir,
        differences,
        (origin.threads, threads),
        (&origin.device, device),
        notes,
    )
}

/// What the online loop is doing when it reports progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnlinePhase {
    /// Playing the expert episodes that seed the buffer: `done` of `total`.
    Seeding {
        /// Finished expert episodes.
        done: usize,
        /// Expert episodes to play.
        total: usize,
    },
    /// Replaying the environments' current episodes after a resume.
    Restoring,
    /// Acting and updating.
    Training,
    /// Evaluating: `done` of `total` episodes finished.
    Evaluating {
        /// Finished episodes.
        done: usize,
        /// Episodes of the evaluation.
        total: usize,
    },
}

/// Where a running online run stands, for progress displays.
#[derive(Debug, Clone, PartialEq)]
pub struct OnlineProgress {
    /// Environment steps played (expert seeding excluded).
    pub env_steps: u64,
    /// The run's environment-step budget.
    pub max_env_steps: u64,
    /// Updates applied.
    pub updates: u64,
    /// Environment steps per second of wall time in this process.
    pub env_steps_per_s: f64,
    /// Updates per second of update time in this process.
    pub updates_per_s: f64,
    /// The return threshold, if any.
    pub threshold: Option<f64>,
    /// The latest evaluation (`step` = environment steps).
    pub last_eval: Option<EvalRecord>,
    /// The best evaluation so far.
    pub best_eval: Option<EvalRecord>,
    /// What the loop is doing.
    pub phase: OnlinePhase,
}

/// Where an online run stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnlineStatus {
    /// Still training (or killed without a chance to say so).
    Running,
    /// An evaluation exceeded the threshold; its checkpoint is in `reached/`.
    Reached,
    /// No threshold: the environment-step budget is played.
    Complete,
    /// The budget is played without reaching the threshold.
    Exhausted,
    /// Stopped on request after a checkpoint; `--resume` continues.
    Interrupted,
    /// Stopped by a non-finite loss (see `error`).
    Diverged,
}

/// `summary.json` of an online run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OnlineSummary {
    /// Where the run stands.
    pub status: OnlineStatus,
    /// `sac` or `sacfd`.
    pub algo: String,
    /// Task name.
    pub task: String,
    /// Master seed.
    pub seed: u64,
    /// The return threshold, if any.
    pub threshold: Option<f64>,
    /// Environment steps played (expert seeding excluded).
    pub env_steps: u64,
    /// Updates applied.
    pub updates: u64,
    /// The environment-step budget.
    pub max_env_steps: u64,
    /// The first evaluation above the threshold.
    pub reached: Option<EvalRecord>,
    /// The best evaluation (`step` = environment steps).
    pub best_eval: Option<EvalRecord>,
    /// The latest evaluation.
    pub last_eval: Option<EvalRecord>,
    /// Number of evaluations.
    pub evaluations: usize,
    /// Transitions in the buffer, and how many of them are expert ones.
    pub buffer_transitions: usize,
    /// Expert transitions in the buffer.
    pub expert_transitions: usize,
    /// Wall-clock seconds, summed over resumed segments.
    pub wall_s: f64,
    /// Seconds spent in updates.
    pub train_s: f64,
    /// Seconds spent acting and stepping the environments.
    pub env_s: f64,
    /// Seconds spent evaluating.
    pub eval_s: f64,
    /// The error that stopped the run, for `diverged`.
    pub error: Option<String>,
}

impl OnlineSummary {
    /// Reads `summary.json` of an online run directory.
    pub fn read(run_dir: &Path) -> Result<Self, AgentError> {
        read_json(&run_dir.join(crate::run::SUMMARY_FILE))
    }

    fn write(&self, run_dir: &Path) -> Result<(), AgentError> {
        write_json(&run_dir.join(crate::run::SUMMARY_FILE), self)
    }
}

/// Runs an online plan until it reaches its threshold, plays its budget or
/// is stopped, and returns the summary (also in `summary.json`). A run
/// resumed after it reached its threshold returns at once.
pub fn train_online(
    plan: &OnlinePlan,
    progress: &mut (dyn FnMut(&OnlineProgress) + Send),
) -> Result<OnlineSummary, RunError> {
    plan.launch
        .in_pool(|| OnlineTrainer::start(plan, progress)?.run(progress))
}

/// Copies the online run in `from` to the new directory `to` (through a
/// temporary sibling renamed at the end, so `to` is whole or absent), to
/// continue it there — with a raised threshold, say — and keep `from` as it
/// is, able to record at its own level.
pub fn branch_run(from: &Path, to: &Path) -> Result<(), RunError> {
    if !from.join(RUN_FILE).is_file() {
        return Err(RunError::NothingToResume {
            path: from.to_path_buf(),
        });
    }
    check_fresh_dir(to, false)?;
    let mut name = to.as_os_str().to_os_string();
    name.push(".partial");
    let partial = PathBuf::from(name);
    if partial.exists() {
        std::fs::remove_dir_all(&partial).map_err(|e| AgentError::io("remove", &partial, e))?;
    }
    copy_tree(from, &partial)?;
    std::fs::rename(&partial, to).map_err(|e| AgentError::io("rename", &partial, e))?;
    Ok(())
}

fn copy_tree(from: &Path, to: &Path) -> Result<(), AgentError> {
    std::fs::create_dir_all(to).map_err(|e| AgentError::io("create", to, e))?;
    let entries = std::fs::read_dir(from).map_err(|e| AgentError::io("read", from, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| AgentError::io("read", from, e))?;
        let (src, dst) = (entry.path(), to.join(entry.file_name()));
        if src.is_dir() {
            copy_tree(&src, &dst)?;
        } else {
            std::fs::copy(&src, &dst).map_err(|e| AgentError::io("copy", &src, e))?;
        }
    }
    Ok(())
}

/// Goes on past the evaluation that reached the lower threshold, moving its
/// checkpoint aside (to [`raised_reached_dir`]) rather than losing it. That
/// evaluation does not count for the raised threshold even when it exceeds
/// it: the higher level must come from a later policy, or the two levels'
/// datasets would be the same. Idempotent, so a crash before `run.json`
/// records the new threshold is resumed the same way.
fn raise_threshold(
    dir: &Path,
    threshold: Option<f64>,
    state: &mut OnlineState,
) -> Result<(), RunError> {
    let Some(now) = threshold else {
        return Ok(());
    };
    let origin: OnlineOrigin = read_json(&dir.join(RUN_FILE))?;
    let Some(saved) = origin.threshold.map(|t| t.0) else {
        return Ok(());
    };
    if now <= saved {
        return Ok(());
    }
    state.reached = None;
    let reached = dir.join(REACHED_DIR);
    if reached.exists() {
        let aside = raised_reached_dir(dir, saved);
        if aside.exists() {
            return Err(AgentError::io(
                "move aside (the destination exists)",
                &aside,
                std::io::Error::from(std::io::ErrorKind::AlreadyExists),
            )
            .into());
        }
        std::fs::rename(&reached, &aside).map_err(|e| AgentError::io("rename", &reached, e))?;
    }
    Ok(())
}

/// The reset seed of training episode `k`.
fn train_seed(config: &RunConfig, k: u64) -> u64 {
    config.online.train_seed_base.wrapping_add(k)
}

/// One environment's current episode as the checkpoint stores it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SlotState {
    /// The episode's reset seed.
    seed: u64,
    /// The actions played so far, as f32 bit patterns (exact).
    actions: Vec<[u32; ACTION_DIM]>,
}

/// The loop's own state, saved in every checkpoint's `extra`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct OnlineState {
    format: u32,
    scheme: String,
    env_steps: u64,
    vector_steps: u64,
    /// Training episodes started (the next one is `train_seed(k)`).
    episodes_started: u64,
    slots: Vec<SlotState>,
    /// Records of the buffer log this state covers.
    buffer_records: u64,
    evals: EvalHistory,
    reached: Option<StoredEval>,
    window_updates: u64,
    window_sums: Vec<Exact>,
    window_train_s: f64,
    window_env_steps: u64,
    window_wall_s: f64,
    window_episodes: u64,
    window_return_sum: Exact,
    window_successes: u64,
    train_s: f64,
    env_s: f64,
    eval_s: f64,
    wall_s: f64,
}

impl OnlineState {
    fn new(n_metrics: usize) -> Self {
        Self {
            format: STATE_FORMAT,
            scheme: SCHEME.into(),
            env_steps: 0,
            vector_steps: 0,
            episodes_started: 0,
            slots: Vec::new(),
            buffer_records: 0,
            evals: EvalHistory::default(),
            reached: None,
            window_updates: 0,
            window_sums: vec![Exact(0.0); n_metrics],
            window_train_s: 0.0,
            window_env_steps: 0,
            window_wall_s: 0.0,
            window_episodes: 0,
            window_return_sum: Exact(0.0),
            window_successes: 0,
            train_s: 0.0,
            env_s: 0.0,
            eval_s: 0.0,
            wall_s: 0.0,
        }
    }

    fn from_extra(
        extra: &serde_json::Value,
        n_metrics: usize,
        envs: usize,
        dir: &Path,
    ) -> Result<Self, RunError> {
        let state: OnlineState = decode_state(
            extra,
            "online-loop",
            dir,
            |s: &OnlineState| (s.format, s.scheme.as_str()),
            (STATE_FORMAT, SCHEME),
        )?;
        if state.window_sums.len() != n_metrics || state.slots.len() != envs {
            return Err(corrupt_state(
                dir,
                format!(
                    "{} metric sums and {} environments for an agent with {n_metrics} metrics \
                     and online.envs = {envs}",
                    state.window_sums.len(),
                    state.slots.len()
                ),
            ));
        }
        Ok(state)
    }

    fn window(&mut self) -> (&mut u64, &mut [Exact], &mut f64) {
        (
            &mut self.window_updates,
            &mut self.window_sums,
            &mut self.window_train_s,
        )
    }
}

/// Pushes a transition into the buffer and the log.
fn push(
    buffer: &mut ReplayBuffer,
    log: &mut ReplayLog,
    t: &Transition<'_>,
    expert: bool,
) -> Result<(), RunError> {
    buffer.push(t, expert).map_err(RunError::Batch)?;
    log.append(t, expert).map_err(RunError::ReplayLog)?;
    Ok(())
}

/// One training environment and its current episode.
struct Slot {
    env: Env,
    obs: Observation,
    state: SlotState,
    /// Discounted return so far and the discount of the next reward.
    ret: f64,
    discount: f64,
}

impl Slot {
    fn reset(&mut self, seed: u64) {
        let (obs, _) = self.env.reset(Some(seed));
        self.obs = obs;
        self.state = SlotState {
            seed,
            actions: Vec::new(),
        };
        self.ret = 0.0;
        self.discount = 1.0;
    }
}

/// What one environment did in a vector step.
struct SlotStep {
    next: Observation,
    action: [f32; ACTION_DIM],
    reward: f32,
    terminated: bool,
    truncated: bool,
}

struct OnlineTrainer<'a> {
    plan: &'a OnlinePlan,
    recorder: Recorder,
    agent: Agent,
    state: OnlineState,
    metrics: MetricsWriter,
    buffer: ReplayBuffer,
    log: ReplayLog,
    slots: Vec<Slot>,
    start_env_steps: u64,
    start_updates: u64,
    train_before: f64,
    last_checkpoint: Option<(u64, u64)>,
}

impl<'a> OnlineTrainer<'a> {
    fn start(
        plan: &'a OnlinePlan,
        progress: &mut (dyn FnMut(&OnlineProgress) + Send),
    ) -> Result<Self, RunError> {
        let dir = &plan.spec.run_dir;
        let config = &plan.config;
        let online = &config.online;
        let h = config.env.obs_size;
        let env_config = sim_env_config(&config.env);
        let (mut recorder, opened) = Recorder::open(dir, plan.spec.start, config, &plan.launch)?;
        let mut buffer = ReplayBuffer::for_view(env_config.view, h)
            .bounded(online.buffer_capacity)
            .map_err(RunError::Batch)?;
        let new_slot = || -> Result<Slot, RunError> {
            let mut env = Env::new(env_config.clone())?;
            // Replaced by the first training episode's reset.
            let (obs, _) = env.reset(Some(0));
            Ok(Slot {
                obs,
                env,
                state: SlotState {
                    seed: 0,
                    actions: Vec::new(),
                },
                ret: 0.0,
                discount: 1.0,
            })
        };
        let mut slots = (0..online.envs)
            .map(|_| new_slot())
            .collect::<Result<Vec<_>, _>>()?;
        let origin = OnlineOrigin {
            source: plan.spec.source.clone(),
            overrides: plan.spec.overrides.clone(),
            threshold: plan.spec.threshold.map(Exact),
            threads: plan.launch.threads,
            device: device_label(&plan.launch.device),
            version: env!("CARGO_PKG_VERSION").to_string(),
        };
        let log_path = dir.join(BUFFER_FILE);
        let (agent, state, log, resumed) = match opened {
            Opened::Resumed(loaded) => {
                let n = loaded.agent.metric_names().len();
                let mut state =
                    OnlineState::from_extra(&loaded.extra, n, online.envs, &loaded.dir)?;
                raise_threshold(dir, plan.spec.threshold, &mut state)?;
                let log = ReplayLog::resume(&log_path, state.buffer_records, &mut buffer)
                    .map_err(RunError::ReplayLog)?;
                (loaded.agent, state, log, true)
            }
            Opened::Fresh(agent) => {
                let state = OnlineState::new(agent.metric_names().len());
                let log = ReplayLog::create_for(&log_path, env_config.view, h)
                    .map_err(RunError::ReplayLog)?;
                (agent, state, log, false)
            }
        };
        let metrics = metrics_writer(
            dir,
            &columns(&agent, ONLINE_COLUMNS, &[TIME_ENV_STEPS_PER_S]),
            resumed.then_some(state.env_steps),
        )?;
        write_json(&dir.join(CONFIG_FILE), config)?;
        write_json(&dir.join(RUN_FILE), &origin)?;
        recorder.start_clock(state.wall_s);
        let mut trainer = Self {
            plan,
            recorder,
            start_env_steps: state.env_steps,
            start_updates: agent.step(),
            agent,
            train_before: state.train_s,
            state,
            metrics,
            buffer,
            log,
            slots: Vec::new(),
            last_checkpoint: None,
        };
        if resumed {
            progress(&trainer.progress(OnlinePhase::Restoring));
            trainer.restore_slots(&mut slots)?;
            trainer.slots = slots;
            trainer.last_checkpoint = Some((trainer.agent.step(), trainer.state.env_steps));
        } else {
            trainer.seed_with_experts(progress)?;
            for slot in &mut slots {
                slot.reset(train_seed(config, trainer.state.episodes_started));
                trainer.state.episodes_started += 1;
            }
            trainer.slots = slots;
            trainer.checkpoint()?;
        }
        trainer.summary(OnlineStatus::Running, None).write(dir)?;
        trainer.recorder.lock.discard_on_drop(false);
        Ok(trainer)
    }

    /// Plays the expert episodes into the buffer, flagged expert.
    fn seed_with_experts(
        &mut self,
        progress: &mut (dyn FnMut(&OnlineProgress) + Send),
    ) -> Result<(), RunError> {
        let config = &self.plan.config;
        let total = config.online.expert_episodes;
        if total == 0 {
            return Ok(());
        }
        let env = sim_env_config(&config.env);
        let slots = config.online.envs.clamp(1, total);
        let mut vec_env = VecEnv::new(env.clone(), slots, self.plan.launch.threads)?;
        let seeds: Vec<u64> = (0..total as u64)
            .map(|i| config.online.expert_seed_base.wrapping_add(i))
            .collect();
        let mut report = self.progress(OnlinePhase::Seeding { done: 0, total });
        progress(&report);
        let played = run_episodes(
            &mut vec_env,
            &seeds,
            true,
            expert_policy(&env, slots),
            |done, total| {
                report.phase = OnlinePhase::Seeding { done, total };
                progress(&report);
            },
        )?;
        for ep in &played {
            let ep = from_sim(ep, config.env.obs_size, None).map_err(RunError::Batch)?;
            for t in ep.transitions() {
                push(&mut self.buffer, &mut self.log, &t, true)?;
            }
        }
        Ok(())
    }

    /// Brings each environment back to where the checkpoint left it by
    /// replaying its episode's actions from its reset seed.
    fn restore_slots(&mut self, slots: &mut [Slot]) -> Result<(), RunError> {
        let gamma = self.plan.config.train.gamma;
        for (slot, saved) in slots.iter_mut().zip(&self.state.slots) {
            slot.reset(saved.seed);
            for bits in &saved.actions {
                let action = Action::from_slice(&bits.map(f32::from_bits))?;
                let step = slot.env.step(&action)?;
                if step.terminated || step.truncated {
                    return Err(AgentError::Corrupt {
                        path: self.recorder.checkpoints.dir().to_path_buf(),
                        message: format!(
                            "replaying episode seed {} ended before its {} saved actions \
                             (a different simulator build?)",
                            saved.seed,
                            saved.actions.len()
                        ),
                    }
                    .into());
                }
                slot.ret += slot.discount * f64::from(step.reward);
                slot.discount *= gamma;
                slot.obs = step.obs;
            }
            slot.state = saved.clone();
        }
        Ok(())
    }

    fn run(
        mut self,
        progress: &mut (dyn FnMut(&OnlineProgress) + Send),
    ) -> Result<OnlineSummary, RunError> {
        let dir = self.plan.spec.run_dir.clone();
        if self.state.reached.is_some() {
            let summary = self.summary(OnlineStatus::Reached, None);
            summary.write(&dir)?;
            return Ok(summary);
        }
        let online = self.plan.config.online.clone();
        progress(&self.progress(OnlinePhase::Training));
        while self.state.env_steps < online.max_env_steps {
            if self.plan.launch.stop_requested() {
                self.checkpoint_if_new()?;
                let summary = self.summary(OnlineStatus::Interrupted, None);
                summary.write(&dir)?;
                return Ok(summary);
            }
            let before = self.state.env_steps;
            self.act()?;
            let after = self.state.env_steps;
            if after > online.warmup_env_steps && self.buffer.len() >= online.batch_size {
                self.update()?;
            }
            let crossed = |every: u64| before / every != after / every;
            let mut record: Vec<(&'static str, f64)> = Vec::new();
            if crossed(online.log_every) {
                self.window_record(&mut record);
            }
            let last = after >= online.max_env_steps;
            let mut reached = false;
            if crossed(online.eval_every) || last {
                let eval = self.evaluate(progress)?;
                record.extend(self.state.evals.columns(&eval));
                reached = self
                    .plan
                    .spec
                    .threshold
                    .is_some_and(|t| eval.mean_return > t);
                if reached {
                    self.state.reached = Some(eval.into());
                }
            }
            self.state.wall_s = self.recorder.wall_s();
            if !record.is_empty() {
                record.push((UPDATES, self.agent.step() as f64));
                record.push((BUFFER_LEN, self.buffer.len() as f64));
                record.push((TIME_WALL, self.state.wall_s));
                self.metrics.record(after, &record)?;
            }
            if reached {
                self.checkpoint()?;
                let extra = self.extra()?;
                Checkpoints::new(&dir.join(REACHED_DIR), 1).save(
                    &self.agent,
                    &self.plan.config,
                    &extra,
                )?;
                let summary = self.summary(OnlineStatus::Reached, None);
                summary.write(&dir)?;
                return Ok(summary);
            }
            if crossed(online.eval_every) || last {
                self.checkpoint()?;
                self.summary(OnlineStatus::Running, None).write(&dir)?;
            }
            progress(&self.progress(OnlinePhase::Training));
        }
        self.checkpoint_if_new()?;
        let status = if self.plan.spec.threshold.is_some() {
            OnlineStatus::Exhausted
        } else {
            OnlineStatus::Complete
        };
        let summary = self.summary(status, None);
        summary.write(&dir)?;
        Ok(summary)
    }

    /// One vector step: sample an action per environment from π, step them
    /// all, store the transitions, reset finished episodes.
    fn act(&mut self) -> Result<(), RunError> {
        let timer = Instant::now();
        let config = &self.plan.config;
        let h = config.env.obs_size;
        let n = self.slots.len();
        self.state.vector_steps += 1;
        let mut stacked = Vec::new();
        let channels = Observation::stack(self.slots.iter().map(|s| &s.obs), &mut stacked);
        let device = self.plan.launch.device.clone();
        let obs = Tensor::<4>::from_data(TensorData::new(stacked, [n, channels, h, h]), &device);
        let mut rng =
            ChaCha8Rng::seed_from_u64(update_seed(config.seed, self.state.vector_steps, 2));
        let noise: Vec<f32> = (0..n * ACTION_DIM)
            .map(|_| StandardNormal.sample(&mut rng))
            .collect();
        let noise = Tensor::<2>::from_data(TensorData::new(noise, [n, ACTION_DIM]), &device);
        let dist = TanhGaussian::new(self.agent.actor().valid().forward(obs));
        let (actions, _) = dist.rsample(noise);
        let actions = actions
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| AgentError::Shape {
                what: "sampled actions".into(),
                expected: format!("[{n}, {ACTION_DIM}] f32"),
                got: format!("{e:?}"),
            })?;
        let steps: Vec<Result<SlotStep, RunError>> = self
            .slots
            .par_iter_mut()
            .zip(actions.par_chunks(ACTION_DIM))
            .map(|(slot, a)| {
                let action = Action::from_slice(a)?;
                let executed = action.clamped()?;
                let step = slot.env.step(&action)?;
                slot.state.actions.push(executed.map(f32::to_bits));
                Ok(SlotStep {
                    next: step.obs,
                    action: executed,
                    reward: step.reward,
                    terminated: step.terminated,
                    truncated: step.truncated,
                })
            })
            .collect();
        let gamma = config.train.gamma;
        for (k, step) in steps.into_iter().enumerate() {
            let step = step?;
            let t = Transition {
                obs: Frame::from(&self.slots[k].obs),
                action: step.action,
                reward: step.reward,
                next_obs: Frame::from(&step.next),
                terminated: step.terminated,
                truncated: step.truncated,
            };
            push(&mut self.buffer, &mut self.log, &t, false)?;
            let slot = &mut self.slots[k];
            slot.ret += slot.discount * f64::from(step.reward);
            slot.discount *= gamma;
            if step.terminated || step.truncated {
                self.state.window_episodes += 1;
                self.state.window_return_sum.0 += slot.ret;
                self.state.window_successes += u64::from(step.terminated);
                slot.reset(train_seed(config, self.state.episodes_started));
                self.state.episodes_started += 1;
            } else {
                slot.obs = step.next;
            }
        }
        self.state.env_steps += n as u64;
        self.state.window_env_steps += n as u64;
        let spent = timer.elapsed().as_secs_f64();
        self.state.env_s += spent;
        self.state.window_wall_s += spent;
        Ok(())
    }

    /// One SAC(fD) update on a batch of the buffer.
    fn update(&mut self) -> Result<(), RunError> {
        let timer = Instant::now();
        let config = &self.plan.config;
        let update = self.agent.step() + 1;
        let batch = config
            .batch_draw(config.online.batch_size)
            .batch(&self.buffer, update)
            .map_err(RunError::Batch)?;
        let tensors = TensorBatch::from_data_batch(&batch, &self.plan.launch.device)?;
        let scalars = match self.agent.update(&tensors) {
            Ok(s) => s,
            Err(e @ AgentError::NonFiniteLoss { .. }) => return Err(self.diverged(e)),
            Err(e) => return Err(e.into()),
        };
        let spent = timer.elapsed().as_secs_f64();
        self.state.train_s += spent;
        self.state.window_wall_s += spent;
        add_to_window(self.state.window(), &scalars, spent);
        Ok(())
    }

    /// The window's means into `record`, and a fresh window.
    fn window_record(&mut self, record: &mut Vec<(&'static str, f64)>) {
        drain_window(self.agent.metric_names(), self.state.window(), record);
        let s = &mut self.state;
        if s.window_episodes > 0 {
            let n = s.window_episodes as f64;
            record.push((TRAIN_RETURN, s.window_return_sum.0 / n));
            record.push((TRAIN_SUCCESS, s.window_successes as f64 / n));
        }
        record.push((TRAIN_EPISODES, s.window_episodes as f64));
        record.push((
            TIME_ENV_STEPS_PER_S,
            s.window_env_steps as f64 / s.window_wall_s.max(1e-9),
        ));
        s.window_env_steps = 0;
        s.window_wall_s = 0.0;
        s.window_episodes = 0;
        s.window_return_sum = Exact(0.0);
        s.window_successes = 0;
    }

    /// Evaluates the current greedy policy and records it.
    fn evaluate(
        &mut self,
        progress: &mut (dyn FnMut(&OnlineProgress) + Send),
    ) -> Result<EvalRecord, RunError> {
        let timer = Instant::now();
        let total = self.recorder.evaluator.settings().episodes;
        let mut report = self.progress(OnlinePhase::Evaluating { done: 0, total });
        progress(&report);
        let eval = self
            .recorder
            .evaluate(&self.agent, self.state.env_steps, |done, total| {
                report.phase = OnlinePhase::Evaluating { done, total };
                progress(&report);
            })?;
        self.state.evals.push(eval);
        self.state.eval_s += timer.elapsed().as_secs_f64();
        Ok(eval)
    }

    fn extra(&self) -> Result<serde_json::Value, RunError> {
        encode_state(
            &self.state,
            "serialise the online-loop state for",
            self.recorder.checkpoints.dir(),
        )
    }

    /// Writes a checkpoint covering the buffer log as it stands.
    fn checkpoint(&mut self) -> Result<(), RunError> {
        self.log.sync().map_err(RunError::ReplayLog)?;
        self.state.buffer_records = self.log.records();
        self.state.slots = self.slots.iter().map(|s| s.state.clone()).collect();
        self.state.wall_s = self.recorder.wall_s();
        let extra = self.extra()?;
        self.recorder
            .checkpoints
            .save(&self.agent, &self.plan.config, &extra)?;
        self.last_checkpoint = Some((self.agent.step(), self.state.env_steps));
        Ok(())
    }

    fn checkpoint_if_new(&mut self) -> Result<(), RunError> {
        if self.last_checkpoint != Some((self.agent.step(), self.state.env_steps)) {
            self.checkpoint()?;
        }
        Ok(())
    }

    /// Records the divergence in `summary.json` and builds the error.
    fn diverged(&self, error: AgentError) -> RunError {
        self.recorder.diverged(error, self.agent.step(), |message| {
            self.summary(OnlineStatus::Diverged, Some(message))
                .write(&self.plan.spec.run_dir)
        })
    }

    fn progress(&self, phase: OnlinePhase) -> OnlineProgress {
        let wall = self.recorder.segment_s();
        let train = self.state.train_s - self.train_before;
        let rate = |done: u64, seconds: f64| {
            if seconds > 0.0 {
                done as f64 / seconds
            } else {
                0.0
            }
        };
        OnlineProgress {
            env_steps: self.state.env_steps,
            max_env_steps: self.plan.config.online.max_env_steps,
            updates: self.agent.step(),
            env_steps_per_s: rate(self.state.env_steps - self.start_env_steps, wall),
            updates_per_s: rate(self.agent.step() - self.start_updates, train),
            threshold: self.plan.spec.threshold,
            last_eval: self.state.evals.last(),
            best_eval: self.state.evals.best(),
            phase,
        }
    }

    fn summary(&self, status: OnlineStatus, error: Option<String>) -> OnlineSummary {
        let config = &self.plan.config;
        OnlineSummary {
            status,
            algo: config.algo.name().into(),
            task: name_of(&config.env.task),
            seed: config.seed,
            threshold: self.plan.spec.threshold,
            env_steps: self.state.env_steps,
            updates: self.agent.step(),
            max_env_steps: config.online.max_env_steps,
            reached: self.state.reached.map(EvalRecord::from),
            best_eval: self.state.evals.best(),
            last_eval: self.state.evals.last(),
            evaluations: self.state.evals.len(),
            buffer_transitions: self.buffer.len(),
            expert_transitions: self.buffer.expert_count(),
            wall_s: self.state.wall_s,
            train_s: self.state.train_s,
            env_s: self.state.env_s,
            eval_s: self.state.eval_s,
            error,
        }
    }
}
