//! Running a grid: the local executor, the child side of its progress
//! protocol, one cell on its own (`--only-index`), and what a dry run tells.
//!
//! # How a cell runs
//!
//! [`execute`] runs every runnable cell on a worker pool ([`run_pool`]). With
//! a [`Schedule::child_binary`], each cell trains in a child process
//! (`BINARY sweep ROOT/spec.toml --only-index I --threads T --worker`): each
//! child owns its rayon pool, allocator and burn's process-wide autodiff
//! state, and a crash (or an out-of-memory kill) ends one run, not the sweep.
//! The child ([`run_one`] with [`CellOutput::Lines`]) prints its progress as
//! one [`CellProgress`] JSON line per update batch on stdout and its messages
//! to the cell's log file under `ROOT/logs/`. Children read the copy of the
//! spec the sweep writes into its root ([`SPEC_COPY`]), so editing the spec
//! file during a sweep cannot renumber the cells. Without a child binary,
//! cells train on threads of this process, each inside its own rayon pool of
//! T threads.
//!
//! Ctrl-C reaches the children too (same process group): each stops after a
//! checkpoint, no new cell starts, and rerunning resumes.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use equirl_agents::RunStatus;
use equirl_agents::error::error_chain;
use equirl_agents::io::write_atomic;
use equirl_agents::run::RunSummary;
use equirl_data::collect::{AUTHORS_ENVS, Protocol};

use super::{
    Cell, CellProgress, CellStatus, DatasetSource, Grid, NeededDataset, PoolEvent, SweepError,
    SweepSpec, cell_status, pool_size, run_cell, run_pool,
};
use crate::stop::stop_flag;

/// The copy of the spec a sweep writes into its root (what children read).
pub const SPEC_COPY: &str = "spec.toml";

/// How the caller wants cells run, over the spec's `workers` and `threads`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Schedule {
    /// Parallel runs (default: the spec's, else cores / threads, at most one per run).
    pub workers: Option<usize>,
    /// Threads per run (default: the spec's, else cores / workers).
    pub threads: Option<usize>,
    /// The `equirl` binary to train each cell in a child process of; `None`:
    /// on threads of this process. The caller names it (the binary passes
    /// itself) so that tests can run any program.
    pub child_binary: Option<PathBuf>,
}

impl Schedule {
    /// Workers × threads for `runnable` cells (see [`pool_size`]).
    pub fn pool(&self, grid: &Grid, runnable: usize) -> (usize, usize) {
        pool_size(
            cores(),
            runnable,
            self.workers.or(grid.spec.workers),
            self.threads.or(grid.spec.threads),
        )
    }

    /// Threads of a run outside the pool (`--only-index`, a Slurm array
    /// task): one unless the caller or the spec says otherwise.
    pub fn threads(&self, grid: &Grid) -> usize {
        self.threads.or(grid.spec.threads).unwrap_or(1)
    }
}

/// The cores this process may use.
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// What a sweep did.
#[derive(Debug, Clone, Default)]
pub struct SweepOutcome {
    /// Cells trained (or resumed) now, to completion.
    pub completed: usize,
    /// Cells that were already complete (or diverged earlier) and were skipped.
    pub skipped: usize,
    /// Cells stopped by Ctrl-C after a checkpoint.
    pub interrupted: usize,
    /// Cells that failed: (grid index, message).
    pub failed: Vec<(usize, String)>,
    /// Workers × threads used.
    pub pool: (usize, usize),
    /// Wall seconds of the whole sweep, dataset collection included.
    pub wall_s: f64,
}

