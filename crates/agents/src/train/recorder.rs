//! What both loops write and how often: the open run directory (lock,
//! metrics, checkpoints, evaluator, wall clock), the evaluation history, the
//! logging window of update scalars, and the error of a diverged run.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::plan::{KEEP_CHECKPOINTS, Launch, StartMode};
use super::resume::{Exact, StoredEval};
use crate::algos::Agent;
use crate::checkpoint::{Checkpoints, LoadedCheckpoint, load_checkpoint};
use crate::config::RunConfig;
use crate::error::AgentError;
use crate::eval::{EvalSettings, Evaluator, sim_env_config};
use crate::lock::DirLock;
use crate::metrics::{
    EVAL_BEST_RETURN, EVAL_LENGTH, EVAL_RETURN, EVAL_SUCCESS, MetricsWriter, RUN_COLUMNS,
    TIME_UPDATES_PER_S,
};
use crate::run::{EvalRecord, RunError, clear_run_dir, lock_run_dir};

/// How a run directory was opened: the checkpoint to continue, or a new agent.
pub(crate) enum Opened {
    /// `--resume`: the checkpoint [`Launch::resume_from`] names.
    Resumed(Box<LoadedCheckpoint>),
    /// A new run in an empty (or just emptied) directory.
    Fresh(Agent),
}

/// The run directory while a loop writes it.
pub(crate) struct Recorder {
    pub(crate) dir: PathBuf,
    /// This process's lock on the run directory, held while the run writes.
    pub(crate) lock: DirLock,
    pub(crate) checkpoints: Checkpoints,
    pub(crate) evaluator: Evaluator,
    /// When this process started and the wall time accumulated before it.
    segment_start: Instant,
    wall_before: f64,
}

impl Recorder {
    /// Opens `dir` for a run of `config` started as `start`: builds the
    /// evaluator (which can still refuse the configuration, before anything
    /// is written), takes the lock, then loads the checkpoint to resume or
    /// empties the directory and builds a new agent.
    pub(crate) fn open(
        dir: &Path,
        start: StartMode,
        config: &RunConfig,
        launch: &Launch,
    ) -> Result<(Self, Opened), RunError> {
        let evaluator = Evaluator::new(
            sim_env_config(&config.env),
            EvalSettings::from_config(config, launch.threads),
        )?;
        let lock = lock_run_dir(dir, start)?;
        let opened = if start == StartMode::Resume {
            let from = launch
                .resume_from
                .as_ref()
                .ok_or_else(|| RunError::NothingToResume {
                    path: dir.to_path_buf(),
                })?;
            Opened::Resumed(Box::new(load_checkpoint(from, &launch.device)?))
        } else {
            if start == StartMode::Replace {
                clear_run_dir(dir)?;
            }
            std::fs::create_dir_all(dir).map_err(|e| AgentError::io("create", dir, e))?;
            Opened::Fresh(Agent::new(config, &launch.device)?)
        };
        let recorder = Self {
            dir: dir.to_path_buf(),
            lock,
            checkpoints: Checkpoints::new(dir, KEEP_CHECKPOINTS),
            evaluator,
            segment_start: Instant::now(),
            wall_before: 0.0,
        };
        Ok((recorder, opened))
    }

    /// Starts the wall clock of this process at `wall_before` seconds (what
    /// the run had accumulated before it).
    pub(crate) fn start_clock(&mut self, wall_before: f64) {
        self.wall_before = wall_before;
        self.segment_start = Instant::now();
    }

    /// Wall seconds of the run so far, resumed segments included.
    pub(crate) fn wall_s(&self) -> f64 {
        self.wall_before + self.segment_start.elapsed().as_secs_f64()
    }

    /// Wall seconds of this process so far.
    pub(crate) fn segment_s(&self) -> f64 {
        self.segment_start.elapsed().as_secs_f64()
    }

    /// Evaluates `agent`'s greedy policy on the fixed evaluation seeds,
    /// calling `on_progress(done, total)` as episodes finish; the record
    /// carries `step`.
    pub(crate) fn evaluate(
        &mut self,
        agent: &Agent,
        step: u64,
        on_progress: impl FnMut(usize, usize),
    ) -> Result<EvalRecord, RunError> {
        let policy = agent.policy();
        let result = self.evaluator.run(&policy, on_progress)?;
        Ok(EvalRecord {
            step,
            mean_return: result.mean_return,
            success_rate: result.success_rate,
            mean_length: result.mean_length,
        })
    }

