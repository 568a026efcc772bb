//! The online loop of SAC / SACfD (SPEC §4–5): parallel environments, a
//! replay buffer seeded with expert episodes, one update per vector step,
//! greedy evaluation every K environment steps, an optional return threshold
//! to stop at, checkpoints with exact resume.
//!
//! It mirrors the offline loop ([`crate::train`]) and shares its pieces: the
//! batch draw of update `u` ([`crate::train::training_batch`]'s streams,
//! `online.batch_size` transitions, augmented as configured), the evaluator,
//! the checkpoints, the metrics writer and the run-directory files.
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
//! `complete`). Resuming with a higher threshold goes on past the stop as a
//! run started for it would have (every earlier evaluation was below both),
//! the lower level's checkpoint moved to `reached-<threshold>/`;
//! [`branch_run`] does this in a copy, keeping the original.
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
//! deterministic). The buffer is the append-only log `buffer.bin` (every
//! transition pushed, in order); a checkpoint records how many records it
//! covers, and resuming pushes exactly those into a fresh buffer — the same
//! slots and eviction point — and cuts the log there. A resumed run thus
//! continues bitwise as the uninterrupted one (same thread count), except
//! for the `time/*` columns.
//!
//! # Cost
//! Per vector step: one actor forward on `online.envs` observations, as many
//! simulator steps, one SAC update on `online.batch_size` transitions (4
//! encoder passes, 2 backward, see [`crate::algos::sac`]) — the update
//! dominates. The log grows by `8·H² + 25` bytes per transition.

use std::fs::{File, OpenOptions};
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use equirl_data::collect::from_sim;
use equirl_data::{Frame, ReplayBuffer, Transition};
use equirl_sim::{Action, Env, Observation, VecEnv, expert_policy, run_episodes};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::algos::Agent;
use crate::batch::TensorBatch;
use crate::checkpoint::{Checkpoints, load_checkpoint};
use crate::config::{AlgoKind, RunConfig, load_config};
use crate::dist::TanhGaussian;
use crate::error::AgentError;
use crate::eval::{EvalSettings, Evaluator, sim_env_config};
use crate::lock::DirLock;
use crate::metrics::{
    EVAL_BEST_RETURN, EVAL_LENGTH, EVAL_RETURN, EVAL_SUCCESS, MetricsWriter, RUN_COLUMNS,
    TIME_UPDATES_PER_S, TIME_WALL,
};
use crate::nets::{ACTION_DIM, OBS_CHANNELS};
use crate::run::{
    BUFFER_FILE, CONFIG_FILE, EvalRecord, REACHED_DIR, RUN_FILE, RunError, check_fresh_dir,
    clear_run_dir, lock_run_dir, read_json, write_json,
};
use crate::train::{
    Exact, KEEP_CHECKPOINTS, StartMode, StoredEval, best_eval, check_batch_fits, last_eval,
    name_of, resolve_threads, resume_differences, resume_point, sample_batch, update_seed,
};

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
    /// Things worth telling the user.
    pub notes: Vec<String>,
    /// Worker threads (resolved: at least 1).
    pub threads: usize,
    /// The device networks live on (training uses its autodiff form).
    pub device: Device,
    /// When set, the run stops at the next vector step after a checkpoint.
    pub stop: Option<Arc<AtomicBool>>,
    /// The checkpoint a resume continues from: the newest intact one.
    pub resume_from: Option<PathBuf>,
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
        let mut notes = Vec::new();
        let mut resume_from = None;
        match spec.start {
            StartMode::Fresh => check_fresh_dir(&spec.run_dir, false)?,
            StartMode::Replace => check_fresh_dir(&spec.run_dir, true)?,
            StartMode::Resume => {
                check_resumable(&spec, &config, threads, &mut notes)?;
                resume_from = Some(resume_point(&spec.run_dir, true, &mut notes)?);
            }
        }
        Ok(Self {
            spec,
            config,
            notes,
            threads,
            device,
            stop: None,
            resume_from,
        })
    }

    /// The same plan, stopping when `flag` is set.
    pub fn with_stop(mut self, flag: Arc<AtomicBool>) -> Self {
        self.stop = Some(flag);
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
    threads: usize,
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
        // gone on from the same checkpoint.
        (Some(saved), Some(now)) if now > saved => notes.push(format!(
            "the threshold rises from {saved} to {now}: the run goes on from its last \
             checkpoint as a run started for {now} would have; a policy that reached {saved} \
             is kept in {}",
            raised_reached_dir(dir, saved).display()
        )),
        (saved, now) => differences.push(format!(
            "threshold: saved {saved:?}, now {now:?} (a threshold can only be raised)"
        )),
    }
    if !differences.is_empty() {
        return Err(RunError::ResumeMismatch {
            path: dir.clone(),
            differences: differences.join("; "),
        });
    }
    if origin.threads != threads {
        notes.push(format!(
            "the run was started with {} threads and resumes with {threads}: updates from here \
             may differ in the last bits from an uninterrupted run",
            origin.threads
        ));
    }
    Ok(())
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
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(plan.threads)
        .build()
        .map_err(|e| RunError::Threads {
            threads: plan.threads,
            message: e.to_string(),
        })?;
    pool.install(|| OnlineTrainer::start(plan, progress)?.run(progress))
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

