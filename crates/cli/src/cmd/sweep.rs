//! `equirl sweep SPEC.toml`: a grid of training runs (tasks × datasets ×
//! variants × seeds) on a local worker pool, resumable, or as a Slurm array.
//!
//! The grid, its layout, the resume rules, how its cells run and the Slurm
//! script are the library's (`equirl_experiments::sweep`, `::exec`,
//! `::slurm`); this module parses, wires and displays. Cells run in child
//! processes of this binary (`equirl sweep ROOT/spec.toml --only-index I
//! --threads T --worker`); when the running program is not the `equirl`
//! binary (tests through [`crate::run`]) or `--in-process` is given, they
//! train on threads of this process instead.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use equirl_agents::run::RunSummary;
use equirl_experiments::sweep::exec::{
    self, CellOutput, Schedule, SweepEvent, SweepOutcome, describe_dataset, statuses,
    suboptimal_cost,
};
use equirl_experiments::sweep::{
    CellProgress, CellStatus, DatasetSource, Grid, PoolEvent, SweepSpec, slurm,
};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Arguments of `sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Sweep spec (TOML; see experiments/README.md).
    pub spec: PathBuf,
    /// List the runs and their status (and the datasets to collect); run nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Write an sbatch array script here (one grid cell per array task, same
    /// layout as a local sweep) instead of running.
    #[arg(long, value_name = "FILE", conflicts_with = "dry_run")]
    pub slurm: Option<PathBuf>,
    /// Extra `#SBATCH` lines for --slurm, e.g. `--slurm-opt time=04:00:00` (repeatable).
    #[arg(long, value_name = "KEY=VALUE", requires = "slurm")]
    pub slurm_opt: Vec<String>,
    /// Run only the cell with this grid index (what a Slurm array task runs).
    #[arg(long)]
    pub only_index: Option<usize>,
    /// Gradient updates of every run, replacing the spec's (per-variant ones included).
    #[arg(long, value_parser = crate::toml_u64())]
    pub updates: Option<u64>,
    /// Override a config key of every run, after the spec's own `set` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output root, replacing the spec's `root`.
    #[arg(long)]
    pub root: Option<PathBuf>,
    /// How the runs are scheduled.
    #[command(flatten)]
    pub exec: Execution,
    /// Internal: the child side of a sweep (progress as JSON lines on stdout).
    #[arg(long, hide = true, requires = "only_index")]
    pub worker: bool,
}

/// How [`execute`] runs a grid's cells (flags of `sweep` and `quickstart`).
#[derive(Debug, Clone, Default, Args)]
pub struct Execution {
    /// Parallel runs (default: the spec's, else cores / threads, at most one per run).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Threads per run (default: the spec's, else cores / workers; 1 when several runs go in parallel).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Train runs on threads of this process instead of child processes.
    #[arg(long)]
    pub in_process: bool,
    /// Print no progress bars (one line per finished run instead).
    #[arg(long)]
    pub quiet: bool,
    /// Where the networks run.
    /// Where the networks run.
    #[command(flatten)]
    pub device: crate::DeviceArg,
}

impl Execution {
    /// The library's schedule: cells in child processes of this program
    /// when it is the `equirl` binary, unless `--in-process`.
    pub fn schedule(&self) -> Schedule {
        Schedule {
            workers: self.workers,
            threads: self.threads,
            child_binary: if self.in_process {
                None
            } else {
                equirl_binary()
            },
        }
    }
}

/// The running program when it is the `equirl` binary (not a test harness,
/// which would not understand `sweep --worker`).
fn equirl_binary() -> Option<PathBuf> {
    std::env::current_exe()
        .ok()
        .filter(|p| p.file_stem().is_some_and(|s| s == "equirl"))
}

