//! The run directory a training run writes, and the errors of training and
//! evaluation.
//!
//! Sweep and report tools read run directories, so the layout is part of the
//! interface:
//!
//! ```text
//! DIR/
//!   run.json        how the run was asked for: config source (preset name or
//!                   TOML path), overrides, dataset path and fingerprint,
//!                   threads, notes (values taken from the dataset)
//!   config.json     the resolved RunConfig (`RunConfig::from_json` reads it)
//!   metrics.jsonl   one object per record: `step` and the values recorded
//!   metrics.csv     `step` + fixed columns (the agent's training scalars,
//!                   means over the `train.log_every` window, then
//!                   eval/return, eval/success, eval/length, eval/best_return,
//!                   time/wall, time/updates_per_s); empty where not recorded
//!   summary.json    RunSummary: status, best and final evaluation, wall time,
//!                   updates/s; rewritten atomically at every evaluation and
//!                   when the run stops
//!   checkpoints/    step-NNNNNNNNN/ folders + `latest` (see `checkpoint`)
//!   best/checkpoints/  the checkpoint of the best evaluation so far
//! ```
//!
//! Every file is written atomically (temp + rename), so a reader never sees a
//! half-written one and a killed run leaves the last complete state.

use std::path::{Path, PathBuf};

use equirl_data::DataError;
use equirl_sim::SimError;
use serde::{Deserialize, Serialize};

use crate::error::{AgentError, ConfigError};
use crate::io::write_atomic;
use crate::lock::{DirLock, LOCK_FILE};
use crate::metrics;

/// `run.json`: how the run was asked for.
pub const RUN_FILE: &str = "run.json";
/// `config.json`: the resolved configuration.
pub const CONFIG_FILE: &str = "config.json";
/// `summary.json`: best and final evaluation, status, timing.
pub const SUMMARY_FILE: &str = "summary.json";
/// The folder of the best evaluation's checkpoint.
pub const BEST_DIR: &str = "best";
/// The folder of the regular checkpoints.
pub const CHECKPOINTS_DIR: &str = "checkpoints";
/// An online run's replay-buffer log (`crate::train::online`).
pub const BUFFER_FILE: &str = "buffer.bin";
/// The folder of an online run's checkpoint that reached its return
/// threshold (`crate::train::online`).
pub const REACHED_DIR: &str = "reached";
/// Every name a run directory may hold; `--force` removes only these, so it
/// cannot delete files a run did not write.
pub const RUN_DIR_ENTRIES: &[&str] = &[
    RUN_FILE,
    CONFIG_FILE,
    SUMMARY_FILE,
    metrics::JSONL_FILE,
    metrics::CSV_FILE,
    CHECKPOINTS_DIR,
    BEST_DIR,
    BUFFER_FILE,
    REACHED_DIR,
];

