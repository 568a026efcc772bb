//! The offline training loop: sample → augment → update → log → evaluate →
//! checkpoint, with exact resume.
//!
//! A run is described in two stages, as the CLI gathers it ([`RunSpec`]:
//! config source, overrides, dataset, run directory, start mode, threads)
//! and then validated into a [`TrainPlan`] before any work: the dataset is
//! read and checked, the configuration resolved against it, and the run
//! directory checked for the start mode. [`train`] then runs the plan.
//!
//! # The loop
//! Update `u` (1-based) draws a uniform batch of `train.batch_size`
//! transitions from the dataset's [`ReplayBuffer`], rotates each transition
//! (`augment.rotation`: a continuous SO(2) angle, or a random C_N element)
//! when `augment.enabled`, expands the batch N× by the C_N rotations when
//! `augment.expand_cn` (N = `nets.group_order`), and calls
//! [`Agent::update`]. Every `train.log_every` updates the means of the
//! update's scalars over that window are recorded; every `eval.every`
//! updates and after the last one the greedy policy is evaluated on the
//! fixed evaluation seeds ([`crate::eval`]). A checkpoint is written at the
//! start, every `train.checkpoint_every` updates, after each evaluation and
//! at the end; the best evaluation's checkpoint is kept in `best/`.
//!
//! # Randomness and resume
//! The batch of update `u` comes from generators seeded by `(seed, u)`
//! alone (one stream for the indices, one for the angles), so resuming needs
//! no sampler state: a run resumed from the checkpoint of update `k` draws
//! for `k + 1, …` exactly the batches the uninterrupted run drew. The agent's
//! own generator, its networks and Adam moments come back from the
//! checkpoint, the loop's state (evaluation history, the partial logging
//! window, timers) from the checkpoint's `extra`, and records after `k` are
//! cut from the metrics files. The result is bitwise the uninterrupted run
//! (for the same thread count), except the `time/*` columns.
//!
//! # Threads
//! `threads` (0: one per core) sizes one rayon pool that the whole loop runs
//! in, so burn-flex's parallel kernels use exactly that many threads; the
//! evaluation environments are stepped on their own pool of the same size
//! (training and evaluation alternate, so about `threads` cores are busy).
//! Numbers are reproducible for a given thread count; the simulator's do not
//! depend on it, the gradient kernels' last bits may.
//!
//! # Stopping
//! Setting the plan's `stop` flag (the CLI does on Ctrl-C) ends the run at
//! the next update boundary after writing a checkpoint; `--resume` continues
//! it. A killed run loses at most `train.checkpoint_every` updates. A
//! non-finite loss stops the run with [`RunError::Diverged`]: the update is
//! not applied, nothing written is touched, and `summary.json` says so.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::tensor::Device;
use equirl_data::minari::{Expect, read_dataset};
use equirl_data::{Batch, Dataset, DatasetMeta, ReplayBuffer, Sampler, expand_cn, rotate_batch};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::algos::Agent;
use crate::batch::TensorBatch;
use crate::checkpoint::{Checkpoints, load_checkpoint};
use crate::config::{RotationKind, RunConfig, load_config};
use crate::error::AgentError;
use crate::eval::{EvalSettings, Evaluator, sim_env_config};
use crate::lock::DirLock;
use crate::metrics::{
    EVAL_BEST_RETURN, EVAL_LENGTH, EVAL_RETURN, EVAL_SUCCESS, MetricsWriter, RUN_COLUMNS,
    TIME_UPDATES_PER_S, TIME_WALL,
};
use crate::run::{
    BEST_DIR, CONFIG_FILE, DatasetFingerprint, EvalRecord, RunError, RunOrigin, RunStatus,
    RunSummary, check_fresh_dir, clear_run_dir, lock_run_dir, read_json, write_json,
};

// The dataset's transitions are the networks' inputs as they are.
const _: () = assert!(equirl_data::ACTION_DIM == crate::nets::ACTION_DIM);
const _: () = assert!(equirl_data::OBS_CHANNELS == crate::nets::OBS_CHANNELS);

/// Regular checkpoints kept in `checkpoints/` (the newest ones).
pub const KEEP_CHECKPOINTS: usize = 2;

/// How batches are drawn; stored in checkpoints so a build that draws
/// differently refuses to resume a run instead of silently changing it.
const SAMPLING_SCHEME: &str =
    "per-update ChaCha8 streams: indices seeded by (seed, update, 0), angles by (seed, update, 1)";

/// Version of the loop state stored in a checkpoint's `extra`.
const LOOP_STATE_FORMAT: u32 = 1;

/// How a run starts in its directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StartMode {
    /// A new run; the directory must be absent or empty.
    Fresh,
    /// A new run replacing an earlier run's files (`--force`).
    Replace,
    /// Continue from the directory's latest checkpoint (`--resume`).
    Resume,
}

/// What a training run is asked to do, before validation.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    /// Preset name (`paper`, `cpu`, `tiny`) or path to a TOML config.
    pub source: String,
    /// `dotted.key=value` overrides, applied in order.
    pub overrides: Vec<String>,
    /// The dataset directory.
    pub dataset: PathBuf,
    /// The run directory.
    pub run_dir: PathBuf,
    /// Fresh, replace or resume.
    pub start: StartMode,
    /// Worker threads (0: one per core).
    pub threads: usize,
    /// Read the dataset and the checkpoint without checking their recorded
    /// checksums (`--no-verify`).
    pub skip_checksums: bool,
}

impl RunSpec {
    /// The spec an existing run was started with (its `run.json`), to resume it.
    pub fn of_run_dir(run_dir: &Path) -> Result<Self, RunError> {
        let origin = RunOrigin::read(run_dir)?;
        Ok(Self {
            dataset: origin.dataset_path(),
            source: origin.source,
            overrides: origin.overrides,
            run_dir: run_dir.to_path_buf(),
            start: StartMode::Resume,
            threads: origin.threads,
            skip_checksums: false,
        })
    }
}

/// A validated training run: the resolved configuration, the dataset in
/// memory, and where and how to run.
#[derive(Debug, Clone)]
pub struct TrainPlan {
    /// The request.
    pub spec: RunSpec,
    /// The configuration after overrides and dataset-derived values.
    pub config: RunConfig,
    /// The dataset, read and validated.
    pub dataset: Dataset,
    /// Values taken from the dataset and other things worth telling the user.
    pub notes: Vec<String>,
    /// Worker threads (resolved: at least 1).
    pub threads: usize,
    /// The device networks live on (training uses its autodiff form).
    pub device: Device,
    /// When set, the run stops at the next update boundary after a checkpoint.
    pub stop: Option<Arc<AtomicBool>>,
    /// The checkpoint a resume continues from: the newest intact one.
    pub resume_from: Option<PathBuf>,
}