/// Runs `equirl sweep`.
pub fn run(args: &SweepArgs) -> Result<()> {
    let grid = grid_of(args)?;
    let exec = args.exec.clone();
    if let Some(index) = args.only_index {
        return run_one(&grid, index, &exec, args.worker);
    }
    if args.dry_run {
        return dry_run(&grid, &exec);
    }
    if let Some(script) = &args.slurm {
        return write_slurm(&grid, &args.spec, script, &exec, &args.slurm_opt);
    }
    let outcome = execute(&grid, &exec)?;
    finish(&grid, &outcome)
}

/// The spec with the command line's `--updates`, `--set` and `--root` applied, expanded.
fn grid_of(args: &SweepArgs) -> Result<Grid> {
    let mut spec = SweepSpec::from_file(&args.spec)?;
    if let Some(n) = args.updates {
        spec.updates = Some(n);
        for v in &mut spec.variants {
            v.updates = None;
        }
    }
    spec.set.extend(args.set.iter().cloned());
    if let Some(root) = &args.root {
        spec.root = root.clone();
    }
    Ok(Grid::new(spec, &args.spec.display().to_string())?.with_device(args.exec.device.spec))
}

/// Prints the outcome and fails when a cell failed.
fn finish(grid: &Grid, outcome: &SweepOutcome) -> Result<()> {
    eprintln!(
        "sweep {}: {} run{} completed now, {} already done, {} interrupted, {} failed ({:.0} s, \
         {} worker{} × {} thread{})",
        grid.name,
        outcome.completed,
        plural(outcome.completed),
        outcome.skipped,
        outcome.interrupted,
        outcome.failed.len(),
        outcome.wall_s,
        outcome.pool.0,
        plural(outcome.pool.0),
        outcome.pool.1,
        plural(outcome.pool.1),
    );
    if outcome.interrupted > 0 {
        eprintln!("interrupted: rerun the same command to resume");
    }
    if !outcome.failed.is_empty() {
        let list: Vec<String> = outcome
            .failed
            .iter()
            .map(|(i, msg)| {
                let cell = &grid.cells[*i];
                format!(
                    "  [{i}] {}: {msg} (log: {})",
                    cell.name(),
                    cell.log_path(&grid.root).display()
                )
            })
            .collect();
        bail!(
            "{} run{} failed:\n{}",
            outcome.failed.len(),
            plural(outcome.failed.len()),
            list.join("\n")
        );
    }
    println!("tables and plots: equirl report {}", grid.root.display());
    Ok(())
}

fn plural(n: usize) -> &'static str {
    if n == 1 { "" } else { "s" }
}

/// `--dry-run`: one line per cell with its status, then the datasets and the pool.
fn dry_run(grid: &Grid, exec: &Execution) -> Result<()> {
    let statuses = statuses(grid)?;
    let width = grid.cells.len().saturating_sub(1).to_string().len();
    for (cell, status) in grid.cells.iter().zip(&statuses) {
        println!(
            "{:>width$}  {:<12} {:>7} updates  {}",
            cell.index,
            status.word(),
            cell.updates,
            cell.run_dir.display()
        );
    }
    for needed in grid.needed_datasets() {
        let state = if needed.path.exists() {
            "present"
        } else if matches!(needed.source, DatasetSource::Given) {
            "MISSING (must be made first)"
        } else {
            "to collect"
        };
        println!(
            "dataset {}  {state}{}",
            needed.path.display(),
            describe_dataset(&needed.source)
        );
        if !needed.path.exists()
            && let Some(line) = suboptimal_cost(grid, &needed)
        {
            println!("{line}");
        }
    }
    let runnable = statuses.iter().filter(|s| s.runnable()).count();
    let (k, t) = exec.schedule().pool(grid, runnable);
    println!(
        "{} runs: {} to run, {} complete, {} other; {k} worker{} × {t} thread{}",
        grid.cells.len(),
        runnable,
        statuses
            .iter()
            .filter(|s| matches!(s, CellStatus::Complete { .. }))
            .count(),
        statuses
            .iter()
            .filter(|s| matches!(s, CellStatus::Diverged { .. }))
            .count(),
        plural(k),
        plural(t)
    );
    Ok(())
}