/// Errors of training and evaluation runs.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A network, checkpoint, metrics or config problem.
    #[error(transparent)]
    Agent(#[from] AgentError),
    /// The dataset could not be read or failed validation.
    #[error("reading the dataset {path}")]
    Dataset {
        /// The dataset directory given.
        path: PathBuf,
        /// The data crate's error (names the file inside the dataset).
        #[source]
        source: DataError,
    },
    /// Recording or writing a dataset failed.
    #[error("recording the dataset {path}")]
    Record {
        /// The dataset directory to write.
        path: PathBuf,
        /// The data crate's error.
        #[source]
        source: DataError,
    },
    /// Sampling or augmenting a batch failed.
    #[error("building a training batch")]
    Batch(#[source] DataError),
    /// An online run's replay log could not be written or read back.
    #[error("the online run's replay log")]
    ReplayLog(#[source] DataError),
    /// The simulator rejected a configuration or failed during evaluation.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The configuration disagrees with the dataset it is to be trained on.
    #[error(
        "`{key}` is {config} in the configuration but the dataset {path} has {dataset}; \
         drop the override or use a dataset with {key} = {config}"
    )]
    DatasetMismatch {
        /// The config key (`env.task`, `env.obs_size`, `env.view`, `env.drot`).
        key: &'static str,
        /// The value the configuration asks for.
        config: String,
        /// The dataset's value.
        dataset: String,
        /// The dataset directory.
        path: PathBuf,
    },
    /// A fresh run was asked for in a directory that already holds files.
    #[error(
        "run directory {path} is not empty ({found}); pass --resume to continue the run in it \
         or --force to replace it"
    )]
    RunDirInUse {
        /// The run directory.
        path: PathBuf,
        /// Some of the entries found.
        found: String,
    },
    /// `--force` would delete files that are not part of a run directory.
    #[error(
        "refusing to replace {path}: it holds {found}, which a run does not write (expected only \
         {expected})"
    )]
    NotARunDir {
        /// The directory.
        path: PathBuf,
        /// The unexpected entries.
        found: String,
        /// The names a run directory may hold.
        expected: String,
    },
    /// `--resume` on a directory with no complete checkpoint.
    #[error(
        "nothing to resume in {path}: no complete checkpoint under {path}/checkpoints (start the \
         run without --resume, with --force if the directory is not empty)"
    )]
    NothingToResume {
        /// The run directory.
        path: PathBuf,
    },
    /// `--resume` with a configuration or dataset other than the run's.
    #[error("cannot resume {path} with a different setup: {differences}")]
    ResumeMismatch {
        /// The run directory.
        path: PathBuf,
        /// What differs, `key: saved X, now Y; ...`.
        differences: String,
    },
    /// A loss became non-finite: the run stopped, nothing written was lost.
    #[error(
        "training stopped: {cause}. Metrics and summary in {run_dir} are intact up to update \
         {previous}; last good checkpoint: {checkpoint}"
    )]
    Diverged {
        /// The agent's [`AgentError::NonFiniteLoss`] (loss, value, step); part of
        /// the message, so not repeated as a source.
        cause: Box<AgentError>,
        /// The last update applied.
        previous: u64,
        /// The run directory.
        run_dir: PathBuf,
        /// The newest complete checkpoint, or a note that there is none.
        checkpoint: String,
    },
    /// The thread pool could not be started.
    #[error("cannot start {threads} worker threads: {message}")]
    Threads {
        /// The thread count asked for.
        threads: usize,
        /// rayon's message.
        message: String,
    },
    /// An online run used up its environment steps below its return threshold.
    #[error(
        "{run_dir}: no evaluation exceeded the return threshold {threshold} within {env_steps} \
         environment steps (best: {best}); raise online.max_env_steps (--max-env-steps) and \
         continue with --resume, or lower the threshold"
    )]
    ThresholdNotReached {
        /// The run directory.
        run_dir: PathBuf,
        /// The mean discounted return asked for.
        threshold: f64,
        /// Environment steps played.
        env_steps: u64,
        /// The best evaluation, as text.
        best: String,
    },
    /// Another process is writing the directory (it holds its lock file).
    #[error(
        "{path} is being written by {holder}: wait for it to finish or stop it (a run \
         directory has one writer at a time; --force does not override one)"
    )]
    Locked {
        /// The locked directory.
        path: PathBuf,
        /// Who holds the lock, e.g. `process 1234`.
        holder: String,
    },
    /// A request that cannot be carried out as given.
    #[error("{0}")]
    Usage(String),
}

impl From<ConfigError> for RunError {
    fn from(e: ConfigError) -> Self {
        RunError::Agent(AgentError::Config(e))
    }
}

/// One evaluation's figures, as recorded in metrics and the summary.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalRecord {
    /// The update after which the policy was evaluated.
    pub step: u64,
    /// Mean discounted return over the evaluation episodes.
    pub mean_return: f64,
    /// Fraction of episodes that succeeded.
    pub success_rate: f64,
    /// Mean episode length in steps.
    pub mean_length: f64,
}

/// Where a run stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// Still training (or killed without a chance to say so).
    Running,
    /// All updates done and the final evaluation recorded.
    Complete,
    /// Stopped on request (Ctrl-C) after writing a checkpoint; `--resume` continues.
    Interrupted,
    /// Stopped by a non-finite loss (see `error`).
    Diverged,
}

impl RunStatus {
    /// The word a listing shows for a run of this status in `run_dir`: the
    /// status as stored, except that `running` with no process holding the
    /// run's lock is `stale` (its process died: kill -9, power loss).
    pub fn observed(self, run_dir: &Path) -> &'static str {
        match self {
            RunStatus::Running if !DirLock::is_held(run_dir) => "stale",
            RunStatus::Running => "running",
            RunStatus::Complete => "complete",
            RunStatus::Interrupted => "interrupted",
            RunStatus::Diverged => "diverged",
        }
    }
}