/// Goes on past a reached evaluation that a raised threshold no longer
/// counts, moving its checkpoint aside (to [`raised_reached_dir`]) rather
/// than losing it. Idempotent, so a crash before `run.json` records the new
/// threshold is resumed the same way.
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
    if now <= saved || state.reached.is_some_and(|r| r.mean_return.0 > now) {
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
    evals: Vec<StoredEval>,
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
            evals: Vec::new(),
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
        let corrupt = |message: String| AgentError::Corrupt {
            path: dir.join("state.json"),
            message,
        };
        let state: OnlineState = serde_json::from_value(extra.clone())
            .map_err(|e| corrupt(format!("online-loop state (`extra`): {e}")))?;
        if state.format != STATE_FORMAT || state.scheme != SCHEME {
            return Err(corrupt(format!(
                "online-loop state format {} ({}); this build writes format {STATE_FORMAT} \
                 ({SCHEME})",
                state.format, state.scheme
            ))
            .into());
        }
        if state.window_sums.len() != n_metrics || state.slots.len() != envs {
            return Err(corrupt(format!(
                "{} metric sums and {} environments for an agent with {n_metrics} metrics and \
                 online.envs = {envs}",
                state.window_sums.len(),
                state.slots.len()
            ))
            .into());
        }
        Ok(state)
    }

    fn last(&self) -> Option<EvalRecord> {
        last_eval(&self.evals)
    }

    fn best(&self) -> Option<EvalRecord> {
        best_eval(&self.evals)
    }
}

/// The append-only log of every transition pushed into the buffer, in order
/// (see the module docs). Layout: the 8-byte magic, H as u32 LE, then fixed
/// records: obs depth and next-obs depth (H² f32 LE each), the action (5 f32),
/// the reward (f32), and one flag byte (bit 0 obs holding, 1 next holding,
/// 2 terminated, 3 truncated, 4 expert).
struct BufferLog {
    path: PathBuf,
    writer: BufWriter<File>,
    obs_size: usize,
    records: u64,
}

const LOG_MAGIC: &[u8; 8] = b"EQRLBUF1";
const LOG_HEADER: u64 = 12;

impl BufferLog {
    fn record_len(obs_size: usize) -> u64 {
        (8 * obs_size * obs_size + 4 * (ACTION_DIM + 1) + 1) as u64
    }

    /// A new, empty log.
    fn create(path: &Path, obs_size: usize) -> Result<Self, AgentError> {
        let mut file = File::create(path).map_err(|e| AgentError::io("create", path, e))?;
        let mut header = LOG_MAGIC.to_vec();
        header.extend_from_slice(&(obs_size as u32).to_le_bytes());
        file.write_all(&header)
            .map_err(|e| AgentError::io("write", path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: BufWriter::new(file),
            obs_size,
            records: 0,
        })
    }

