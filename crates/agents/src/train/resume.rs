//! What makes a resumed run continue exactly: the comparison of the saved
//! configuration with the new one, floats stored without rounding, and the
//! loops' state read back from a checkpoint with its format checked.

use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::plan::KEEP_CHECKPOINTS;
use crate::checkpoint::Checkpoints;
use crate::config::RunConfig;
use crate::error::AgentError;
use crate::run::{CONFIG_FILE, EvalRecord, RunError, read_json, read_run_config};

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

/// Refuses a resume whose setup differs from the run's, naming every
/// difference; a different thread count only earns a note (the numbers may
/// differ in their last bits from there on).
pub(crate) fn check_same_setup(
    run_dir: &Path,
    differences: Vec<String>,
    (saved_threads, threads): (usize, usize),
    (saved_device, device): (&str, &str),
    notes: &mut Vec<String>,
) -> Result<(), RunError> {
    if !differences.is_empty() {
        return Err(RunError::ResumeMismatch {
            path: run_dir.to_path_buf(),
            differences: differences.join("; "),
        });
    }
    if saved_threads != threads {
        notes.push(format!(
            "the run was started with {saved_threads} threads and resumes with {threads}: \
             updates from here may differ in the last bits from an uninterrupted run"
        ));
    }
    if saved_device != device {
        notes.push(format!(
            "the run was started on device {saved_device} and resumes on {device}: it \
             continues, but no longer bitwise as an uninterrupted run (kernels and float \
             order differ between devices)"
        ));
    }
    Ok(())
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

/// The loop state a checkpoint's `extra` holds, serialised.
pub(crate) fn encode_state<T: Serialize>(
    state: &T,
    what: &'static str,
    checkpoints: &Path,
) -> Result<serde_json::Value, RunError> {
    serde_json::to_value(state).map_err(|e| {
        RunError::Agent(AgentError::Json {
            action: what,
            path: checkpoints.to_path_buf(),
            source: e,
        })
    })
}

/// The loop state of a checkpoint's `extra`, refused unless it has this
/// build's `format` and `scheme` (how batches and noise are drawn): a run
/// continued under another scheme would silently change.
pub(crate) fn decode_state<T: DeserializeOwned>(
    extra: &serde_json::Value,
    what: &str,
    dir: &Path,
    found: impl FnOnce(&T) -> (u32, &str),
    expected: (u32, &str),
) -> Result<T, RunError> {
    let state: T = serde_json::from_value(extra.clone())
        .map_err(|e| corrupt_state(dir, format!("{what} state (`extra`): {e}")))?;
    let (format, scheme) = found(&state);
    if (format, scheme) != expected {
        return Err(corrupt_state(
            dir,
            format!(
                "{what} state format {format} ({scheme}); this build writes format {} ({})",
                expected.0, expected.1
            ),
        ));
    }
    Ok(state)
}

/// A checkpoint's loop state that does not fit the run resuming it.
pub(crate) fn corrupt_state(dir: &Path, message: String) -> RunError {
    AgentError::Corrupt {
        path: dir.join("state.json"),
        message,
    }
    .into()
}

/// The step of a `…/step-NNNNNNNNN` checkpoint folder.
pub(crate) fn checkpoint_step(dir: &Path) -> Option<u64> {
    dir.file_name()?
        .to_str()?
        .strip_prefix("step-")?
        .parse()
        .ok()
}