/// `summary.json`: what a sweep or report reads of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    /// Where the run stands.
    pub status: RunStatus,
    /// Algorithm name (`cql`, `iql`, `bc`).
    pub algo: String,
    /// Task name.
    pub task: String,
    /// Master seed.
    pub seed: u64,
    /// Updates applied so far.
    pub step: u64,
    /// Updates the run is configured for.
    pub updates: u64,
    /// The evaluation with the highest mean return (the earliest on ties).
    pub best_eval: Option<EvalRecord>,
    /// The evaluation after the last update (present once the run is complete).
    pub final_eval: Option<EvalRecord>,
    /// Number of evaluations so far.
    pub evaluations: usize,
    /// Wall-clock seconds, summed over resumed segments (up to the last checkpoint of
    /// each earlier segment).
    pub wall_s: f64,
    /// Seconds spent in updates (sampling, augmentation, gradient steps).
    pub train_s: f64,
    /// Updates per second of training time.
    pub updates_per_s: f64,
    /// The error that stopped the run, for `diverged`.
    pub error: Option<String>,
}

impl RunSummary {
    /// Reads `summary.json` of a run directory.
    pub fn read(run_dir: &Path) -> Result<Self, AgentError> {
        read_json(&run_dir.join(SUMMARY_FILE))
    }

    /// Writes `summary.json` atomically.
    pub fn write(&self, run_dir: &Path) -> Result<(), AgentError> {
        write_json(&run_dir.join(SUMMARY_FILE), self)
    }
}

/// What identifies a dataset well enough to notice a resume on other data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetFingerprint {
    /// Minari dataset id.
    pub dataset_id: String,
    /// Episodes.
    pub episodes: usize,
    /// Transitions.
    pub transitions: usize,
    /// Mean discounted return.
    pub mean_return: f64,
}

/// `run.json`: how the run was asked for, so `--resume` can redo the same
/// resolution and a report can say where the numbers came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunOrigin {
    /// Preset name or TOML path.
    pub source: String,
    /// `dotted.key=value` overrides, in the order applied.
    pub overrides: Vec<String>,
    /// The dataset directory, as given (for display).
    pub dataset: PathBuf,
    /// The same, made absolute when the run started, so a resume from
    /// another working directory finds it (absent in older runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dataset_absolute: Option<PathBuf>,
    /// The dataset it held.
    pub fingerprint: DatasetFingerprint,
    /// Worker threads (same seed + same threads → same numbers).
    pub threads: usize,
    /// The device it trained on ([`crate::device::device_label`]; `cpu` in
    /// runs from before devices were recorded).
    #[serde(default = "crate::device::cpu_label")]
    pub device: String,
    /// Values adopted from the dataset, and other notes made when resolving.
    pub notes: Vec<String>,
    /// The equirl version that started the run.
    pub version: String,
}

impl RunOrigin {
    /// The dataset directory to read: the path as given where it exists
    /// from here, else the absolute one recorded at the start.
    pub fn dataset_path(&self) -> PathBuf {
        match &self.dataset_absolute {
            Some(abs) if !self.dataset.exists() && abs.exists() => abs.clone(),
            _ => self.dataset.clone(),
        }
    }

    /// Reads `run.json` of a run directory.
    pub fn read(run_dir: &Path) -> Result<Self, AgentError> {
        read_json(&run_dir.join(RUN_FILE))
    }

    /// Writes `run.json` atomically.
    pub fn write(&self, run_dir: &Path) -> Result<(), AgentError> {
        write_json(&run_dir.join(RUN_FILE), self)
    }
}

/// Checks that a fresh run may start in `dir`: it is absent or empty, or
/// (`force`) holds only run-directory entries.
pub(crate) fn check_fresh_dir(dir: &Path, force: bool) -> Result<(), RunError> {
    let entries = list_entries(dir)?;
    if entries.is_empty() {
        return Ok(());
    }
    if !force {
        return Err(RunError::RunDirInUse {
            path: dir.to_path_buf(),
            found: shortlist(&entries),
        });
    }
    let foreign: Vec<String> = entries.into_iter().filter(|e| !is_run_entry(e)).collect();
    if foreign.is_empty() {
        Ok(())
    } else {
        Err(RunError::NotARunDir {
            path: dir.to_path_buf(),
            found: shortlist(&foreign),
            expected: RUN_DIR_ENTRIES.join(", "),
        })
    }
}

/// Locks a run directory for the run about to start in it and checks again,
/// under the lock, that a fresh run may start there: the check made while
/// planning may be stale if another writer came and went in between.
/// The lock removes the directory on drop if it created it, until the
/// caller calls `discard_on_drop(false)` once the run is set up.
pub(crate) fn lock_run_dir(
    dir: &Path,
    start: crate::train::StartMode,
) -> Result<DirLock, RunError> {
    let mut lock = DirLock::acquire(dir)?;
    // Until the caller has set the run up (it disarms this then).
    lock.discard_on_drop(lock.created());
    match start {
        crate::train::StartMode::Fresh => check_fresh_dir(dir, false)?,
        crate::train::StartMode::Replace => check_fresh_dir(dir, true)?,
        crate::train::StartMode::Resume => {}
    }
    Ok(lock)
}