    /// The error of a run stopped by a non-finite loss, after `write_summary`
    /// has recorded it (it gets the error's message).
    pub(crate) fn diverged(
        &self,
        error: AgentError,
        previous: u64,
        write_summary: impl FnOnce(String) -> Result<(), AgentError>,
    ) -> RunError {
        let checkpoint = match self.checkpoints.latest() {
            Ok(Some(path)) => path.display().to_string(),
            Ok(None) => "none".into(),
            Err(e) => format!("unreadable ({e})"),
        };
        if let Err(e) = write_summary(error.to_string()) {
            return e.into();
        }
        RunError::Diverged {
            cause: Box::new(error),
            previous,
            run_dir: self.dir.clone(),
            checkpoint,
        }
    }
}

/// Every evaluation of a run, as its checkpoints store them (a JSON array
/// of exact records).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub(crate) struct EvalHistory(Vec<StoredEval>);

impl EvalHistory {
    /// The latest evaluation.
    pub(crate) fn last(&self) -> Option<EvalRecord> {
        self.0.last().map(|&e| e.into())
    }

    /// The evaluation with the highest mean return (the earliest on ties).
    pub(crate) fn best(&self) -> Option<EvalRecord> {
        self.0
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

    /// Evaluations so far.
    pub(crate) fn len(&self) -> usize {
        self.0.len()
    }

    /// Adds `eval`; says whether it beats every earlier one.
    pub(crate) fn push(&mut self, eval: EvalRecord) -> bool {
        let improved = self.best().is_none_or(|b| eval.mean_return > b.mean_return);
        self.0.push(eval.into());
        improved
    }

    /// The metrics columns of the latest evaluation `eval`: its return,
    /// success and length, and the best return so far.
    pub(crate) fn columns(&self, eval: &EvalRecord) -> [(&'static str, f64); 4] {
        let best = self.best().map_or(eval.mean_return, |b| b.mean_return);
        [
            (EVAL_RETURN, eval.mean_return),
            (EVAL_SUCCESS, eval.success_rate),
            (EVAL_LENGTH, eval.mean_length),
            (EVAL_BEST_RETURN, best),
        ]
    }
}

/// Adds one update's scalars to a logging window (`sums` in the agent's
/// metric order) that has `count` updates and `train_s` seconds so far.
pub(crate) fn add_to_window(
    (count, sums, train_s): (&mut u64, &mut [Exact], &mut f64),
    scalars: &[(&'static str, f64)],
    spent: f64,
) {
    *count += 1;
    *train_s += spent;
    for (sum, (_, value)) in sums.iter_mut().zip(scalars) {
        sum.0 += value;
    }
}

/// Appends the window's means of the agent's scalars and its update rate to
/// `record`, and empties the window. A window without updates records nothing.
pub(crate) fn drain_window(
    names: &[&'static str],
    (count, sums, train_s): (&mut u64, &mut [Exact], &mut f64),
    record: &mut Vec<(&'static str, f64)>,
) {
    if *count > 0 {
        let n = *count as f64;
        for (name, sum) in names.iter().zip(sums.iter()) {
            record.push((name, sum.0 / n));
        }
        record.push((TIME_UPDATES_PER_S, n / train_s.max(1e-9)));
    }
    *count = 0;
    sums.fill(Exact(0.0));
    *train_s = 0.0;
}

/// The metrics columns of a run of `agent`: its scalars, then `loop_columns`
/// (the loop's own, before the run columns), the run columns and `last`.
pub(crate) fn columns(
    agent: &Agent,
    loop_columns: &[&'static str],
    last: &[&'static str],
) -> Vec<&'static str> {
    agent
        .metric_names()
        .iter()
        .chain(loop_columns)
        .chain(RUN_COLUMNS)
        .chain(last)
        .copied()
        .collect()
}

/// The metrics writer of a run of `agent`: created for a new run, reopened
/// at `step` (later records cut) for a resumed one.
pub(crate) fn metrics_writer(
    dir: &Path,
    columns: &[&'static str],
    resumed_at: Option<u64>,
) -> Result<MetricsWriter, RunError> {
    Ok(match resumed_at {
        Some(step) => MetricsWriter::resume(dir, columns, step)?,
        None => MetricsWriter::create(dir, columns)?,
    })
}