impl TrainPlan {
    /// Reads the dataset, resolves the configuration against it and checks
    /// the run directory for the start mode. Nothing is written.
    pub fn new(spec: RunSpec, device: Device) -> Result<Self, RunError> {
        let expect = Expect {
            skip_checksums: spec.skip_checksums,
            ..Expect::default()
        };
        let dataset = read_dataset(&spec.dataset, &expect).map_err(|e| RunError::Dataset {
            path: spec.dataset.clone(),
            source: e,
        })?;
        let (config, mut notes) =
            resolve_config(&spec.source, &spec.overrides, dataset.meta(), &spec.dataset)?;
        let threads = resolve_threads(spec.threads)?;
        check_batch_fits(config.train.batch_size, config.env.obs_size)?;
        let transitions = dataset.total_steps();
        if config.train.batch_size > transitions {
            notes.push(format!(
                "train.batch_size {} is more than the dataset's {transitions} transitions: \
                 batches repeat transitions (sampling is with replacement)",
                config.train.batch_size
            ));
        }
        let mut resume_from = None;
        match spec.start {
            StartMode::Fresh => check_fresh_dir(&spec.run_dir, false)?,
            StartMode::Replace => check_fresh_dir(&spec.run_dir, true)?,
            StartMode::Resume => {
                check_resumable(&spec.run_dir, &config, &dataset, threads, &mut notes)?;
                resume_from = Some(resume_point(
                    &spec.run_dir,
                    !spec.skip_checksums,
                    &mut notes,
                )?);
            }
        }
        Ok(Self {
            spec,
            config,
            dataset,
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

/// The checkpoint a resume of `run_dir` continues from: the newest intact
/// one ([`Checkpoints::newest_intact`]); a sentence for each one skipped
/// goes into `notes`.
pub(crate) fn resume_point(
    run_dir: &Path,
    verify: bool,
    notes: &mut Vec<String>,
) -> Result<PathBuf, RunError> {
    let (dir, skipped) = Checkpoints::new(run_dir, KEEP_CHECKPOINTS)
        .newest_intact(verify)?
        .ok_or_else(|| RunError::NothingToResume {
            path: run_dir.to_path_buf(),
        })?;
    notes.extend(skipped);
    Ok(dir)
}

/// A thread-count option resolved (`0`: one per core), refused beyond
/// [`equirl_sim::limits::max_threads`] before any thread is spawned.
pub(crate) fn resolve_threads(threads: usize) -> Result<usize, RunError> {
    equirl_sim::limits::resolve_threads(threads).map_err(|e| RunError::Usage(e.to_string()))
}

/// Refuses a batch whose observations alone (states and next states) would
/// not fit in the memory available, before the first update allocates it.
pub(crate) fn check_batch_fits(batch_size: usize, obs_size: usize) -> Result<(), RunError> {
    let obs_bytes =
        (equirl_data::OBS_CHANNELS * obs_size * obs_size * std::mem::size_of::<f32>()) as u128;
    equirl_sim::limits::check_memory(
        &format!("a training batch of {batch_size} (its observations and next observations)"),
        2 * batch_size as u128 * obs_bytes,
    )
    .map_err(|e| RunError::Usage(e.to_string()))
}

/// Where a running training run stands, for progress displays.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainProgress {
    /// Updates applied.
    pub step: u64,
    /// Updates the run is configured for.
    pub updates: u64,
    /// Updates per second of training time in this process.
    pub updates_per_s: f64,
    /// The latest evaluation.
    pub last_eval: Option<EvalRecord>,
    /// The best evaluation so far.
    pub best_eval: Option<EvalRecord>,
    /// What the loop is doing.
    pub phase: Phase,
}

/// What the training loop is doing when it reports progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Between updates.
    Updating,
    /// Evaluating: `done` of `total` episodes finished.
    Evaluating {
        /// Finished episodes.
        done: usize,
        /// Episodes of the evaluation.
        total: usize,
    },
}

/// Runs a plan to its end (or its stop flag) and returns the final summary,
/// also written to `summary.json`.
pub fn train(
    plan: &TrainPlan,
    progress: &mut (dyn FnMut(&TrainProgress) + Send),
) -> Result<RunSummary, RunError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(plan.threads)
        .build()
        .map_err(|e| RunError::Threads {
            threads: plan.threads,
            message: e.to_string(),
        })?;
    pool.install(|| Trainer::start(plan)?.run(progress))
}

/// Resolves a run's configuration against the dataset it trains on.
///
/// The task, observation size and rotation step (`drot`, which fixes what a
/// dataset action means) are the dataset's: where an embedded preset says
/// otherwise the dataset's value replaces it (with a note), but a value set
/// explicitly — by an override, or anywhere in a config file given by path —
/// that disagrees is an error naming both. Other collection settings that
/// differ (time limit, finger model) only give a note: they concern the
/// evaluation environment, which the config defines.
pub fn resolve_config(
    source: &str,
    overrides: &[String],
    meta: &DatasetMeta,
    dataset_path: &Path,
) -> Result<(RunConfig, Vec<String>), RunError> {
    let mut config = load_config(source, overrides)?;
    let from_file = source.contains(['/', '\\']) || source.ends_with(".toml");
    let explicit = |key: &str| {
        from_file
            || overrides
                .iter()
                .any(|o| o.split_once('=').is_some_and(|(k, _)| k.trim() == key))
    };
    let mut notes = Vec::new();
    let mut reconcile = |key: &'static str, config_value: String, dataset_value: String| {
        if config_value == dataset_value {
            Ok(false)
        } else if explicit(key) {
            Err(RunError::DatasetMismatch {
                key,
                config: config_value,
                dataset: dataset_value,
                path: dataset_path.to_path_buf(),
            })
        } else {
            notes.push(format!(
                "{key} = {dataset_value} from the dataset (preset `{source}` has {config_value})"
            ));
            Ok(true)
        }
    };
    let dataset_task = meta.task;
    if reconcile(
        "env.task",
        name_of(&config.env.task),
        name_of(&dataset_task),
    )? {
        config.env.task = dataset_task;
    }
    if reconcile(
        "env.obs_size",
        config.env.obs_size.to_string(),
        meta.obs_size.to_string(),
    )? {
        config.env.obs_size = meta.obs_size;
    }
    let collected = &meta.env_config;
    // The simulator keeps drot in f32: compare at that precision.
    if let Some(drot) = collected.get("drot").and_then(|v| v.as_f64())
        && reconcile(
            "env.drot",
            (config.env.drot as f32).to_string(),
            (drot as f32).to_string(),
        )?
    {
        config.env.drot = drot;
    }
    let eval_env = sim_env_config(&config.env);
    if let Some(steps) = collected.get("max_steps").and_then(|v| v.as_u64())
        && steps != u64::from(eval_env.max_steps)
    {
        notes.push(format!(
            "the dataset was collected with a {steps}-step time limit; evaluation uses \
             env.max_steps = {}",
            eval_env.max_steps
        ));
    }
    if let Some(model) = collected.get("finger_model").and_then(|v| v.as_str())
        && model != name_of(&config.env.finger_model)
    {
        notes.push(format!(
            "the dataset was collected with {model} fingers; evaluation uses {}",
            name_of(&config.env.finger_model)
        ));
    }
    config.validate()?;
    eval_env.validate()?;
    Ok((config, notes))
}

