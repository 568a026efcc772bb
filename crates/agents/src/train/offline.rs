//! The offline loop: sample → augment → update → log → evaluate →
//! checkpoint, with exact resume.
//!
//! A run is described in two stages, as the CLI gathers it ([`RunSpec`]:
//! config source, overrides, dataset, run directory, start mode, threads)
//! and then validated into a [`TrainPlan`] before any work: the dataset is
//! read and checked, the configuration resolved against it
//! (`reconcile`), and the run directory checked for the start
//! mode. [`train`] then runs the plan.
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
//! The batch of update `u` is a function of `(seed, u)` alone
//! ([`equirl_data::BatchDraw`]), so resuming needs no sampler state. The
//! agent's own generator, its networks and Adam moments come back from the
//! checkpoint, the loop's state (evaluation history, the partial logging
//! window, timers) from the checkpoint's `extra`, and records after the
//! checkpoint are cut from the metrics files.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use burn::tensor::Device;
use equirl_data::minari::{Expect, read_dataset};
use equirl_data::{Batch, Dataset, ReplayBuffer};
use serde::{Deserialize, Serialize};

use super::plan::{Launch, StartMode, check_batch_fits, resolve_threads};
use super::reconcile::resolve_config;
use super::recorder::{
    EvalHistory, Opened, Recorder, add_to_window, columns, drain_window, metrics_writer,
};
use super::resume::{
    Exact, check_same_setup, checkpoint_step, corrupt_state, decode_state, encode_state,
    resume_differences,
};
use crate::algos::{Agent, PendingScalars, Readback};
use crate::batch::TensorBatch;
use crate::checkpoint::Checkpoints;
use crate::config::{RunConfig, name_of};
use crate::device::device_label;
use crate::error::AgentError;
use crate::metrics::{MetricsWriter, TIME_WALL};
use crate::run::{
    BEST_DIR, CONFIG_FILE, DatasetFingerprint, EvalRecord, RunError, RunOrigin, RunStatus,
    RunSummary, write_json,
};

#[cfg(test)]
mod tests;

// The dataset's transitions are the networks' inputs as they are.
const _: () = assert!(equirl_data::ACTION_DIM == crate::nets::ACTION_DIM);
const _: () = assert!(equirl_data::OBS_CHANNELS == crate::nets::OBS_CHANNELS);

/// How batches are drawn; stored in checkpoints so a build that draws
/// differently refuses to resume a run instead of silently changing it.
const SAMPLING_SCHEME: &str =
    "per-update ChaCha8 streams: indices seeded by (seed, update, 0), angles by (seed, update, 1)";

/// Version of the loop state stored in a checkpoint's `extra`.
const LOOP_STATE_FORMAT: u32 = 1;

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
    /// Threads, device, stop flag, resume point and notes.
    pub launch: Launch,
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
        let label = device_label(&device);
        let launch = Launch::prepare(
            &spec.run_dir,
            spec.start,
            !spec.skip_checksums,
            (threads, device),
            notes,
            |notes| check_resumable(&spec.run_dir, &config, &dataset, (threads, &label), notes),
        )?;
        Ok(Self {
            spec,
            config,
            dataset,
            launch,
        })
    }

    /// The same plan, stopping when `flag` is set.
    pub fn with_stop(mut self, flag: Arc<AtomicBool>) -> Self {
        self.launch.stop = Some(flag);
        self
    }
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
    plan.launch.in_pool(|| Trainer::start(plan)?.run(progress))
}

/// The (augmented) training batch of update `update` (1-based): a function
/// of the buffer, the configuration and `update` only.
pub fn training_batch(
    buffer: &ReplayBuffer,
    config: &RunConfig,
    update: u64,
) -> Result<Batch, equirl_data::DataError> {
    config
        .batch_draw(config.train.batch_size)
        .batch(buffer, update)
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
    (threads, device): (usize, &str),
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
    check_same_setup(
        run_dir,
        differences,
        (origin.threads, threads),
        (&origin.device, device),
        notes,
    )
}