/// Removes what an earlier run wrote into `dir` (after [`check_fresh_dir`]).
pub(crate) fn clear_run_dir(dir: &Path) -> Result<(), AgentError> {
    for name in list_entries(dir)? {
        if !is_run_entry(&name) {
            continue;
        }
        let path = dir.join(&name);
        let result = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        };
        result.map_err(|e| AgentError::io("remove", &path, e))?;
    }
    Ok(())
}

/// Leftovers of an atomic write that was cut short (`NAME.tmp`).
/// Whether a run wrote `name`: its files, their temporaries, and the
/// `reached-<threshold>` checkpoints of a run whose threshold was raised.
fn is_run_entry(name: &str) -> bool {
    RUN_DIR_ENTRIES.contains(&name)
        || is_temporary(name)
        || name
            .strip_prefix(REACHED_DIR)
            .is_some_and(|rest| rest.starts_with('-'))
}

fn is_temporary(name: &str) -> bool {
    name.strip_suffix(".tmp")
        .is_some_and(|base| RUN_DIR_ENTRIES.contains(&base))
}

fn list_entries(dir: &Path) -> Result<Vec<String>, AgentError> {
    match std::fs::read_dir(dir) {
        Ok(entries) => {
            let mut names = Vec::new();
            for entry in entries {
                let entry = entry.map_err(|e| AgentError::io("list", dir, e))?;
                let name = entry.file_name().to_string_lossy().into_owned();
                // The lock file is not the run's: it is never listed, so
                // never counted or removed (removing a held one would let a
                // second writer lock a new file).
                if name != LOCK_FILE {
                    names.push(name);
                }
            }
            names.sort();
            Ok(names)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(AgentError::io("list", dir, e)),
    }
}

fn shortlist(names: &[String]) -> String {
    let mut s = names.iter().take(5).cloned().collect::<Vec<_>>().join(", ");
    if names.len() > 5 {
        s.push_str(&format!(", … ({} entries)", names.len()));
    }
    s
}

/// Reads a run directory's resolved configuration (`config.json`).
pub fn read_run_config(run_dir: &Path) -> Result<crate::config::RunConfig, RunError> {
    let path = run_dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| AgentError::io("read", &path, e))?;
    crate::config::RunConfig::from_json(&text).map_err(|e| {
        RunError::Agent(AgentError::Corrupt {
            path,
            message: e.to_string(),
        })
    })
}

/// Reads and parses a JSON file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, AgentError> {
    let text = std::fs::read_to_string(path).map_err(|e| AgentError::io("read", path, e))?;
    serde_json::from_str(&text).map_err(|e| AgentError::Json {
        action: "parse",
        path: path.to_path_buf(),
        source: e,
    })
}

/// Writes a value as pretty JSON, atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), AgentError> {
    let mut json = serde_json::to_vec_pretty(value).map_err(|e| AgentError::Json {
        action: "serialise",
        path: path.to_path_buf(),
        source: e,
    })?;
    json.push(b'\n');
    write_atomic(path, &json)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn force_replaces_only_run_directories() {
        let dir = std::env::temp_dir().join(format!("equirl-rundir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        check_fresh_dir(&dir, false).unwrap();
        std::fs::create_dir_all(dir.join(CHECKPOINTS_DIR).join("step-000000001")).unwrap();
        std::fs::write(dir.join("metrics.csv"), "step\n").unwrap();
        std::fs::write(dir.join("summary.json.tmp"), "{").unwrap();
        let e = check_fresh_dir(&dir, false).unwrap_err().to_string();
        assert!(e.contains("not empty") && e.contains("--resume"), "{e}");
        check_fresh_dir(&dir, true).unwrap();
        clear_run_dir(&dir).unwrap();
        assert!(list_entries(&dir).unwrap().is_empty());

        std::fs::write(dir.join("notes.txt"), "mine").unwrap();
        std::fs::write(dir.join("metrics.csv"), "step\n").unwrap();
        let e = check_fresh_dir(&dir, true).unwrap_err().to_string();
        assert!(e.contains("notes.txt") && e.contains("refusing"), "{e}");
        assert!(dir.join("notes.txt").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