/// The serde (snake_case) name of a unit enum value.
pub fn name_of<T: Serialize>(value: &T) -> String {
    serde_json::to_value(value)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// What identifies a dataset in `run.json`.
fn fingerprint(dataset: &Dataset) -> DatasetFingerprint {
    DatasetFingerprint {
        dataset_id: dataset.meta().dataset_id.clone(),
        episodes: dataset.episodes().len(),
        transitions: dataset.total_steps(),
        mean_return: dataset.mean_return(),
    }
}

/// Checks that `run_dir` holds a run this configuration and dataset continue.
fn check_resumable(
    run_dir: &Path,
    config: &RunConfig,
    dataset: &Dataset,
    threads: usize,
    notes: &mut Vec<String>,
) -> Result<(), RunError> {
    // Extending (or shortening) a run is what resuming with --updates is for.
    let mut differences = resume_differences(run_dir, config, "train.updates")?;
    let origin = RunOrigin::read(run_dir)?;
    let now = fingerprint(dataset);
    if origin.fingerprint != now {
        differences.push(format!(
            "dataset: saved {:?}, now {:?}",
            origin.fingerprint, now
        ));
    }
    if !differences.is_empty() {
        return Err(RunError::ResumeMismatch {
            path: run_dir.to_path_buf(),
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

/// Checks that `run_dir` has a complete checkpoint and lists how `config`
/// differs from the run's saved one (`key: saved A, now B`), leaving out
/// `extendable`, the one key a resume may change.
pub(crate) fn resume_differences(
    run_dir: &Path,
    config: &RunConfig,
    extendable: &str,
) -> Result<Vec<String>, RunError> {
    if Checkpoints::new(run_dir, KEEP_CHECKPOINTS)
        .newest_intact(false)?
        .is_none()
    {
        return Err(RunError::NothingToResume {
            path: run_dir.to_path_buf(),
        });
    }
    // Both sides as text through the same parser, so equal configs compare
    // equal whatever the parser does with the last digit of a float.
    read_run_config(run_dir)?;
    let saved_path = run_dir.join(CONFIG_FILE);
    let saved: serde_json::Value = read_json(&saved_path)?;
    let now: serde_json::Value =
        serde_json::from_str(&config.to_json()?).map_err(|e| AgentError::Json {
            action: "re-read the resolved config for",
            path: saved_path.clone(),
            source: e,
        })?;
    let mut differences = Vec::new();
    diff_json("", &saved, &now, &mut differences);
    let extendable = format!("{extendable}:");
    differences.retain(|d| !d.starts_with(&extendable));
    Ok(differences)
}

/// Leaf-by-leaf differences of two JSON values, as `key: saved A, now B`.
fn diff_json(
    prefix: &str,
    saved: &serde_json::Value,
    now: &serde_json::Value,
    out: &mut Vec<String>,
) {
    match (saved, now) {
        (serde_json::Value::Object(a), serde_json::Value::Object(b)) => {
            let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
            keys.sort();
            keys.dedup();
            for key in keys {
                let path = if prefix.is_empty() {
                    key.clone()
                } else {
                    format!("{prefix}.{key}")
                };
                let null = serde_json::Value::Null;
                diff_json(
                    &path,
                    a.get(key).unwrap_or(&null),
                    b.get(key).unwrap_or(&null),
                    out,
                );
            }
        }
        (a, b) if a != b => out.push(format!("{prefix}: saved {a}, now {b}")),
        _ => {}
    }
}

/// Splitmix64's finaliser: decorrelates nearby seeds.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of stream `stream` of update `update` of a run of seed `seed`.
pub(crate) fn update_seed(seed: u64, update: u64, stream: u64) -> u64 {
    mix(mix(mix(seed) ^ update) ^ stream)
}

/// The (augmented) training batch of update `update` (1-based): a function
/// of the buffer, the configuration and `update` only.
pub fn training_batch(
    buffer: &ReplayBuffer,
    config: &RunConfig,
    update: u64,
) -> Result<Batch, equirl_data::DataError> {
    sample_batch(buffer, config, config.train.batch_size, update)
}

/// [`training_batch`] with `batch_size` transitions (the online loop draws
/// `online.batch_size`).
pub(crate) fn sample_batch(
    buffer: &ReplayBuffer,
    config: &RunConfig,
    batch_size: usize,
    update: u64,
) -> Result<Batch, equirl_data::DataError> {
    let mut sampler = Sampler::new(update_seed(config.seed, update, 0));
    let mut batch = sampler.sample(buffer, batch_size)?;
    let augment = &config.augment;
    if augment.enabled {
        let mut rng = ChaCha8Rng::seed_from_u64(update_seed(config.seed, update, 1));
        let n = config.nets.group_order;
        let angles: Vec<f64> = (0..batch.len())
            .map(|_| match augment.rotation {
                RotationKind::So2 => rng.random::<f64>() * std::f64::consts::TAU,
                RotationKind::Cn => {
                    std::f64::consts::TAU * rng.random_range(0..n) as f64 / n as f64
                }
            })
            .collect();
        rotate_batch(&mut batch, &angles)?;
    }
    if augment.expand_cn {
        batch = expand_cn(&batch, config.nets.group_order)?;
    }
    Ok(batch)
}

/// An f64 stored in JSON as its shortest round-trip decimal string: serde_json's
/// default float parser may land one ulp off, and a resumed run must continue
/// from exactly the numbers the interrupted one had.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Exact(pub(crate) f64);

impl Serialize for Exact {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format!("{:?}", self.0))
    }
}

impl<'de> Deserialize<'de> for Exact {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse()
            .map(Exact)
            .map_err(|e| serde::de::Error::custom(format!("{text:?} is not a number: {e}")))
    }
}

/// An [`EvalRecord`] with exact floats.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct StoredEval {
    step: u64,
    pub(crate) mean_return: Exact,
    success_rate: Exact,
    mean_length: Exact,
}

impl From<EvalRecord> for StoredEval {
    fn from(e: EvalRecord) -> Self {
        Self {
            step: e.step,
            mean_return: Exact(e.mean_return),
            success_rate: Exact(e.success_rate),
            mean_length: Exact(e.mean_length),
        }
    }
}

impl From<StoredEval> for EvalRecord {
    fn from(e: StoredEval) -> Self {
        Self {
            step: e.step,
            mean_return: e.mean_return.0,
            success_rate: e.success_rate.0,
            mean_length: e.mean_length.0,
        }
    }
}

/// The latest of stored evaluations.
pub(crate) fn last_eval(evals: &[StoredEval]) -> Option<EvalRecord> {
    evals.last().map(|&e| e.into())
}

/// The stored evaluation with the highest mean return (the earliest on ties).
pub(crate) fn best_eval(evals: &[StoredEval]) -> Option<EvalRecord> {
    evals
        .iter()
        .map(|&e| EvalRecord::from(e))
        .reduce(|best, e| {
            if e.mean_return > best.mean_return {
                e
            } else {
                best
            }
        })
}

/// The loop's own state, saved in every checkpoint's `extra`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LoopState {
    format: u32,
    sampling: String,
    /// Every evaluation so far.
    evals: Vec<StoredEval>,
    /// Updates in the current logging window and the sums of their scalars
    /// (in the agent's metric order).
    window_count: u64,
    window_sums: Vec<Exact>,
    /// Training seconds spent in the current window (timers need no exactness).
    window_train_s: f64,
    /// Training seconds and wall seconds so far.
    train_s: f64,
    wall_s: f64,
}

impl LoopState {
    fn new(n_metrics: usize) -> Self {
        Self {
            format: LOOP_STATE_FORMAT,
            sampling: SAMPLING_SCHEME.into(),
            evals: Vec::new(),
            window_count: 0,
            window_sums: vec![Exact(0.0); n_metrics],
            window_train_s: 0.0,
            train_s: 0.0,
            wall_s: 0.0,
        }
    }