/// The loop's own state, saved in every checkpoint's `extra`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LoopState {
    format: u32,
    sampling: String,
    /// Every evaluation so far.
    evals: EvalHistory,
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
            evals: EvalHistory::default(),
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
        let state: LoopState = decode_state(
            extra,
            "training-loop",
            dir,
            |s: &LoopState| (s.format, s.sampling.as_str()),
            (LOOP_STATE_FORMAT, SAMPLING_SCHEME),
        )?;
        if state.window_sums.len() != n_metrics {
            return Err(corrupt_state(
                dir,
                format!(
                    "{} metric sums for an agent with {n_metrics} metrics",
                    state.window_sums.len()
                ),
            ));
        }
        Ok(state)
    }

    fn window(&mut self) -> (&mut u64, &mut [Exact], &mut f64) {
        (
            &mut self.window_count,
            &mut self.window_sums,
            &mut self.window_train_s,
        )
    }
}

struct Trainer<'a> {
    plan: &'a TrainPlan,
    recorder: Recorder,
    agent: Agent,
    state: LoopState,
    metrics: MetricsWriter,
    best_checkpoints: Checkpoints,
    buffer: ReplayBuffer,
    /// First step of this process and the train time accumulated before it.
    start_step: u64,
    train_before: f64,
    last_checkpoint: u64,
    /// When update scalars are read back ([`Readback`]): every update on the
    /// CPU, at the log, evaluation and checkpoint boundaries on a GPU.
    readback: Readback,
    /// Updates not read back yet, with their wall time (deferred readback).
    pending: Vec<(PendingScalars, f64)>,
}

impl<'a> Trainer<'a> {
    /// Opens the run directory and the loop's state. A start that fails
    /// removes the directory if it created it, so the corrected command is
    /// not refused as "not empty".
    fn start(plan: &'a TrainPlan) -> Result<Self, RunError> {
        let dir = &plan.spec.run_dir;
        let config = &plan.config;
        let (mut recorder, opened) = Recorder::open(dir, plan.spec.start, config, &plan.launch)?;
        let best_checkpoints = Checkpoints::new(&dir.join(BEST_DIR), 1);
        let origin = RunOrigin {
            source: plan.spec.source.clone(),
            overrides: plan.spec.overrides.clone(),
            dataset: plan.spec.dataset.clone(),
            dataset_absolute: std::path::absolute(&plan.spec.dataset).ok(),
            fingerprint: fingerprint(&plan.dataset),
            threads: plan.launch.threads,
            device: device_label(&plan.launch.device),
            notes: plan.launch.notes.clone(),
            version: env!("CARGO_PKG_VERSION").to_string(),
        };
        let (agent, state, resumed_at) = match opened {
            Opened::Resumed(loaded) => {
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
                // A best checkpoint written after the resume point is redone.
                if let Some(best) = best_checkpoints.latest()?
                    && checkpoint_step(&best).is_none_or(|s| s > step)
                {
                    std::fs::remove_dir_all(dir.join(BEST_DIR))
                        .map_err(|e| AgentError::io("remove", dir.join(BEST_DIR), e))?;
                }
                (loaded.agent, state, Some(step))
            }
            Opened::Fresh(agent) => {
                let state = LoopState::new(agent.metric_names().len());
                (agent, state, None)
            }
        };
        let metrics = metrics_writer(dir, &columns(&agent, &[], &[]), resumed_at)?;
        write_json(&dir.join(CONFIG_FILE), config)?;
        origin.write(dir)?;
        recorder.start_clock(state.wall_s);
        let mut trainer = Self {
            plan,
            recorder,
            start_step: agent.step(),
            agent,
            train_before: state.train_s,
            state,
            metrics,
            best_checkpoints,
            buffer: ReplayBuffer::from_dataset(&plan.dataset, true),
            last_checkpoint: resumed_at.unwrap_or(u64::MAX),
            readback: Readback::of_run(config.train.readback, &plan.launch.device),
            pending: Vec::new(),
        };
        if trainer.last_checkpoint != trainer.agent.step() {
            // Step 0: so even a run stopped before its first interval resumes.
            trainer.checkpoint()?;
        }
        trainer.summary(RunStatus::Running, None).write(dir)?;
        trainer.recorder.lock.discard_on_drop(false);
        Ok(trainer)
    }