/// `--slurm FILE`: an sbatch array script with one task per grid cell.
fn write_slurm(
    grid: &Grid,
    spec: &Path,
    script: &Path,
    exec: &Execution,
    extra: &[String],
) -> Result<()> {
    let threads = exec.schedule().threads(grid);
    let exe = std::env::current_exe().context("locating the equirl binary")?;
    slurm::write_slurm(grid, spec, script, threads, &exe, extra)?;
    println!(
        "wrote {} ({} array tasks, {threads} cpu{} each); submit with: sbatch {}",
        script.display(),
        grid.cells.len(),
        plural(threads),
        script.display()
    );
    Ok(())
}

/// `--only-index I`: one cell in this process (its dataset made first); a
/// sweep's child (`--worker`) reports progress as JSON lines on stdout.
fn run_one(grid: &Grid, index: usize, exec: &Execution, worker: bool) -> Result<()> {
    let cell = grid.cell(index)?;
    let threads = exec.schedule().threads(grid);
    let bar = if worker || exec.quiet {
        ProgressBar::hidden()
    } else {
        cell_bar(ProgressBar::new(cell.updates))
    };
    let mut show = |p: &CellProgress| show_progress(&bar, &cell.name(), p);
    let output = if worker {
        CellOutput::Lines(Box::new(std::io::stdout()))
    } else {
        CellOutput::Callback(&mut show)
    };
    let summary = exec::run_one(grid, cell, threads, output, |path| {
        eprintln!("collected {}", path.display())
    })?;
    bar.finish_and_clear();
    eprintln!("{}: {}", cell.name(), summary_line(&summary));
    Ok(())
}

/// A one-line account of a run's summary.
pub fn summary_line(s: &RunSummary) -> String {
    let eval = |e: Option<equirl_agents::EvalRecord>| {
        e.map_or("-".to_string(), |e| {
            format!(
                "{:.4} ({:.0}% success, update {})",
                e.mean_return,
                100.0 * e.success_rate,
                e.step
            )
        })
    };
    format!(
        "{:?} at {}/{}; best {}; final {}; {:.0} s",
        s.status,
        s.step,
        s.updates,
        eval(s.best_eval),
        eval(s.final_eval),
        s.wall_s
    )
}

fn cell_bar(bar: ProgressBar) -> ProgressBar {
    if let Ok(style) = ProgressStyle::with_template("{prefix:.bold} {bar:20} {pos}/{len} {msg}") {
        bar.set_style(style);
    }
    bar
}

fn show_progress(bar: &ProgressBar, name: &str, p: &CellProgress) {
    bar.set_prefix(name.to_string());
    bar.set_length(p.updates);
    bar.set_position(p.step);
    let doing = match p.evaluating {
        Some((done, total)) => format!("evaluating {done}/{total}"),
        None => format!("{:.1} updates/s", p.updates_per_s),
    };
    let eval = p.last_eval.map_or(String::new(), |(step, ret, success)| {
        format!(" | eval@{step}: {ret:.3}, {:.0}% success", 100.0 * success)
    });
    bar.set_message(format!("{doing}{eval}"));
}

/// Runs every runnable cell of `grid` (collecting the expert datasets it
/// needs first), with a progress display; writes `ROOT/sweep.json` and
/// `ROOT/spec.toml`.
pub fn execute(grid: &Grid, exec: &Execution) -> Result<SweepOutcome> {
    let mut bars = SweepBars::new(grid, exec.quiet);
    // On an error the bars are left as they stand, with the error below them.
    let outcome = exec::execute(grid, &exec.schedule(), |event| bars.show(event))?;
    bars.finish();
    Ok(outcome)
}

/// The progress display of [`execute`]: one bar per dataset being made, then
/// one for the runs and one per worker.
struct SweepBars<'a> {
    grid: &'a Grid,
    multi: MultiProgress,
    dataset: Option<ProgressBar>,
    runs: Option<RunBars>,
}