    /// Reopens a log at its first `records` records, pushing them into
    /// `buffer` in order, and cuts what follows (written after the checkpoint).
    fn resume(path: &Path, records: u64, buffer: &mut ReplayBuffer) -> Result<Self, AgentError> {
        let obs_size = buffer.obs_size();
        let corrupt = |message: String| AgentError::Corrupt {
            path: path.to_path_buf(),
            message,
        };
        let file = File::open(path).map_err(|e| AgentError::io("open", path, e))?;
        let len = file
            .metadata()
            .map_err(|e| AgentError::io("inspect", path, e))?
            .len();
        let rec = Self::record_len(obs_size);
        let needed = LOG_HEADER + records * rec;
        if len < needed {
            return Err(corrupt(format!(
                "{len} bytes, fewer than the {needed} of the {records} records the checkpoint \
                 covers"
            )));
        }
        let mut reader = BufReader::new(file);
        let mut header = [0u8; LOG_HEADER as usize];
        reader
            .read_exact(&mut header)
            .map_err(|e| AgentError::io("read", path, e))?;
        let h = u32::from_le_bytes([header[8], header[9], header[10], header[11]]) as usize;
        if &header[..8] != LOG_MAGIC || h != obs_size {
            return Err(corrupt(format!(
                "not a buffer log of {obs_size} px observations (header {:?}, H {h})",
                &header[..8]
            )));
        }
        let hh = obs_size * obs_size;
        let mut bytes = vec![0u8; rec as usize];
        let floats = |b: &[u8]| -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        for i in 0..records {
            reader
                .read_exact(&mut bytes)
                .map_err(|e| AgentError::io("read", path, e))?;
            let depth = floats(&bytes[..4 * hh]);
            let next_depth = floats(&bytes[4 * hh..8 * hh]);
            let tail = floats(&bytes[8 * hh..8 * hh + 4 * (ACTION_DIM + 1)]);
            let flags = bytes[rec as usize - 1];
            let bit = |k: u8| flags & (1 << k) != 0;
            let mut action = [0.0; ACTION_DIM];
            action.copy_from_slice(&tail[..ACTION_DIM]);
            let t = Transition {
                obs: Frame {
                    depth: &depth,
                    holding: bit(0),
                },
                action,
                reward: tail[ACTION_DIM],
                next_obs: Frame {
                    depth: &next_depth,
                    holding: bit(1),
                },
                terminated: bit(2),
                truncated: bit(3),
            };
            buffer
                .push(&t, bit(4))
                .map_err(|e| corrupt(format!("record {i}: {e}")))?;
        }
        drop(reader);
        let mut file = OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(|e| AgentError::io("open for writing", path, e))?;
        file.set_len(needed)
            .and_then(|()| file.seek(SeekFrom::End(0)).map(|_| ()))
            .map_err(|e| AgentError::io("cut", path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: BufWriter::new(file),
            obs_size,
            records,
        })
    }