/// What [`execute`] reports as it goes, on the calling thread, for a display.
#[derive(Debug, Clone, Copy)]
pub enum SweepEvent<'a> {
    /// A dataset the runnable cells need is being made (or checked): all of
    /// them come before the first run.
    DatasetStarted(&'a NeededDataset),
    /// Progress of that dataset, counted as [`Grid::ensure_dataset`] counts.
    DatasetProgress {
        /// Done so far.
        done: usize,
        /// Of this many.
        total: usize,
    },
    /// That dataset is there; `collected`: made now rather than found.
    DatasetDone {
        /// The dataset.
        needed: &'a NeededDataset,
        /// Whether it was made now.
        collected: bool,
    },
    /// The runs start (not sent when every cell is done already).
    RunsStarting {
        /// Cells to run now.
        runs: usize,
        /// Cells skipped (complete or diverged).
        skipped: usize,
        /// Parallel runs.
        workers: usize,
        /// Threads per run.
        threads: usize,
    },
    /// The worker pool's events.
    Pool(&'a PoolEvent),
}

/// The status of every cell.
pub fn statuses(grid: &Grid) -> Result<Vec<CellStatus>, SweepError> {
    grid.cells
        .iter()
        .map(|c| {
            cell_status(c).map_err(|e| SweepError::CellState {
                cell: c.name(),
                source: Box::new(e),
            })
        })
        .collect()
}

/// Writes `ROOT/spec.toml`, the spec as the grid was expanded from (its
/// name included, which a copy's file stem would no longer give).
pub fn write_spec_copy(grid: &Grid) -> Result<PathBuf, SweepError> {
    let mut spec: SweepSpec = grid.spec.clone();
    spec.name = Some(grid.name.clone());
    let text = toml::to_string_pretty(&spec).map_err(SweepError::SerialiseSpec)?;
    std::fs::create_dir_all(&grid.root).map_err(|e| SweepError::CreateDir {
        path: grid.root.clone(),
        source: e,
    })?;
    let path = grid.root.join(SPEC_COPY);
    write_atomic(&path, text.as_bytes())?;
    Ok(path)
}

/// Runs every runnable cell of `grid` (collecting the datasets they need
/// first); writes `ROOT/sweep.json` and `ROOT/spec.toml`. A cell's failure
/// is in the outcome, not an error: the other cells still run. `on_event`
/// is `Send` like the training loops' progress callbacks, since a
/// sub-optimal dataset's progress comes from its SACfD run's.
pub fn execute(
    grid: &Grid,
    schedule: &Schedule,
    mut on_event: impl FnMut(SweepEvent<'_>) + Send,
) -> Result<SweepOutcome, SweepError> {
    let start = Instant::now();
    let _root = grid.lock_root()?;
    grid.write_manifest()?;
    let spec_copy = write_spec_copy(grid)?;
    let statuses = statuses(grid)?;
    let runnable: Vec<usize> = statuses
        .iter()
        .enumerate()
        .filter(|(_, s)| s.runnable())
        .map(|(i, _)| i)
        .collect();
    let skipped = grid.cells.len() - runnable.len();
    let (workers, threads) = schedule.pool(grid, runnable.len());
    let mut outcome = SweepOutcome {
        skipped,
        pool: (workers, threads),
        ..SweepOutcome::default()
    };

    // Datasets first, with every core: collection is cheap next to training,
    // and a missing given dataset should fail before hours of training.
    let needed: Vec<_> = grid
        .needed_datasets()
        .into_iter()
        .filter(|d| {
            runnable
                .iter()
                .any(|&i| grid.cells[i].dataset_path == d.path)
        })
        .collect();
    for d in &needed {
        on_event(SweepEvent::DatasetStarted(d));
        let collected = grid.ensure_dataset(d, cores(), Some(stop_flag()), |done, total| {
            on_event(SweepEvent::DatasetProgress { done, total })
        })?;
        on_event(SweepEvent::DatasetDone {
            needed: d,
            collected,
        });
    }
    if runnable.is_empty() {
        outcome.wall_s = start.elapsed().as_secs_f64();
        return Ok(outcome);
    }
    on_event(SweepEvent::RunsStarting {
        runs: runnable.len(),
        skipped,
        workers,
        threads,
    });

    let stop = stop_flag();
    let device = grid.burn_device()?;
    let execute_cell =
        |_: usize, index: usize, report: &mut (dyn FnMut(CellProgress) + Send)| match &schedule
            .child_binary
        {
            Some(binary) => run_child(binary, grid, &spec_copy, index, threads, report),
            None => run_cell(
                grid,
                &grid.cells[index],
                threads,
                &device,
                Some(Arc::clone(&stop)),
                &mut |p: &CellProgress| report(p.clone()),
            )
            .map_err(|e| error_chain(&e)),
        };
    let results = run_pool(&runnable, workers, &stop, execute_cell, |event| {
        on_event(SweepEvent::Pool(event))
    });
    // Cells the pool never started (Ctrl-C) count as interrupted: a rerun does them.
    outcome.interrupted = runnable.len() - results.len();
    for (index, result) in results {
        match result {
            Ok(s) if s.status == RunStatus::Complete => outcome.completed += 1,
            Ok(s) if s.status == RunStatus::Diverged => outcome.failed.push((
                index,
                format!(
                    "diverged: {}",
                    s.error.unwrap_or_else(|| "non-finite loss".into())
                ),
            )),
            Ok(_) => outcome.interrupted += 1,
            Err(e) => outcome.failed.push((index, e)),
        }
    }
    outcome.wall_s = start.elapsed().as_secs_f64();
    Ok(outcome)
}

/// Trains one cell in a child process of `binary`; its stderr goes to the
/// cell's log, its stdout carries progress lines.
fn run_child(
    binary: &Path,
    grid: &Grid,
    spec_copy: &Path,
    index: usize,
    threads: usize,
    report: &mut (dyn FnMut(CellProgress) + Send),
) -> Result<RunSummary, String> {
    let cell = &grid.cells[index];
    let log_path = cell.log_path(&grid.root);
    let open_log = || -> std::io::Result<std::fs::File> {
        if let Some(dir) = log_path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
    };
    let log = open_log().map_err(|e| format!("cannot open the log {}: {e}", log_path.display()))?;
    // A CPU sweep's children get the arguments they always did.
    let device = if grid.device.is_cpu() {
        Vec::new()
    } else {
        vec!["--device".to_string(), grid.device.to_string()]
    };
    let mut child = Command::new(binary)
        .arg("sweep")
        .arg(spec_copy)
        .args(["--only-index", &index.to_string()])
        .args(["--threads", &threads.to_string()])
        .args(&device)
        .arg("--worker")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::from(log))
        .spawn()
        .map_err(|e| format!("cannot start a worker process: {e}"))?;
    if let Some(out) = child.stdout.take() {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if let Ok(p) = serde_json::from_str::<CellProgress>(&line) {
                report(p);
            }
        }
    }
    let status = child
        .wait()
        .map_err(|e| format!("waiting for the worker: {e}"))?;
    if !status.success() {
        let tail = std::fs::read_to_string(&log_path)
            .ok()
            .and_then(|t| {
                t.lines()
                    .rev()
                    .find(|l| !l.trim().is_empty())
                    .map(String::from)
            })
            .unwrap_or_default();
        return Err(format!("worker exited with {status}: {tail}"));
    }
    RunSummary::read(&cell.run_dir).map_err(|e| format!("{e}"))
}