/// The bars of the runs, made when they start (below the datasets').
struct RunBars {
    overall: ProgressBar,
    workers: Vec<ProgressBar>,
    total: usize,
}

impl<'a> SweepBars<'a> {
    fn new(grid: &'a Grid, quiet: bool) -> Self {
        Self {
            grid,
            multi: MultiProgress::with_draw_target(if quiet {
                ProgressDrawTarget::hidden()
            } else {
                ProgressDrawTarget::stderr()
            }),
            dataset: None,
            runs: None,
        }
    }

    fn show(&mut self, event: SweepEvent<'_>) {
        let grid = self.grid;
        match event {
            SweepEvent::DatasetStarted(d) => {
                let bar = self.multi.add(ProgressBar::new(0));
                if let Ok(style) = ProgressStyle::with_template("{msg} {bar:20} {pos}/{len}") {
                    bar.set_style(style);
                }
                bar.set_message(format!("dataset {}", d.path.display()));
                self.dataset = Some(bar);
            }
            SweepEvent::DatasetProgress { done, total } => {
                if let Some(bar) = &self.dataset {
                    bar.set_length(total as u64);
                    bar.set_position(done as u64);
                }
            }
            SweepEvent::DatasetDone { needed, collected } => {
                if let Some(bar) = self.dataset.take() {
                    bar.finish_and_clear();
                }
                if collected {
                    self.multi
                        .suspend(|| eprintln!("collected {}", needed.path.display()));
                }
            }
            SweepEvent::RunsStarting {
                runs,
                skipped,
                workers,
                threads,
            } => {
                self.multi.suspend(|| {
                    eprintln!(
                        "sweep {}: {} of {} runs to do ({} done already) on {workers} worker{} × \
                         {threads} thread{} → {}",
                        grid.name,
                        runs,
                        grid.cells.len(),
                        skipped,
                        plural(workers),
                        plural(threads),
                        grid.root.display()
                    )
                });
                let overall = self.multi.add(ProgressBar::new(runs as u64));
                if let Ok(style) = ProgressStyle::with_template(
                    "runs {bar:20} {pos}/{len} [{elapsed_precise}] {msg}",
                ) {
                    overall.set_style(style);
                }
                let workers = (0..workers)
                    .map(|_| self.multi.add(cell_bar(ProgressBar::new(1))))
                    .collect();
                self.runs = Some(RunBars {
                    overall,
                    workers,
                    total: runs,
                });
            }
            SweepEvent::Pool(event) => {
                let Some(runs) = &self.runs else { return };
                match event {
                    PoolEvent::Started { worker, index } => {
                        let bar = &runs.workers[*worker];
                        bar.reset();
                        bar.set_prefix(grid.cells[*index].name());
                        bar.set_length(grid.cells[*index].updates);
                        bar.set_message("starting");
                    }
                    PoolEvent::Progress {
                        worker,
                        index,
                        progress,
                    } => {
                        show_progress(&runs.workers[*worker], &grid.cells[*index].name(), progress)
                    }
                    PoolEvent::Finished {
                        worker,
                        index,
                        result,
                    } => {
                        runs.workers[*worker].set_message("idle");
                        runs.overall.inc(1);
                        let line = match result {
                            Ok(s) => summary_line(s),
                            Err(e) => format!("FAILED: {e}"),
                        };
                        self.multi.suspend(|| {
                            eprintln!(
                                "[{}/{}] {}: {line}",
                                runs.overall.position(),
                                runs.total,
                                grid.cells[*index].name()
                            )
                        });
                    }
                }
            }
        }
    }

    /// Clears the run bars once the pool is done.
    fn finish(&self) {
        if let Some(runs) = &self.runs {
            for bar in &runs.workers {
                bar.finish_and_clear();
            }
            runs.overall.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests;