    fn from_extra(
        extra: &serde_json::Value,
        n_metrics: usize,
        dir: &Path,
    ) -> Result<Self, RunError> {
        let corrupt = |message: String| AgentError::Corrupt {
            path: dir.join("state.json"),
            message,
        };
        let state: LoopState = serde_json::from_value(extra.clone())
            .map_err(|e| corrupt(format!("training-loop state (`extra`): {e}")))?;
        if state.format != LOOP_STATE_FORMAT || state.sampling != SAMPLING_SCHEME {
            return Err(corrupt(format!(
                "training-loop state format {} ({}); this build writes format \
                 {LOOP_STATE_FORMAT} ({SAMPLING_SCHEME})",
                state.format, state.sampling
            ))
            .into());
        }
        if state.window_sums.len() != n_metrics {
            return Err(corrupt(format!(
                "{} metric sums for an agent with {n_metrics} metrics",
                state.window_sums.len()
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

/// The step of a `…/step-NNNNNNNNN` checkpoint folder.
pub(crate) fn checkpoint_step(dir: &Path) -> Option<u64> {
    dir.file_name()?
        .to_str()?
        .strip_prefix("step-")?
        .parse()
        .ok()
}

struct Trainer<'a> {
    plan: &'a TrainPlan,
    /// This process's lock on the run directory, held while the run writes.
    _lock: DirLock,
    agent: Agent,
    state: LoopState,
    metrics: MetricsWriter,
    checkpoints: Checkpoints,
    best_checkpoints: Checkpoints,
    buffer: ReplayBuffer,
    evaluator: Evaluator,
    /// When this process started and the wall time accumulated before it.
    segment_start: Instant,
    wall_before: f64,
    /// First step of this process and the train time accumulated before it.
    start_step: u64,
    train_before: f64,
    last_checkpoint: u64,
}

impl<'a> Trainer<'a> {
    /// Opens the run directory and the loop's state. A start that fails
    /// removes the directory if it created it, so the corrected command is
    /// not refused as "not empty".
    fn start(plan: &'a TrainPlan) -> Result<Self, RunError> {
        let dir = &plan.spec.run_dir;
        let config = &plan.config;
        // What can refuse the configuration, before anything is written.
        let evaluator = Evaluator::new(
            sim_env_config(&config.env),
            EvalSettings::from_config(config, plan.threads),
        )?;
        let lock = lock_run_dir(dir, plan.spec.start)?;
        let checkpoints = Checkpoints::new(dir, KEEP_CHECKPOINTS);
        let best_checkpoints = Checkpoints::new(&dir.join(BEST_DIR), 1);
        let origin = RunOrigin {
            source: plan.spec.source.clone(),
            overrides: plan.spec.overrides.clone(),
            dataset: plan.spec.dataset.clone(),
            dataset_absolute: std::path::absolute(&plan.spec.dataset).ok(),
            fingerprint: fingerprint(&plan.dataset),
            threads: plan.threads,
            notes: plan.notes.clone(),
            version: env!("CARGO_PKG_VERSION").to_string(),
        };
        let (agent, state, metrics, last_checkpoint) = match plan.spec.start {
            StartMode::Resume => {
                let from = plan
                    .resume_from
                    .as_ref()
                    .ok_or_else(|| RunError::NothingToResume { path: dir.clone() })?;
                let loaded = load_checkpoint(from, &plan.device)?;
                let step = loaded.agent.step();
                if step > config.train.updates {
                    return Err(RunError::Usage(format!(
                        "{} is at update {step}, beyond train.updates = {}",
                        dir.display(),
                        config.train.updates
                    )));
                }
                let n = loaded.agent.metric_names().len();
                let state = LoopState::from_extra(&loaded.extra, n, &loaded.dir)?;
                let metrics = MetricsWriter::resume(dir, &columns(&loaded.agent), step)?;
                // A best checkpoint written after the resume point is redone.
                if let Some(best) = best_checkpoints.latest()?
                    && checkpoint_step(&best).is_none_or(|s| s > step)
                {
                    std::fs::remove_dir_all(dir.join(BEST_DIR))
                        .map_err(|e| AgentError::io("remove", dir.join(BEST_DIR), e))?;
                }
                (loaded.agent, state, metrics, step)
            }
            StartMode::Fresh | StartMode::Replace => {
                if plan.spec.start == StartMode::Replace {
                    clear_run_dir(dir)?;
                }
                std::fs::create_dir_all(dir).map_err(|e| AgentError::io("create", dir, e))?;
                let agent = Agent::new(config, &plan.device)?;
                let state = LoopState::new(agent.metric_names().len());
                let metrics = MetricsWriter::create(dir, &columns(&agent))?;
                (agent, state, metrics, u64::MAX)
            }
        };
        write_json(&dir.join(CONFIG_FILE), config)?;
        origin.write(dir)?;
        let mut trainer = Self {
            plan,
            _lock: lock,
            start_step: agent.step(),
            agent,
            wall_before: state.wall_s,
            train_before: state.train_s,
            state,
            metrics,
            checkpoints,
            best_checkpoints,
            buffer: ReplayBuffer::from_dataset(&plan.dataset, true),
            evaluator,
            segment_start: Instant::now(),
            last_checkpoint,
        };
        if trainer.last_checkpoint != trainer.agent.step() {
            // Step 0: so even a run stopped before its first interval resumes.
            trainer.checkpoint()?;
        }
        trainer.summary(RunStatus::Running, None).write(dir)?;
        trainer._lock.discard_on_drop(false);
        Ok(trainer)
    }

    fn run(
        mut self,
        progress: &mut (dyn FnMut(&TrainProgress) + Send),
    ) -> Result<RunSummary, RunError> {
        let config = &self.plan.config;
        let dir = &self.plan.spec.run_dir;
        let updates = config.train.updates;
        progress(&self.progress(Phase::Updating));
        while self.agent.step() < updates {
            if self
                .plan
                .stop
                .as_ref()
                .is_some_and(|s| s.load(Ordering::SeqCst))
            {
                if self.last_checkpoint != self.agent.step() {
                    self.checkpoint()?;
                }
                let summary = self.summary(RunStatus::Interrupted, None);
                summary.write(dir)?;
                return Ok(summary);
            }
            let timer = Instant::now();
            let update = self.agent.step() + 1;
            let batch = training_batch(&self.buffer, config, update).map_err(RunError::Batch)?;
            let batch = TensorBatch::from_data(&batch, &self.plan.device)?;
            let scalars = match self.agent.update(&batch) {
                Ok(scalars) => scalars,
                Err(e @ AgentError::NonFiniteLoss { previous, .. }) => {
                    return Err(self.diverged(e, previous));
                }
                Err(e) => return Err(e.into()),
            };
            let spent = timer.elapsed().as_secs_f64();
            self.state.train_s += spent;
            self.state.window_train_s += spent;
            self.state.window_count += 1;
            for (sum, (_, value)) in self.state.window_sums.iter_mut().zip(&scalars) {
                sum.0 += value;
            }
            let step = self.agent.step();
            let mut record: Vec<(&str, f64)> = Vec::new();
            if step.is_multiple_of(config.train.log_every) {
                let n = self.state.window_count as f64;
                for (name, sum) in self
                    .agent
                    .metric_names()
                    .iter()
                    .zip(&self.state.window_sums)
                {
                    record.push((name, sum.0 / n));
                }
                record.push((TIME_UPDATES_PER_S, n / self.state.window_train_s.max(1e-9)));
                self.state.window_count = 0;
                self.state.window_sums.fill(Exact(0.0));
                self.state.window_train_s = 0.0;
            }
            let evaluate = step.is_multiple_of(config.eval.every) || step == updates;
            if evaluate {
                let (eval, improved) = self.evaluate(progress)?;
                record.push((EVAL_RETURN, eval.mean_return));
                record.push((EVAL_SUCCESS, eval.success_rate));
                record.push((EVAL_LENGTH, eval.mean_length));
                let best = self
                    .state
                    .best()
                    .map_or(eval.mean_return, |b| b.mean_return);
                record.push((EVAL_BEST_RETURN, best));
                if improved {
                    self.best_checkpoints
                        .save(&self.agent, config, &self.extra()?)?;
                }
            }
            self.state.wall_s = self.wall_before + self.segment_start.elapsed().as_secs_f64();
            if !record.is_empty() {
                record.push((TIME_WALL, self.state.wall_s));
                self.metrics.record(step, &record)?;
            }
            if evaluate || step.is_multiple_of(config.train.checkpoint_every) || step == updates {
                self.checkpoint()?;
            }
            if evaluate {
                let status = if step == updates {
                    RunStatus::Complete
                } else {
                    RunStatus::Running
                };
                self.summary(status, None).write(dir)?;
            }
            progress(&self.progress(Phase::Updating));
        }
        let summary = self.summary(RunStatus::Complete, None);
        summary.write(dir)?;
        Ok(summary)
    }

    /// Evaluates the current policy; records it and says whether it is the best so far.
    fn evaluate(
        &mut self,
        progress: &mut (dyn FnMut(&TrainProgress) + Send),
    ) -> Result<(EvalRecord, bool), RunError> {
        let total = self.evaluator.settings().episodes;
        let mut report = self.progress(Phase::Evaluating { done: 0, total });
        progress(&report);
        let policy = self.agent.policy();
        let result = self.evaluator.run(&policy, |done, total| {
            report.phase = Phase::Evaluating { done, total };
            progress(&report);
        })?;
        let eval = EvalRecord {
            step: self.agent.step(),
            mean_return: result.mean_return,
            success_rate: result.success_rate,
            mean_length: result.mean_length,
        };
        let improved = self
            .state
            .best()
            .is_none_or(|b| eval.mean_return > b.mean_return);
        self.state.evals.push(eval.into());
        Ok((eval, improved))
    }

    fn extra(&self) -> Result<serde_json::Value, RunError> {
        serde_json::to_value(&self.state).map_err(|e| {
            RunError::Agent(AgentError::Json {
                action: "serialise the training-loop state for",
                path: self.checkpoints.dir().to_path_buf(),
                source: e,
            })
        })
    }

    fn checkpoint(&mut self) -> Result<(), RunError> {
        self.state.wall_s = self.wall_before + self.segment_start.elapsed().as_secs_f64();
        let extra = self.extra()?;
        self.checkpoints
            .save(&self.agent, &self.plan.config, &extra)?;
        self.last_checkpoint = self.agent.step();
        Ok(())
    }

    /// Records the divergence in `summary.json` and builds the error.
    fn diverged(&self, error: AgentError, previous: u64) -> RunError {
        let dir = &self.plan.spec.run_dir;
        let checkpoint = match self.checkpoints.latest() {
            Ok(Some(path)) => path.display().to_string(),
            Ok(None) => "none".into(),
            Err(e) => format!("unreadable ({e})"),
        };
        let summary = self.summary(RunStatus::Diverged, Some(error.to_string()));
        if let Err(e) = summary.write(dir) {
            return e.into();
        }
        RunError::Diverged {
            cause: Box::new(error),
            previous,
            run_dir: dir.clone(),
            checkpoint,
        }
    }

    fn progress(&self, phase: Phase) -> TrainProgress {
        let done = self.agent.step() - self.start_step;
        let seconds = self.state.train_s - self.train_before;
        TrainProgress {
            step: self.agent.step(),
            updates: self.plan.config.train.updates,
            updates_per_s: if seconds > 0.0 {
                done as f64 / seconds
            } else {
                0.0
            },
            last_eval: self.state.last(),
            best_eval: self.state.best(),
            phase,
        }
    }

    fn summary(&self, status: RunStatus, error: Option<String>) -> RunSummary {
        let config = &self.plan.config;
        let step = self.agent.step();
        RunSummary {
            status,
            algo: config.algo.name().into(),
            task: name_of(&config.env.task),
            seed: config.seed,
            step,
            updates: config.train.updates,
            best_eval: self.state.best(),
            final_eval: self
                .state
                .last()
                .filter(|e| status == RunStatus::Complete && e.step == step),
            evaluations: self.state.evals.len(),
            wall_s: self.state.wall_s,
            train_s: self.state.train_s,
            updates_per_s: if self.state.train_s > 0.0 {
                step as f64 / self.state.train_s
            } else {
                0.0
            },
            error,
        }
    }
}

/// The metrics columns of a run of `agent`.
pub(crate) fn columns(agent: &Agent) -> Vec<&'static str> {
    agent
        .metric_names()
        .iter()
        .chain(RUN_COLUMNS)
        .copied()
        .collect()
}

/// Reads a run directory's resolved configuration (`config.json`).
pub fn read_run_config(run_dir: &Path) -> Result<RunConfig, RunError> {
    let path = run_dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| AgentError::io("read", &path, e))?;
    RunConfig::from_json(&text).map_err(|e| {
        RunError::Agent(AgentError::Corrupt {
            path,
            message: e.to_string(),
        })
    })
}

#[cfg(test)]
mod tests {
    use std::sync::OnceLock;

    use equirl_data::minari::write_dataset;

    use super::*;
    use crate::checkpoint::load_checkpoint;
    use crate::config::AlgoKind;
    use crate::run::SUMMARY_FILE;
    use crate::testutil::{
        bowl_expert_dataset, cnn_overrides, csv_without_time, fixed_batch, jsonl_without_time,
        read, weight_tensors,
    };

    /// Three expert episodes of block in bowl at 32 px, collected with the
    /// data crate once per test binary.
    fn tiny_dataset() -> &'static Path {
        static DIR: OnceLock<PathBuf> = OnceLock::new();
        DIR.get_or_init(|| {
            let dir =
                std::env::temp_dir().join(format!("equirl-train-data-{}", std::process::id()));
            let dataset = bowl_expert_dataset(3, 0, "training-loop tests");
            write_dataset(&dir, &dataset, true).unwrap();
            dir
        })
    }

    fn run_dir(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("equirl-train-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    /// The tiny preset with CNN networks (the equivariant ones are not needed
    /// to test the loop) and `extra` overrides.
    fn spec(dir: &Path, algo: AlgoKind, extra: &[&str], start: StartMode) -> RunSpec {
        RunSpec {
            source: "tiny".into(),
            overrides: cnn_overrides(algo, extra),
            dataset: tiny_dataset().to_path_buf(),
            run_dir: dir.to_path_buf(),
            start,
            threads: 1,
            skip_checksums: false,
        }
    }

    fn plan(spec: RunSpec) -> TrainPlan {
        TrainPlan::new(spec, Device::default()).unwrap()
    }

    fn quiet(_: &TrainProgress) {}

    fn without_times(mut summary: RunSummary) -> RunSummary {
        (summary.wall_s, summary.train_s, summary.updates_per_s) = (0.0, 0.0, 0.0);
        summary
    }

    /// state.json of a checkpoint folder without the loop's timers and the
    /// parameter ids (random per fresh network; a resume restores its own).
    fn state_without_times(dir: &Path) -> serde_json::Value {
        let mut v: serde_json::Value =
            serde_json::from_str(&read(&dir.join("state.json"))).unwrap();
        v.as_object_mut()
            .unwrap()
            .remove("param_ids")
            .expect("parameter ids");
        let extra = v["extra"].as_object_mut().unwrap();
        for key in ["wall_s", "train_s", "window_train_s"] {
            extra.remove(key).expect("a timer");
        }
        v
    }

    /// Two checkpoint folders hold the same agent: the same weights tensor by
    /// tensor, the same state but for timers, and — since Adam's state files
    /// are keyed by random parameter ids — the same optimizer state, shown by
    /// two further updates on the same batches giving bitwise equal losses
    /// and weights.
    fn assert_same_checkpoint(a: &Path, b: &Path, what: &str) {
        let same_weights = |x: &Path, y: &Path, what: &str| {
            let (wx, wy) = (weight_tensors(x), weight_tensors(y));
            assert!(wx.len() >= 2, "{what}: {:?}", wx.keys());
            assert_eq!(
                wx.keys().collect::<Vec<_>>(),
                wy.keys().collect::<Vec<_>>(),
                "{what}"
            );
            for (name, tensor) in &wx {
                assert!(tensor == &wy[name], "{what}: {name} differs");
            }
        };
        same_weights(a, b, what);
        assert_eq!(state_without_times(a), state_without_times(b), "{what}");
        assert_eq!(
            read(&a.join("config.json")),
            read(&b.join("config.json")),
            "{what}"
        );

        let device = Device::default();
        let continued: Vec<(Vec<_>, PathBuf)> = [a, b]
            .iter()
            .enumerate()
            .map(|(i, dir)| {
                let loaded = load_checkpoint(dir, &device).unwrap();
                let (bs, h) = (loaded.config.train.batch_size, loaded.config.env.obs_size);
                let mut agent = loaded.agent;
                let losses: Vec<_> = (0..2)
                    .map(|k| {
                        agent
                            .update(&fixed_batch(40 + k, bs, h, &device).0)
                            .unwrap()
                    })
                    .collect();
                let out = dir.with_extension(format!("continued-{i}"));
                let saved = Checkpoints::new(&out, 1)
                    .save(&agent, &loaded.config, &serde_json::Value::Null)
                    .unwrap();
                (losses, saved)
            })
            .collect();
        assert_eq!(
            continued[0].0, continued[1].0,
            "{what}: losses after two more updates"
        );
        same_weights(
            &continued[0].1,
            &continued[1].1,
            &format!("{what}, two updates on"),
        );
        for (_, saved) in continued {
            std::fs::remove_dir_all(saved.parent().unwrap().parent().unwrap()).unwrap();
        }
    }

    /// Everything two run directories hold, but for wall-clock figures.
    fn assert_same_run(a: &Path, b: &Path, what: &str) {
        assert_eq!(
            csv_without_time(a),
            csv_without_time(b),
            "{what}: metrics.csv"
        );
        assert_eq!(
            jsonl_without_time(a),
            jsonl_without_time(b),
            "{what}: metrics.jsonl"
        );
        assert_eq!(
            without_times(RunSummary::read(a).unwrap()),
            without_times(RunSummary::read(b).unwrap()),
            "{what}: summary.json"
        );
        let latest = |d: &Path| Checkpoints::new(d, 1).latest().unwrap().unwrap();
        let (la, lb) = (latest(a), latest(b));
        assert_eq!(la.file_name(), lb.file_name(), "{what}");
        assert_same_checkpoint(&la, &lb, what);
        let best = |d: &Path| {
            Checkpoints::new(&d.join(BEST_DIR), 1)
                .latest()
                .unwrap()
                .unwrap()
        };
        let (ba, bb) = (best(a), best(b));
        assert_eq!(ba.file_name(), bb.file_name(), "{what}: best");
        assert_same_checkpoint(&ba, &bb, &format!("{what} (best)"));
    }

    /// A whole tiny run per algorithm: the documented files, rows at the
    /// logging, evaluation and checkpoint steps, a summary that agrees with
    /// the metrics, and progress reports.
    #[test]
    fn tiny_runs_write_the_documented_run_directory() {
        for algo in [AlgoKind::Iql, AlgoKind::Cql, AlgoKind::Bc] {
            let dir = run_dir(&format!("e2e-{}", algo.name()));
            let plan = plan(spec(&dir, algo, &[], StartMode::Fresh));
            let mut reports = Vec::new();
            let summary = train(&plan, &mut |p: &TrainProgress| reports.push(p.clone())).unwrap();
            let cfg = &plan.config;
            assert_eq!(
                (cfg.train.updates, cfg.train.log_every, cfg.eval.every),
                (20, 5, 10)
            );

            let mut text = serde_json::to_string_pretty(&summary).unwrap();
            text.push('\n');
            assert_eq!(read(&dir.join(SUMMARY_FILE)), text);
            assert_eq!(summary.status, RunStatus::Complete);
            assert_eq!(
                (summary.step, summary.updates, summary.evaluations),
                (20, 20, 2)
            );
            assert_eq!(summary.algo, algo.name());
            assert_eq!(summary.task, "block_in_bowl");
            let last = summary.final_eval.expect("a final evaluation");
            let best = summary.best_eval.expect("a best evaluation");
            assert_eq!(last.step, 20);
            assert!(best.mean_return >= last.mean_return);
            assert!(summary.updates_per_s > 0.0 && summary.wall_s >= summary.train_s);

            let csv = csv_without_time(&dir);
            let mut header = vec!["step".to_string()];
            header.extend(
                columns(&Agent::new(cfg, &Device::default()).unwrap())
                    .iter()
                    .map(|c| c.to_string()),
            );
            assert_eq!(
                read(&dir.join("metrics.csv")).lines().next().unwrap(),
                header.join(",")
            );
            let col = |name: &str| csv[0].iter().position(|c| c == name).unwrap();
            let steps: Vec<&str> = csv[1..].iter().map(|r| r[0].as_str()).collect();
            assert_eq!(steps, ["5", "10", "15", "20"]);
            for row in &csv[1..] {
                let evaluated = row[0] == "10" || row[0] == "20";
                assert_eq!(!row[col(EVAL_RETURN)].is_empty(), evaluated, "{row:?}");
                let loss: f64 = row[col("losses/actor")].parse().unwrap();
                assert!(loss.is_finite(), "{row:?}");
            }
            let eval_rows: Vec<f64> = csv[1..]
                .iter()
                .filter(|r| !r[col(EVAL_RETURN)].is_empty())
                .map(|r| r[col(EVAL_RETURN)].parse().unwrap())
                .collect();
            assert_eq!(eval_rows.last().copied(), Some(last.mean_return));
            assert_eq!(
                eval_rows.iter().copied().fold(f64::MIN, f64::max),
                best.mean_return
            );
            assert_eq!(jsonl_without_time(&dir).len(), 4);

            // Checkpoints: the newest two regular ones, the best one, the config.
            let names: Vec<String> = {
                let mut v: Vec<String> = std::fs::read_dir(dir.join("checkpoints"))
                    .unwrap()
                    .map(|e| e.unwrap().file_name().into_string().unwrap())
                    .collect();
                v.sort();
                v
            };
            assert_eq!(names, ["latest", "step-000000010", "step-000000020"]);
            let best_dir = Checkpoints::new(&dir.join(BEST_DIR), 1)
                .latest()
                .unwrap()
                .unwrap();
            assert_eq!(checkpoint_step(&best_dir), Some(best.step));
            let loaded =
                load_checkpoint(&dir.join("checkpoints/step-000000020"), &Device::default())
                    .unwrap();
            assert_eq!(loaded.agent.step(), 20);
            assert_eq!(&loaded.config, cfg);
            assert_eq!(&read_run_config(&dir).unwrap(), cfg);
            let origin = RunOrigin::read(&dir).unwrap();
            assert_eq!(origin.overrides, plan.spec.overrides);
            assert_eq!(origin.fingerprint.transitions, plan.dataset.total_steps());

            // Progress: every update once, evaluations counted episode by episode.
            let steps: Vec<u64> = reports
                .iter()
                .filter(|r| r.phase == Phase::Updating)
                .map(|r| r.step)
                .collect();
            assert_eq!(steps, (0..=20).collect::<Vec<_>>());
            let evals = reports
                .iter()
                .filter(|r| r.phase == Phase::Evaluating { done: 2, total: 2 })
                .count();
            assert_eq!(evals, 2);
            assert_eq!(reports.last().unwrap().last_eval, Some(last));

            // A second fresh start is refused; --force replaces the run.
            let e = TrainPlan::new(spec(&dir, algo, &[], StartMode::Fresh), Device::default())
                .unwrap_err()
                .to_string();
            assert!(e.contains("not empty") && e.contains("--resume"), "{e}");
            let again = plan_replacing(&dir, algo);
            assert_eq!(
                without_times(train(&again, &mut quiet).unwrap()),
                without_times(summary)
            );
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }

    fn plan_replacing(dir: &Path, algo: AlgoKind) -> TrainPlan {
        plan(spec(dir, algo, &[], StartMode::Replace))
    }

    /// Interrupted at an update that is neither a log, evaluation nor
    /// checkpoint step, then resumed: the run ends bitwise identical to the
    /// uninterrupted one (weights, Adam state, RNG, metrics, summary, best).
    #[test]
    fn a_resumed_run_ends_identical_to_an_uninterrupted_one() {
        // The third case is the tiny preset's own networks: equivariant.
        let equivariant = [
            "nets.actor=equivariant",
            "nets.critic=equivariant",
            "nets.value=equivariant",
        ];
        let cases: [(AlgoKind, &[&str]); 3] = [
            (AlgoKind::Cql, &["augment.rotation=cn"]),
            (
                AlgoKind::Iql,
                &["augment.expand_cn=true", "train.batch_size=2"],
            ),
            (AlgoKind::Iql, &equivariant),
        ];
        for (case, (algo, extra)) in cases.into_iter().enumerate() {
            let what = format!("{} {extra:?}", algo.name());
            let straight = run_dir(&format!("straight-{case}"));
            train(
                &plan(spec(&straight, algo, extra, StartMode::Fresh)),
                &mut quiet,
            )
            .unwrap();

            let split = run_dir(&format!("split-{case}"));
            let stop = Arc::new(AtomicBool::new(false));
            let first = plan(spec(&split, algo, extra, StartMode::Fresh)).with_stop(stop.clone());
            let flag = stop.clone();
            let summary = train(&first, &mut |p: &TrainProgress| {
                if p.step == 7 {
                    flag.store(true, Ordering::SeqCst);
                }
            })
            .unwrap();
            assert_eq!(summary.status, RunStatus::Interrupted);
            assert_eq!(summary.step, 7);
            let latest = Checkpoints::new(&split, 1).latest().unwrap().unwrap();
            assert_eq!(checkpoint_step(&latest), Some(7));
            // Records of a crashed segment past the checkpoint are redone.
            let mut csv = read(&split.join("metrics.csv"));
            csv.push_str("9,1,2,3\n");
            std::fs::write(split.join("metrics.csv"), csv).unwrap();

            let resumed = RunSpec::of_run_dir(&split).unwrap();
            assert_eq!(resumed.overrides, first.spec.overrides);
            let summary = train(&plan(resumed), &mut quiet).unwrap();
            assert_eq!(summary.status, RunStatus::Complete);
            assert_same_run(&straight, &split, &what);

            // Resuming a finished run changes nothing; extending it continues.
            let again = train(&plan(RunSpec::of_run_dir(&split).unwrap()), &mut quiet).unwrap();
            assert_eq!(without_times(again), without_times(summary));
            let mut longer = RunSpec::of_run_dir(&split).unwrap();
            longer.overrides.push("train.updates=25".into());
            let extended = train(&plan(longer), &mut quiet).unwrap();
            assert_eq!((extended.step, extended.evaluations), (25, 3));
            std::fs::remove_dir_all(&straight).unwrap();
            std::fs::remove_dir_all(&split).unwrap();
        }
    }

    /// Same seed and threads: the same numbers, also with two threads; another
    /// seed: other numbers.
    #[test]
    fn same_seed_and_threads_give_the_same_run() {
        let runs: Vec<PathBuf> = ["a", "b", "c"]
            .iter()
            .map(|tag| run_dir(&format!("det-{tag}")))
            .collect();
        for (dir, seed) in runs.iter().zip([0, 0, 1]) {
            let mut s = spec(
                dir,
                AlgoKind::Bc,
                &[&format!("seed={seed}")],
                StartMode::Fresh,
            );
            s.threads = 2;
            train(&plan(s), &mut quiet).unwrap();
        }
        assert_same_run(&runs[0], &runs[1], "seed 0 twice");
        assert_ne!(csv_without_time(&runs[0]), csv_without_time(&runs[2]));
        for dir in &runs {
            std::fs::remove_dir_all(dir).unwrap();
        }
    }

    #[test]
    fn config_and_dataset_must_agree() {
        let dir = run_dir("mismatch");
        let err = |extra: &[&str]| {
            TrainPlan::new(
                spec(&dir, AlgoKind::Bc, extra, StartMode::Fresh),
                Device::default(),
            )
            .unwrap_err()
            .to_string()
        };
        let e = err(&["env.task=drawer_opening"]);
        assert!(
            e.contains("env.task") && e.contains("drawer_opening") && e.contains("block_in_bowl"),
            "{e}"
        );
        let e = err(&["env.obs_size=64"]);
        assert!(
            e.contains("env.obs_size") && e.contains("64") && e.contains("32"),
            "{e}"
        );
        let e = err(&["env.drot=0.7853981633974483"]);
        assert!(e.contains("env.drot") && e.contains("0.3926991"), "{e}");

        // A preset's values give way to the dataset's, with a note.
        let mut s = spec(&dir, AlgoKind::Bc, &[], StartMode::Fresh);
        s.source = "paper".into();
        let p = plan(s);
        assert_eq!(p.config.env.obs_size, 32);
        assert!(
            p.notes.iter().any(|n| n.contains("env.obs_size = 32")),
            "{:?}",
            p.notes
        );

        // Start modes.
        let e = TrainPlan::new(
            spec(&dir, AlgoKind::Bc, &[], StartMode::Resume),
            Device::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("nothing to resume"), "{e}");
        let mut short = spec(
            &dir,
            AlgoKind::Bc,
            &["train.updates=2", "eval.every=2"],
            StartMode::Fresh,
        );
        train(&plan(short.clone()), &mut quiet).unwrap();
        short.start = StartMode::Resume;
        short.overrides.push("train.lr=3e-4".into());
        let e = TrainPlan::new(short, Device::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("cannot resume") && e.contains("train.lr: saved 0.0001, now 0.0003"),
            "{e}"
        );
        let e = TrainPlan::new(
            RunSpec {
                dataset: dir.join("missing"),
                ..spec(&dir, AlgoKind::Bc, &[], StartMode::Replace)
            },
            Device::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("missing"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// One writer per run directory: while another holder has the lock, a
    /// fresh start, a `--force` replacement and a resume all fail naming the
    /// holder and write nothing; a plan made before another run filled the
    /// directory is refused when it starts; a released lock (the holder's
    /// exit) lets the resume through, and the lock file is never counted as
    /// the run's or removed by a replacement.
    #[test]
    fn a_locked_run_directory_has_one_writer() {
        let dir = run_dir("locked");
        let short = ["train.updates=2", "eval.every=2"];
        let held = crate::lock::DirLock::acquire(&dir).unwrap();
        // The lock file alone does not make the directory "in use".
        let fresh = plan(spec(&dir, AlgoKind::Bc, &short, StartMode::Fresh));
        let pid = std::process::id().to_string();
        let e = train(&fresh, &mut quiet).unwrap_err();
        assert!(matches!(e, RunError::Locked { .. }), "{e}");
        assert!(e.to_string().contains(&pid), "{e}");
        let replace = plan(spec(&dir, AlgoKind::Bc, &short, StartMode::Replace));
        assert!(matches!(
            train(&replace, &mut quiet),
            Err(RunError::Locked { .. })
        ));
        let names = |d: &Path| {
            let mut n: Vec<String> = std::fs::read_dir(d)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect();
            n.sort();
            n
        };
        assert_eq!(names(&dir), [crate::lock::LOCK_FILE]);
        drop(held);

        // `fresh` was planned while the directory was empty; another run
        // fills it first, so starting `fresh` now must not write over it.
        train(
            &plan(spec(&dir, AlgoKind::Bc, &short, StartMode::Fresh)),
            &mut quiet,
        )
        .unwrap();
        let e = train(&fresh, &mut quiet).unwrap_err();
        assert!(matches!(e, RunError::RunDirInUse { .. }), "{e}");

        let resume = plan(spec(&dir, AlgoKind::Bc, &short, StartMode::Resume));
        let held = crate::lock::DirLock::acquire(&dir).unwrap();
        assert!(matches!(
            train(&resume, &mut quiet),
            Err(RunError::Locked { .. })
        ));
        drop(held);
        train(&resume, &mut quiet).unwrap();
        train(
            &plan(spec(&dir, AlgoKind::Bc, &short, StartMode::Replace)),
            &mut quiet,
        )
        .unwrap();
        assert!(dir.join(crate::lock::LOCK_FILE).is_file());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A learning rate that blows the networks up: the first non-finite loss
    /// stops the run, the update is not applied, the last checkpoint is
    /// whole and loads, metrics and summary are intact, and a resume meets
    /// the same divergence at the same update.
    #[test]
    fn a_non_finite_loss_stops_the_run_and_keeps_the_last_checkpoint() {
        let dir = run_dir("nan");
        let extra = [
            "train.lr=1e30",
            "train.checkpoint_every=1",
            "train.log_every=1",
        ];
        let p = plan(spec(&dir, AlgoKind::Iql, &extra, StartMode::Fresh));
        let e = train(&p, &mut quiet).unwrap_err();
        let RunError::Diverged {
            cause,
            previous,
            checkpoint,
            ..
        } = &e
        else {
            panic!("expected a divergence, got {e}");
        };
        let AgentError::NonFiniteLoss { step, loss, .. } = cause.as_ref() else {
            panic!("{cause}");
        };
        assert_eq!(*step, previous + 1);
        assert!(*previous >= 1, "diverged at the first update");
        let message = e.to_string();
        let last_good = dir.join(format!("checkpoints/step-{previous:09}"));
        assert!(
            message.contains(loss)
                && message.contains(&format!("update {step}"))
                && message.contains(&last_good.display().to_string()),
            "{message}"
        );
        assert_eq!(checkpoint, &last_good.display().to_string());
        let loaded = load_checkpoint(&last_good, &Device::default()).unwrap();
        assert_eq!(loaded.agent.step(), *previous);
        let summary = RunSummary::read(&dir).unwrap();
        assert_eq!(summary.status, RunStatus::Diverged);
        assert!(summary.error.as_deref().unwrap().contains(loss));
        let csv = csv_without_time(&dir);
        assert_eq!(csv.len() as u64, 1 + previous);
        assert!(!dir.join(format!("{SUMMARY_FILE}.tmp")).exists());

        let again = plan(RunSpec::of_run_dir(&dir).unwrap());
        let e2 = train(&again, &mut quiet).unwrap_err();
        assert_eq!(e2.to_string(), message);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The batch of an update depends on (seed, update) only, and augments as configured.
    #[test]
    fn training_batches_are_functions_of_seed_and_update() {
        let dataset = read_dataset(tiny_dataset(), &Expect::default()).unwrap();
        let buffer = ReplayBuffer::from_dataset(&dataset, true);
        let cfg = |extra: &[&str]| {
            let mut o = vec!["train.batch_size=6".to_string()];
            o.extend(extra.iter().map(|s| s.to_string()));
            load_config("tiny", &o).unwrap()
        };
        let base = cfg(&[]);
        let a = training_batch(&buffer, &base, 3).unwrap();
        assert_eq!(a, training_batch(&buffer, &base, 3).unwrap());
        assert_ne!(a, training_batch(&buffer, &base, 4).unwrap());
        assert_ne!(a, training_batch(&buffer, &cfg(&["seed=1"]), 3).unwrap());
        assert_eq!(a.len(), 6);

        // Unaugmented rows are dataset transitions; augmentation keeps rewards
        // and flags and rotates (dx, dy) with a norm-preserving map (no clipping
        // for expert actions well inside the box).
        let plain = training_batch(&buffer, &cfg(&["augment.enabled=false"]), 3).unwrap();
        let all = buffer
            .gather(&(0..buffer.len()).collect::<Vec<_>>())
            .unwrap();
        for b in 0..plain.len() {
            let found = (0..all.len()).any(|i| {
                all.obs_row(i) == plain.obs_row(b) && all.action_row(i) == plain.action_row(b)
            });
            assert!(found, "row {b} is not a dataset transition");
        }
        assert_eq!(plain.rewards, a.rewards);
        assert_eq!(plain.terminated, a.terminated);
        let mut moved = 0;
        for b in 0..a.len() {
            let (p, q) = (plain.action_row(b), a.action_row(b));
            let norm = |v: &[f32]| (v[1] * v[1] + v[2] * v[2]).sqrt();
            if norm(p) < 0.7 {
                assert!((norm(p) - norm(q)).abs() < 1e-5, "{p:?} → {q:?}");
            }
            assert_eq!((p[0], p[3], p[4]), (q[0], q[3], q[4]));
            moved += usize::from(p[1] != q[1] || p[2] != q[2]);
        }
        assert!(moved > 0, "no action was rotated");

        // C4 elements only: every rotated (dx, dy) makes a multiple of 90°
        // with the original (and right angles never need clipping).
        let cn = training_batch(
            &buffer,
            &cfg(&["augment.rotation=cn", "nets.group_order=4"]),
            5,
        )
        .unwrap();
        let plain5 = training_batch(&buffer, &cfg(&["augment.enabled=false"]), 5).unwrap();
        for b in 0..cn.len() {
            let (p, q) = (plain5.action_row(b), cn.action_row(b));
            if (p[1] * p[1] + p[2] * p[2]).sqrt() > 0.05 {
                let turn = (q[2].atan2(q[1]) - p[2].atan2(p[1])).rem_euclid(std::f32::consts::TAU);
                let k = turn / std::f32::consts::FRAC_PI_2;
                assert!(
                    (k - k.round()).abs() < 1e-3,
                    "turn {turn} is not a multiple of 90°"
                );
            }
        }

        // Expansion: N·B rows, the first B the batch itself.
        let expanded = training_batch(
            &buffer,
            &cfg(&["augment.enabled=false", "augment.expand_cn=true"]),
            3,
        )
        .unwrap();
        assert_eq!(expanded.len(), 8 * 6);
        assert_eq!(&expanded.obs[..plain.obs.len()], &plain.obs[..]);
    }

    /// The loop state (evaluations, metric windows) survives a JSON round trip bit for bit.
    #[test]
    fn loop_state_round_trips_exactly() {
        let mut state = LoopState::new(4);
        state.window_sums = [
            0.1 + 0.2,
            1.0 / 3.0,
            -7.123456789012345e-300,
            std::f64::consts::FRAC_PI_8,
        ]
        .map(Exact)
        .to_vec();
        state.window_count = 2;
        state.evals.push(
            EvalRecord {
                step: 10,
                mean_return: 0.894_387_281_991_123_4,
                success_rate: 2.0 / 3.0,
                mean_length: 12.1,
            }
            .into(),
        );
        let json = serde_json::to_string(&state).unwrap();
        let value: serde_json::Value = serde_json::from_str(&json).unwrap();
        let back = LoopState::from_extra(&value, 4, Path::new("x")).unwrap();
        let bits = |s: &LoopState| {
            s.window_sums
                .iter()
                .map(|v| v.0.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&back), bits(&state));
        let eval_bits = |s: &LoopState| {
            let e = s.last().unwrap();
            [e.mean_return, e.success_rate, e.mean_length].map(f64::to_bits)
        };
        assert_eq!(eval_bits(&back), eval_bits(&state));
        assert_eq!(back, state);
        let e = LoopState::from_extra(&value, 3, Path::new("x"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("4 metric sums") && e.contains("3 metrics"),
            "{e}"
        );
    }
}