/// Where [`run_one`] sends the cell's progress.
pub enum CellOutput<'a> {
    /// The child side of a sweep: [`CellProgress`] JSON lines, a few per
    /// second, on the pipe its parent reads (the child's stdout). A broken
    /// pipe means the parent died (e.g. kill -9), so the run stops after a
    /// checkpoint rather than run on as an orphan.
    Lines(Box<dyn Write + Send + 'a>),
    /// Every update batch to a callback (a display).
    Callback(&'a mut (dyn FnMut(&CellProgress) + Send)),
}

/// Trains one cell in this process, its dataset made first (`on_collected`
/// hears of one made now): what `--only-index I` runs, as a cluster array
/// task or as a sweep's child ([`CellOutput::Lines`]). Outside a sweep it
/// also writes the manifest, so `equirl report ROOT` knows the grid (rows,
/// columns, seeds) even when every cell was run this way (atomically: array
/// tasks may race); a child leaves it to its parent.
pub fn run_one(
    grid: &Grid,
    cell: &Cell,
    threads: usize,
    output: CellOutput<'_>,
    mut on_collected: impl FnMut(&Path),
) -> Result<RunSummary, SweepError> {
    if matches!(output, CellOutput::Callback(_)) {
        grid.write_manifest()?;
    }
    let stop = stop_flag();
    if let Some(needed) = grid
        .needed_datasets()
        .into_iter()
        .find(|d| d.path == cell.dataset_path)
        && grid.ensure_dataset(&needed, threads, Some(Arc::clone(&stop)), |_, _| {})?
    {
        on_collected(&needed.path);
    }
    let parent_gone = Arc::clone(&stop);
    let device = grid.burn_device()?;
    let mut lines;
    let progress: &mut (dyn FnMut(&CellProgress) + Send) = match output {
        CellOutput::Callback(f) => f,
        CellOutput::Lines(mut out) => {
            let mut throttle = Throttle::default();
            lines = move |p: &CellProgress| {
                if throttle.due(p) && send_line(&mut out, p).is_err_and(is_broken_pipe) {
                    parent_gone.store(true, Ordering::SeqCst);
                }
            };
            &mut lines
        }
    };
    run_cell(grid, cell, threads, &device, Some(stop), progress).map_err(|e| SweepError::Cell {
        cell: cell.name(),
        source: Box::new(e),
    })
}

/// One progress line of the child protocol, flushed at once (the parent
/// shows it live).
fn send_line(out: &mut dyn Write, p: &CellProgress) -> std::io::Result<()> {
    let mut line = serde_json::to_vec(p).map_err(std::io::Error::from)?;
    line.push(b'\n');
    out.write_all(&line)?;
    out.flush()
}

fn is_broken_pipe(e: std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::BrokenPipe
}

/// Limits a child's progress lines to a few per second (every evaluation
/// change and the last update always go out).
#[derive(Default)]
struct Throttle {
    last: Option<Instant>,
    last_eval: Option<(u64, f64, f64)>,
}

impl Throttle {
    fn due(&mut self, p: &CellProgress) -> bool {
        let now = Instant::now();
        let due = self
            .last
            .is_none_or(|t| now.duration_since(t) >= Duration::from_millis(250))
            || p.last_eval != self.last_eval
            || p.step == p.updates;
        if due {
            self.last = Some(now);
            self.last_eval = p.last_eval;
        }
        due
    }
}

/// What an expert dataset holds and how it is collected, for a dry run:
/// ` (…)`, empty for a given dataset.
pub fn describe_dataset(source: &DatasetSource) -> String {
    let s = |n: usize| if n == 1 { "" } else { "s" };
    match *source {
        DatasetSource::ExpertEpisodes {
            episodes: n,
            seed,
            protocol: Protocol::WholeEpisodes,
        } => format!(
            " ({n} whole expert episode{}, seed {seed}, protocol whole-episodes)",
            s(n)
        ),
        DatasetSource::ExpertEpisodes {
            episodes: n,
            seed,
            protocol: Protocol::Authors,
        } => format!(
            " ({n} expert demo{}, seed {seed}, protocol authors: {AUTHORS_ENVS} lock-step \
             environments until {n} episode{} finished)",
            s(n),
            s(n)
        ),
        DatasetSource::ExpertTransitions { transitions, seed } => {
            format!(" ({transitions} expert transitions, seed {seed})")
        }
        DatasetSource::Suboptimal {
            threshold,
            episodes,
            transitions,
            seed,
            ..
        } => {
            let size = match (episodes, transitions) {
                (Some(n), _) => format!("{n} episode{}", s(n)),
                (None, Some(m)) => format!("{m} transitions"),
                (None, None) => String::new(),
            };
            format!(
                " (sub-optimal: SACfD seed {seed} online until its evaluation return exceeds \
                 {threshold}, then {size} recorded greedily)"
            )
        }
        DatasetSource::Given => String::new(),
    }
}

/// For a dry run: where the SACfD run of a sub-optimal dataset stands and
/// what it may still cost (none for other datasets).
pub fn suboptimal_cost(grid: &Grid, needed: &NeededDataset) -> Option<String> {
    let run_dir = needed.source.suboptimal_run_dir(&needed.path)?;
    let budget = equirl_agents::config::load_config(&grid.spec.preset, &[])
        .map(|c| c.online.max_env_steps)
        .ok();
    let budget = budget.map_or(String::new(), |b| {
        format!(" of at most {b} (online.max_env_steps)")
    });
    Some(
        match equirl_agents::train::online::OnlineSummary::read(&run_dir) {
            Ok(s) => format!(
                "  SACfD run {}: {:?} at {} env steps{budget}, threshold {:?}",
                run_dir.display(),
                s.status,
                s.env_steps,
                s.threshold
            ),
            Err(_) => format!(
                "  SACfD run {}: to start; costs up to the env steps{budget} plus the expert seeding",
                run_dir.display()
            ),
        },
    )
}

#[cfg(test)]
mod tests;