    fn append(&mut self, t: &Transition<'_>, expert: bool) -> Result<(), AgentError> {
        debug_assert_eq!(t.obs.depth.len(), self.obs_size * self.obs_size);
        let mut bytes = Vec::with_capacity(Self::record_len(self.obs_size) as usize);
        for v in t.obs.depth.iter().chain(t.next_obs.depth) {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        for v in t.action.iter().chain(std::iter::once(&t.reward)) {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let flags = [
            t.obs.holding,
            t.next_obs.holding,
            t.terminated,
            t.truncated,
            expert,
        ]
        .iter()
        .enumerate()
        .fold(0u8, |acc, (k, &b)| acc | (u8::from(b) << k));
        bytes.push(flags);
        self.writer
            .write_all(&bytes)
            .map_err(|e| AgentError::io("append to", &self.path, e))?;
        self.records += 1;
        Ok(())
    }

    /// Makes every record so far durable (before a checkpoint refers to them).
    fn sync(&mut self) -> Result<(), AgentError> {
        self.writer
            .flush()
            .and_then(|()| self.writer.get_ref().sync_data())
            .map_err(|e| AgentError::io("flush", &self.path, e))
    }
}

/// Pushes a transition into the buffer and the log.
fn push(
    buffer: &mut ReplayBuffer,
    log: &mut BufferLog,
    t: &Transition<'_>,
    expert: bool,
) -> Result<(), RunError> {
    buffer.push(t, expert).map_err(RunError::Batch)?;
    log.append(t, expert)?;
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
    /// This process's lock on the run directory, held while the run writes.
    _lock: DirLock,
    agent: Agent,
    state: OnlineState,
    metrics: MetricsWriter,
    checkpoints: Checkpoints,
    buffer: ReplayBuffer,
    log: BufferLog,
    slots: Vec<Slot>,
    evaluator: Evaluator,
    segment_start: Instant,
    wall_before: f64,
    start_env_steps: u64,
    start_updates: u64,
    train_before: f64,
    last_checkpoint: Option<(u64, u64)>,
}

/// The metrics columns of an online run of `agent`.
fn columns(agent: &Agent) -> Vec<&'static str> {
    agent
        .metric_names()
        .iter()
        .chain(ONLINE_COLUMNS)
        .chain(RUN_COLUMNS)
        .chain(&[TIME_ENV_STEPS_PER_S])
        .copied()
        .collect()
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
        // What can refuse the configuration, before anything is written.
        let evaluator = Evaluator::new(
            env_config.clone(),
            EvalSettings::from_config(config, plan.threads),
        )?;
        let lock = lock_run_dir(dir, plan.spec.start)?;
        let checkpoints = Checkpoints::new(dir, KEEP_CHECKPOINTS);
        let mut buffer =
            ReplayBuffer::with_capacity(h, online.buffer_capacity).map_err(RunError::Batch)?;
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
            threads: plan.threads,
            version: env!("CARGO_PKG_VERSION").to_string(),
        };
        let resumed = plan.spec.start == StartMode::Resume;
        let (agent, state, metrics, log) = if resumed {
            let from = plan
                .resume_from
                .as_ref()
                .ok_or_else(|| RunError::NothingToResume { path: dir.clone() })?;
            let loaded = load_checkpoint(from, &plan.device)?;
            let n = loaded.agent.metric_names().len();
            let mut state = OnlineState::from_extra(&loaded.extra, n, online.envs, &loaded.dir)?;
            raise_threshold(dir, plan.spec.threshold, &mut state)?;
            let metrics = MetricsWriter::resume(dir, &columns(&loaded.agent), state.env_steps)?;
            let log = BufferLog::resume(&dir.join(BUFFER_FILE), state.buffer_records, &mut buffer)?;
            (loaded.agent, state, metrics, log)
        } else {
            if plan.spec.start == StartMode::Replace {
                clear_run_dir(dir)?;
            }
            std::fs::create_dir_all(dir).map_err(|e| AgentError::io("create", dir, e))?;
            let agent = Agent::new(config, &plan.device)?;
            let state = OnlineState::new(agent.metric_names().len());
            let metrics = MetricsWriter::create(dir, &columns(&agent))?;
            let log = BufferLog::create(&dir.join(BUFFER_FILE), h)?;
            (agent, state, metrics, log)
        };
        write_json(&dir.join(CONFIG_FILE), config)?;
        write_json(&dir.join(RUN_FILE), &origin)?;
        let mut trainer = Self {
            plan,
            _lock: lock,
            start_env_steps: state.env_steps,
            start_updates: agent.step(),
            agent,
            wall_before: state.wall_s,
            train_before: state.train_s,
            state,
            metrics,
            checkpoints,
            buffer,
            log,
            slots: Vec::new(),
            evaluator,
            segment_start: Instant::now(),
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
        trainer._lock.discard_on_drop(false);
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
        let mut vec_env = VecEnv::new(env.clone(), slots, self.plan.threads)?;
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
                        path: self.checkpoints.dir().to_path_buf(),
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
            if self
                .plan
                .stop
                .as_ref()
                .is_some_and(|s| s.load(Ordering::SeqCst))
            {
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
                record.push((EVAL_RETURN, eval.mean_return));
                record.push((EVAL_SUCCESS, eval.success_rate));
                record.push((EVAL_LENGTH, eval.mean_length));
                let best = self
                    .state
                    .best()
                    .map_or(eval.mean_return, |b| b.mean_return);
                record.push((EVAL_BEST_RETURN, best));
                reached = self
                    .plan
                    .spec
                    .threshold
                    .is_some_and(|t| eval.mean_return > t);
                if reached {
                    self.state.reached = Some(eval.into());
                }
            }
            self.state.wall_s = self.wall_before + self.segment_start.elapsed().as_secs_f64();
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
        let frame = OBS_CHANNELS * h * h;
        let mut stacked = vec![0.0f32; n * frame];
        for (slot, chunk) in self.slots.iter().zip(stacked.chunks_mut(frame)) {
            slot.obs.write_channels(chunk);
        }
        let device = self.plan.device.clone();
        let obs =
            Tensor::<4>::from_data(TensorData::new(stacked, [n, OBS_CHANNELS, h, h]), &device);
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
        let batch = sample_batch(&self.buffer, config, config.online.batch_size, update)
            .map_err(RunError::Batch)?;
        let tensors = TensorBatch::from_data_batch(&batch, &self.plan.device)?;
        let scalars = match self.agent.update(&tensors) {
            Ok(s) => s,
            Err(e @ AgentError::NonFiniteLoss { .. }) => return Err(self.diverged(e)),
            Err(e) => return Err(e.into()),
        };
        let spent = timer.elapsed().as_secs_f64();
        self.state.train_s += spent;
        self.state.window_train_s += spent;
        self.state.window_wall_s += spent;
        self.state.window_updates += 1;
        for (sum, (_, v)) in self.state.window_sums.iter_mut().zip(&scalars) {
            sum.0 += v;
        }
        Ok(())
    }