    fn run(
        mut self,
        progress: &mut (dyn FnMut(&TrainProgress) + Send),
    ) -> Result<RunSummary, RunError> {
        let config = &self.plan.config;
        let dir = &self.plan.spec.run_dir;
        let updates = config.train.updates;
        let draw = config.batch_draw(config.train.batch_size);
        progress(&self.progress(Phase::Updating));
        while self.agent.step() < updates {
            if self.plan.launch.stop_requested() {
                self.read_pending()?;
                if self.last_checkpoint != self.agent.step() {
                    self.checkpoint()?;
                }
                let summary = self.summary(RunStatus::Interrupted, None);
                summary.write(dir)?;
                return Ok(summary);
            }
            let timer = std::time::Instant::now();
            let update = self.agent.step() + 1;
            let batch = draw.batch(&self.buffer, update).map_err(RunError::Batch)?;
            let batch = TensorBatch::from_data(&batch, &self.plan.launch.device)?;
            let pending = match self.agent.update_with(&batch, self.readback) {
                Ok(pending) => pending,
                Err(e) => return Err(self.refused(e)),
            };
            self.pending.push((pending, timer.elapsed().as_secs_f64()));
            let step = self.agent.step();
            let log = step.is_multiple_of(config.train.log_every);
            let evaluate = step.is_multiple_of(config.eval.every) || step == updates;
            let save =
                evaluate || step.is_multiple_of(config.train.checkpoint_every) || step == updates;
            if self.readback == Readback::Checked || log || save {
                self.read_pending()?;
            }
            let mut record: Vec<(&str, f64)> = Vec::new();
            if log {
                drain_window(self.agent.metric_names(), self.state.window(), &mut record);
            }
            if evaluate {
                let (eval, improved) = self.evaluate(progress)?;
                record.extend(self.state.evals.columns(&eval));
                if improved {
                    self.best_checkpoints
                        .save(&self.agent, config, &self.extra()?)?;
                }
            }
            self.state.wall_s = self.recorder.wall_s();
            if !record.is_empty() {
                record.push((TIME_WALL, self.state.wall_s));
                self.metrics.record(step, &record)?;
            }
            if save {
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
        let total = self.recorder.evaluator.settings().episodes;
        let mut report = self.progress(Phase::Evaluating { done: 0, total });
        progress(&report);
        let eval = self
            .recorder
            .evaluate(&self.agent, self.agent.step(), |done, total| {
                report.phase = Phase::Evaluating { done, total };
                progress(&report);
            })?;
        let improved = self.state.evals.push(eval);
        Ok((eval, improved))
    }

    fn extra(&self) -> Result<serde_json::Value, RunError> {
        encode_state(
            &self.state,
            "serialise the training-loop state for",
            self.recorder.checkpoints.dir(),
        )
    }

    fn checkpoint(&mut self) -> Result<(), RunError> {
        self.state.wall_s = self.recorder.wall_s();
        let extra = self.extra()?;
        self.recorder
            .checkpoints
            .save(&self.agent, &self.plan.config, &extra)?;
        self.last_checkpoint = self.agent.step();
        Ok(())
    }

    /// Records the divergence in `summary.json` and builds the error.
    /// Reads the deferred updates back in order into the logging window,
    /// the wait for the device counted in the last one's time. A non-finite
    /// loss stops the run as diverged: under deferred readback the updates
    /// after it were applied too, but never saved (every checkpoint comes
    /// after a read), so the last checkpoint is the last good state.
    fn read_pending(&mut self) -> Result<(), RunError> {
        let timer = std::time::Instant::now();
        let count = self.pending.len();
        for (i, (pending, mut spent)) in std::mem::take(&mut self.pending).into_iter().enumerate() {
            let scalars = pending.read().map_err(|e| self.refused(e))?;
            if i + 1 == count {
                spent += timer.elapsed().as_secs_f64();
            }
            self.state.train_s += spent;
            add_to_window(self.state.window(), &scalars, spent);
        }
        Ok(())
    }

    /// The run's error for an update's error: a non-finite loss ends the run
    /// as diverged.
    fn refused(&self, error: AgentError) -> RunError {
        match error {
            e @ AgentError::NonFiniteLoss { previous, .. } => self.diverged(e, previous),
            e => e.into(),
        }
    }

    fn diverged(&self, error: AgentError, previous: u64) -> RunError {
        self.recorder.diverged(error, previous, |message| {
            self.summary(RunStatus::Diverged, Some(message))
                .write(&self.plan.spec.run_dir)
        })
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
            last_eval: self.state.evals.last(),
            best_eval: self.state.evals.best(),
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
            best_eval: self.state.evals.best(),
            final_eval: self
                .state
                .evals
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
