//! What both loops settle before any work: how the run starts in its
//! directory, with how many threads, on which device, and — for a resume —
//! from which checkpoint.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::checkpoint::Checkpoints;
use crate::run::{RunError, check_fresh_dir};

/// Regular checkpoints kept in `checkpoints/` (the newest ones).
pub const KEEP_CHECKPOINTS: usize = 2;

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

/// Where and how a validated run goes: the part of a plan both loops share.
#[derive(Debug, Clone)]
pub struct Launch {
    /// Values taken from the dataset and other things worth telling the user.
    pub notes: Vec<String>,
    /// Worker threads (resolved: at least 1).
    pub threads: usize,
    /// The device networks live on (training uses its autodiff form).
    pub device: Device,
    /// When set, the run stops at the next step boundary after a checkpoint.
    pub stop: Option<Arc<AtomicBool>>,
    /// The checkpoint a resume continues from: the newest intact one.
    pub resume_from: Option<PathBuf>,
}

impl Launch {
    /// Checks `run_dir` for the start mode — empty (or replaceable) for a
    /// new run; for a resume, `resumable` (the loop's own checks) and an
    /// intact checkpoint to continue from. `threads` is the resolved count
    /// and `notes` what the plan has to say so far. Nothing is written.
    pub(crate) fn prepare(
        run_dir: &Path,
        start: StartMode,
        verify: bool,
        (threads, device): (usize, Device),
        mut notes: Vec<String>,
        resumable: impl FnOnce(&mut Vec<String>) -> Result<(), RunError>,
    ) -> Result<Self, RunError> {
        let mut resume_from = None;
        match start {
            StartMode::Fresh => check_fresh_dir(run_dir, false)?,
            StartMode::Replace => check_fresh_dir(run_dir, true)?,
            StartMode::Resume => {
                resumable(&mut notes)?;
                resume_from = Some(resume_point(run_dir, verify, &mut notes)?);
            }
        }
        Ok(Self {
            notes,
            threads,
            device,
            stop: None,
            resume_from,
        })
    }

    /// Runs `job` on a rayon pool of [`Launch::threads`] threads, so the
    /// kernels and environments inside use exactly that many.
    pub(crate) fn in_pool<T: Send>(
        &self,
        job: impl FnOnce() -> Result<T, RunError> + Send,
    ) -> Result<T, RunError> {
        rayon::ThreadPoolBuilder::new()
            .num_threads(self.threads)
            .build()
            .map_err(|e| RunError::Threads {
                threads: self.threads,
                message: e.to_string(),
            })?
            .install(job)
    }

    /// Whether the stop flag is raised.
    pub(crate) fn stop_requested(&self) -> bool {
        self.stop
            .as_ref()
            .is_some_and(|s| s.load(std::sync::atomic::Ordering::SeqCst))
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