    /// The window's means into `record`, and a fresh window.
    fn window_record(&mut self, record: &mut Vec<(&'static str, f64)>) {
        let s = &mut self.state;
        if s.window_updates > 0 {
            let n = s.window_updates as f64;
            for (name, sum) in self.agent.metric_names().iter().zip(&s.window_sums) {
                record.push((name, sum.0 / n));
            }
            record.push((TIME_UPDATES_PER_S, n / s.window_train_s.max(1e-9)));
        }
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
        s.window_updates = 0;
        s.window_sums.fill(Exact(0.0));
        s.window_train_s = 0.0;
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
        let total = self.evaluator.settings().episodes;
        let mut report = self.progress(OnlinePhase::Evaluating { done: 0, total });
        progress(&report);
        let policy = self.agent.policy();
        let result = self.evaluator.run(&policy, |done, total| {
            report.phase = OnlinePhase::Evaluating { done, total };
            progress(&report);
        })?;
        let eval = EvalRecord {
            step: self.state.env_steps,
            mean_return: result.mean_return,
            success_rate: result.success_rate,
            mean_length: result.mean_length,
        };
        self.state.evals.push(eval.into());
        self.state.eval_s += timer.elapsed().as_secs_f64();
        Ok(eval)
    }

    fn extra(&self) -> Result<serde_json::Value, RunError> {
        serde_json::to_value(&self.state).map_err(|e| {
            RunError::Agent(AgentError::Json {
                action: "serialise the online-loop state for",
                path: self.checkpoints.dir().to_path_buf(),
                source: e,
            })
        })
    }

    /// Writes a checkpoint covering the buffer log as it stands.
    fn checkpoint(&mut self) -> Result<(), RunError> {
        self.log.sync()?;
        self.state.buffer_records = self.log.records;
        self.state.slots = self.slots.iter().map(|s| s.state.clone()).collect();
        self.state.wall_s = self.wall_before + self.segment_start.elapsed().as_secs_f64();
        let extra = self.extra()?;
        self.checkpoints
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
        let dir = &self.plan.spec.run_dir;
        let checkpoint = match self.checkpoints.latest() {
            Ok(Some(path)) => path.display().to_string(),
            Ok(None) => "none".into(),
            Err(e) => format!("unreadable ({e})"),
        };
        let summary = self.summary(OnlineStatus::Diverged, Some(error.to_string()));
        if let Err(e) = summary.write(dir) {
            return e.into();
        }
        RunError::Diverged {
            cause: Box::new(error),
            previous: self.agent.step(),
            run_dir: dir.clone(),
            checkpoint,
        }
    }

    fn progress(&self, phase: OnlinePhase) -> OnlineProgress {
        let wall = self.segment_start.elapsed().as_secs_f64();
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
            last_eval: self.state.last(),
            best_eval: self.state.best(),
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
            best_eval: self.state.best(),
            last_eval: self.state.last(),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::evaluate;
    use crate::testutil::online::{plan, quiet, run_dir, spec};
    use crate::testutil::{
        csv_without_time, fixed_batch, jsonl_without_time, read, weight_tensors,
    };

    /// SACfD improves its greedy evaluation return over a fixed budget from
    /// the start: drawer opening (the shortest expert episodes, 9 steps) at
    /// 32 px with kinematic fingers and a 15-step limit, 30 expert episodes
    /// of which the 20 evaluation scenes are the first (the same seeds), one
    /// environment, 1600 environment steps = 1600 updates at lr 1e-3, no
    /// augmentation. Deterministic (one thread, fixed seeds). When written
    /// (6 evaluation scenes): 0 at the start, 0.155 (1 success in 6) at the
    /// end; with the capped tanh log-det and Xavier CNN init (issue 12) those
    /// 6 scenes gave 0 and 0, and 20 scenes give 0 → 0.094 (2 in 20). Slow
    /// (1600 updates: about a minute on an idle core), hence ignored by default.
    #[test]
    #[ignore]
    fn sacfd_improves_its_evaluation_return_from_the_start() {
        let dir = run_dir("improves");
        let overrides = [
            "env.task=drawer_opening",
            "env.finger_model=kinematic",
            "env.max_steps=15",
            "online.envs=1",
            "online.batch_size=32",
            "online.expert_episodes=30",
            "online.expert_seed_base=1000000",
            "online.buffer_capacity=5000",
            "online.eval_every=1600",
            "online.log_every=400",
            "online.max_env_steps=1600",
            "eval.episodes=20",
            "eval.envs=10",
            "train.lr=1e-3",
            "augment.enabled=false",
        ];
        let plan = plan(spec(&dir, &overrides, StartMode::Fresh, None));
        assert_eq!(
            plan.config.eval.seed_base, plan.config.online.expert_seed_base,
            "the evaluation scenes are demonstrated"
        );
        let fresh = Agent::new(&plan.config, &plan.device).unwrap();
        let env = sim_env_config(&plan.config.env);
        let settings = EvalSettings::from_config(&plan.config, 1);
        let start = evaluate(&fresh.policy(), &env, &settings, |_, _| {}).unwrap();
        let s = train_online(&plan, &mut quiet).unwrap();
        assert_eq!((s.status, s.updates), (OnlineStatus::Complete, 1600));
        let end = s.last_eval.unwrap();
        assert!(
            end.mean_return > start.mean_return,
            "return {} at the start, {} after 1600 env steps",
            start.mean_return,
            end.mean_return
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Timers and parameter ids out of a checkpoint's state.json.
    fn state_without_times(dir: &Path) -> serde_json::Value {
        let mut v: serde_json::Value =
            serde_json::from_str(&read(&dir.join("state.json"))).unwrap();
        v.as_object_mut().unwrap().remove("param_ids").unwrap();
        let extra = v["extra"].as_object_mut().unwrap();
        for key in [
            "window_train_s",
            "window_wall_s",
            "train_s",
            "env_s",
            "eval_s",
            "wall_s",
        ] {
            extra.remove(key).expect("a timer");
        }
        v
    }

    fn without_times(mut s: OnlineSummary) -> OnlineSummary {
        (s.wall_s, s.train_s, s.env_s, s.eval_s) = (0.0, 0.0, 0.0, 0.0);
        s
    }

    /// Settings of the loop tests: 2 environments, 2 expert episodes, a
    /// buffer small enough to wrap (the expert episodes are evicted).
    const LOOP: &[&str] = &[
        "online.max_env_steps=40",
        "online.eval_every=20",
        "online.log_every=10",
        "online.buffer_capacity=40",
        "eval.episodes=2",
    ];

    /// A run stopped mid-episode (and with a wrapped buffer) and resumed
    /// from its directory alone ends bitwise as the uninterrupted run: the
    /// metrics, the summary, the buffer log, the checkpoint's weights and
    /// loop state, and — Adam's moments included — the losses of further
    /// updates.
    #[test]
    fn a_resumed_online_run_ends_identical_to_an_uninterrupted_one() {
        let whole = run_dir("whole");
        let a = train_online(
            &plan(spec(&whole, LOOP, StartMode::Fresh, None)),
            &mut quiet,
        )
        .unwrap();
        assert_eq!(a.status, OnlineStatus::Complete);
        assert_eq!((a.env_steps, a.evaluations), (40, 2));
        assert!(
            a.buffer_transitions == 40 && a.expert_transitions < 40,
            "{a:?}"
        );

        let split = run_dir("split");
        let flag = Arc::new(AtomicBool::new(false));
        let first = plan(spec(&split, LOOP, StartMode::Fresh, None)).with_stop(flag.clone());
        let stopped = train_online(&first, &mut |p: &OnlineProgress| {
            if p.env_steps >= 14 {
                flag.store(true, Ordering::SeqCst);
            }
        })
        .unwrap();
        assert_eq!(stopped.status, OnlineStatus::Interrupted);
        assert_eq!(stopped.env_steps, 14);
        let resumed =
            OnlinePlan::new(OnlineSpec::of_run_dir(&split).unwrap(), Device::default()).unwrap();
        let b = train_online(&resumed, &mut quiet).unwrap();

        assert_eq!(without_times(a), without_times(b));
        assert_eq!(csv_without_time(&whole), csv_without_time(&split));
        assert_eq!(jsonl_without_time(&whole), jsonl_without_time(&split));
        let log = |d: &Path| std::fs::read(d.join(BUFFER_FILE)).unwrap();
        assert!(log(&whole) == log(&split), "buffer logs differ");
        let latest = |d: &Path| Checkpoints::new(d, 1).latest().unwrap().unwrap();
        let (la, lb) = (latest(&whole), latest(&split));
        assert_eq!(la.file_name(), lb.file_name());
        assert_eq!(weight_tensors(&la), weight_tensors(&lb));
        assert_eq!(state_without_times(&la), state_without_times(&lb));
        let device = Device::default();
        let continued = |dir: &Path| {
            let loaded = crate::checkpoint::load_checkpoint(dir, &device).unwrap();
            let (bs, h) = (loaded.config.online.batch_size, loaded.config.env.obs_size);
            let mut agent = loaded.agent;
            (0..2)
                .map(|k| {
                    let (batch, _) = fixed_batch(50 + k, bs, h, &device);
                    let flags: Vec<bool> = (0..bs).map(|i| i % 2 == 0).collect();
                    agent.update(&batch.with_expert(&flags).unwrap()).unwrap()
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(continued(&la), continued(&lb), "losses of further updates");
        for d in [whole, split] {
            std::fs::remove_dir_all(d).unwrap();
        }
    }

    /// A run stopped at a low threshold and resumed with a higher one ends
    /// bitwise as a run started for the higher one (so one run yields the
    /// near-random and then the medium policy); the checkpoint that reached
    /// the low one is kept aside, and lowering a threshold is refused.
    #[test]
    fn raising_the_threshold_continues_as_a_run_started_for_it() {
        let (low, high) = (-1.0, 1e9);
        let direct = run_dir("high");
        let a = train_online(
            &plan(spec(&direct, LOOP, StartMode::Fresh, Some(high))),
            &mut quiet,
        )
        .unwrap();
        assert_eq!((a.status, a.env_steps), (OnlineStatus::Exhausted, 40));

        let raised = run_dir("raised");
        let first = train_online(
            &plan(spec(&raised, LOOP, StartMode::Fresh, Some(low))),
            &mut quiet,
        )
        .unwrap();
        assert_eq!((first.status, first.env_steps), (OnlineStatus::Reached, 20));
        let mut lower = OnlineSpec::of_run_dir(&raised).unwrap();
        lower.threshold = Some(low - 1.0);
        let err = OnlinePlan::new(lower, Device::default()).unwrap_err();
        assert!(err.to_string().contains("can only be raised"), "{err}");

        let mut higher = OnlineSpec::of_run_dir(&raised).unwrap();
        higher.threshold = Some(high);
        let resumed = OnlinePlan::new(higher, Device::default()).unwrap();
        assert!(
            resumed.notes.iter().any(|n| n.contains("rises")),
            "{:?}",
            resumed.notes
        );
        let b = train_online(&resumed, &mut quiet).unwrap();
        assert_eq!(without_times(a), without_times(b));
        assert_eq!(csv_without_time(&direct), csv_without_time(&raised));
        let log = |d: &Path| std::fs::read(d.join(BUFFER_FILE)).unwrap();
        assert!(log(&direct) == log(&raised), "buffer logs differ");
        let latest = |d: &Path| Checkpoints::new(d, 1).latest().unwrap().unwrap();
        assert_eq!(
            weight_tensors(&latest(&direct)),
            weight_tensors(&latest(&raised))
        );
        assert!(!raised.join(REACHED_DIR).exists());
        let aside = raised_reached_dir(&raised, low);
        assert!(Checkpoints::new(&aside, 1).latest().unwrap().is_some());
        for d in [direct, raised] {
            std::fs::remove_dir_all(d).unwrap();
        }
    }

    /// The buffer log holds every transition pushed, the expert ones first
    /// and flagged; resuming it at a record count rebuilds the same buffer and
    /// cuts the records after it.
    #[test]
    fn the_buffer_log_rebuilds_the_buffer_and_cuts_the_rest() {
        let dir = run_dir("log");
        let s = train_online(
            &plan(spec(
                &dir,
                &["online.max_env_steps=6", "online.eval_every=100"],
                StartMode::Fresh,
                None,
            )),
            &mut quiet,
        )
        .unwrap();
        let path = dir.join(BUFFER_FILE);
        let total = s.buffer_transitions as u64;
        let experts = s.expert_transitions as u64;
        assert_eq!(total, experts + 6);
        let rec = BufferLog::record_len(32);
        assert_eq!(
            std::fs::metadata(&path).unwrap().len(),
            LOG_HEADER + total * rec
        );
        let mut full = ReplayBuffer::new(32);
        BufferLog::resume(&path, total, &mut full).unwrap();
        assert_eq!(
            (full.len(), full.expert_count()),
            (total as usize, experts as usize)
        );
        assert!((0..full.len()).all(|i| full.get(i).1 == (i < experts as usize)));
        let mut part = ReplayBuffer::new(32);
        let log = BufferLog::resume(&path, experts + 2, &mut part).unwrap();
        assert_eq!(log.records, experts + 2);
        assert_eq!(
            std::fs::metadata(&path).unwrap().len(),
            LOG_HEADER + (experts + 2) * rec
        );
        for i in 0..part.len() {
            assert_eq!(part.get(i), full.get(i), "transition {i}");
        }
        let e = BufferLog::resume(&path, experts + 3, &mut ReplayBuffer::new(32))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("fewer than"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
