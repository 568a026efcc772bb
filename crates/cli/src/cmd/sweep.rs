//! `equirl sweep SPEC.toml`: a grid of training runs (tasks × datasets ×
//! variants × seeds) on a local worker pool, resumable, or as a Slurm array.
//!
//! The grid, its layout and the resume rules are the library's
//! (`equirl_experiments::sweep`); this module schedules and displays.
//!
//! # How a cell runs
//!
//! The `equirl` binary runs every cell in a child process of itself
//! (`equirl sweep ROOT/spec.toml --only-index I --threads T --worker`): each
//! child owns its rayon pool, allocator and burn's process-wide autodiff
//! state, and a crash (or an out-of-memory kill) ends one run, not the sweep.
//! The child prints its progress as one JSON line per update batch
//! (`CellProgress`) on stdout and its messages to the cell's log file under
//! `ROOT/logs/`. Children read the copy of the spec the sweep writes into its
//! root, so editing the spec file during a sweep cannot renumber the cells.
//! When the running program is not the `equirl` binary (tests through
//! [`crate::run`]) or `--in-process` is given, cells train on threads of this
//! process instead, each inside its own rayon pool of T threads.
//!
//! Ctrl-C reaches the children too (same process group): each stops after a
//! checkpoint, no new cell starts, and rerunning the command resumes.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use clap::Args;
use equirl_agents::RunStatus;
use equirl_agents::io::write_atomic;
use equirl_agents::run::RunSummary;
use equirl_experiments::sweep::{
    CellProgress, CellStatus, Grid, PoolEvent, SweepSpec, cell_status, pool_size, run_cell,
    run_pool,
};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

/// The copy of the spec a sweep writes into its root (what children read).
pub const SPEC_COPY: &str = "spec.toml";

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
    Ok(Grid::new(spec, &args.spec.display().to_string())?)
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

fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The statuses of every cell.
fn statuses(grid: &Grid) -> Result<Vec<CellStatus>> {
    grid.cells
        .iter()
        .map(|c| cell_status(c).with_context(|| format!("reading the state of {}", c.name())))
        .collect()
}

/// The spec's workers/threads unless the command line overrides them.
fn pool_for(grid: &Grid, exec: &Execution, runnable: usize) -> (usize, usize) {
    pool_size(
        cores(),
        runnable,
        exec.workers.or(grid.spec.workers),
        exec.threads.or(grid.spec.threads),
    )
}

/// What an expert dataset holds and how it is collected, for `--dry-run`.
fn dataset_what(source: &equirl_experiments::sweep::DatasetSource) -> String {
    use equirl_data::collect::{AUTHORS_ENVS, Protocol};
    use equirl_experiments::sweep::DatasetSource;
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

/// For `--dry-run`: where the SACfD run of a sub-optimal dataset stands and
/// what it may still cost.
fn suboptimal_cost(
    grid: &Grid,
    needed: &equirl_experiments::sweep::NeededDataset,
) -> Option<String> {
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
        } else if matches!(
            needed.source,
            equirl_experiments::sweep::DatasetSource::Given
        ) {
            "MISSING (must be made first)"
        } else {
            "to collect"
        };
        println!(
            "dataset {}  {state}{}",
            needed.path.display(),
            dataset_what(&needed.source)
        );
        if !needed.path.exists()
            && let Some(line) = suboptimal_cost(grid, &needed)
        {
            println!("{line}");
        }
    }
    let runnable = statuses.iter().filter(|s| s.runnable()).count();
    let (k, t) = pool_for(grid, exec, runnable);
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
    grid.write_manifest()?;
    let copy = write_spec_copy(grid)?;
    let threads = exec.threads.or(grid.spec.threads).unwrap_or(1);
    let cwd = std::env::current_dir().context("reading the current directory")?;
    let exe = std::env::current_exe().context("locating the equirl binary")?;
    let logs = absolute(&cwd, &grid.root.join(equirl_experiments::sweep::LOGS_DIR));
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let mut text = String::new();
    text.push_str("#!/bin/bash\n");
    text.push_str(&format!("#SBATCH --job-name=equirl-{}\n", grid.name));
    text.push_str(&format!("#SBATCH --array=0-{}\n", grid.cells.len() - 1));
    text.push_str(&format!("#SBATCH --cpus-per-task={threads}\n"));
    text.push_str(&format!(
        "#SBATCH --output={}/slurm-%A_%a.out\n",
        logs.display()
    ));
    for opt in extra {
        let opt = opt.trim_start_matches('-');
        text.push_str(&format!("#SBATCH --{opt}\n"));
    }
    text.push_str(&format!(
        "# Written by `equirl sweep {} --slurm`: array task I trains grid cell I into the same\n\
         # layout as a local sweep ({}); finished cells are skipped, interrupted ones resume,\n\
         # so resubmitting the script continues the sweep. Expert datasets are collected by the\n\
         # first task that needs them. Set EQUIRL to use another binary.\n",
        spec.display(),
        grid.root.display()
    ));
    text.push_str("set -euo pipefail\n");
    text.push_str(&format!("cd {}\n", shell_quote(&cwd.display().to_string())));
    text.push_str(&format!(
        "EQUIRL=\"${{EQUIRL:-{}}}\"\n",
        exe.display().to_string().replace('"', "\\\"")
    ));
    text.push_str(&format!(
        "exec \"$EQUIRL\" sweep {} --only-index \"$SLURM_ARRAY_TASK_ID\" --threads {threads} --quiet\n",
        shell_quote(&copy.display().to_string())
    ));
    write_atomic(script, text.as_bytes())?;
    println!(
        "wrote {} ({} array tasks, {threads} cpu{} each); submit with: sbatch {}",
        script.display(),
        grid.cells.len(),
        plural(threads),
        script.display()
    );
    Ok(())
}

fn absolute(cwd: &Path, path: &Path) -> PathBuf {
    if path.is_absolute() {
        path.to_path_buf()
    } else {
        cwd.join(path)
    }
}

/// Single-quotes a word for bash.
fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// Writes `ROOT/spec.toml`, the spec as the grid was expanded from.
fn write_spec_copy(grid: &Grid) -> Result<PathBuf> {
    let mut spec: SweepSpec = grid.spec.clone();
    spec.name = Some(grid.name.clone());
    let text = toml::to_string_pretty(&spec).context("serialising the sweep spec")?;
    std::fs::create_dir_all(&grid.root)
        .with_context(|| format!("creating {}", grid.root.display()))?;
    let path = grid.root.join(SPEC_COPY);
    write_atomic(&path, text.as_bytes())?;
    Ok(path)
}

/// `--only-index I`: one cell in this process (its dataset made first).
fn run_one(grid: &Grid, index: usize, exec: &Execution, worker: bool) -> Result<()> {
    let cell = grid.cell(index)?;
    if !worker {
        // So `equirl report ROOT` knows the grid (rows, columns, seeds) even
        // when every cell was run this way (atomic: array tasks may race).
        grid.write_manifest()?;
    }
    let threads = exec.threads.or(grid.spec.threads).unwrap_or(1);
    let stop = equirl_experiments::stop::stop_flag();
    if let Some(needed) = grid
        .needed_datasets()
        .into_iter()
        .find(|d| d.path == cell.dataset_path)
        && grid.ensure_dataset(&needed, threads, Some(Arc::clone(&stop)), |_, _| {})?
    {
        eprintln!("collected {}", needed.path.display());
    }
    let parent_gone = Arc::clone(&stop);
    let device = Device::default();
    let bar = if worker || exec.quiet {
        ProgressBar::hidden()
    } else {
        cell_bar(ProgressBar::new(cell.updates))
    };
    let stdout = std::io::stdout();
    let mut throttle = Throttle::default();
    let mut on_progress = |p: &CellProgress| {
        if worker {
            if throttle.due(p) {
                let mut out = stdout.lock();
                let sent = serde_json::to_writer(&mut out, p)
                    .map_err(std::io::Error::from)
                    .and_then(|()| out.write_all(b"\n"))
                    .and_then(|()| out.flush());
                // The sweep that started this worker reads the other end of
                // stdout: a broken pipe means it died (e.g. kill -9), so stop
                // after a checkpoint rather than run on as an orphan.
                if sent.is_err_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe) {
                    parent_gone.store(true, std::sync::atomic::Ordering::SeqCst);
                }
            }
        } else {
            show_progress(&bar, &cell.name(), p);
        }
    };
    let summary = run_cell(grid, cell, threads, &device, Some(stop), &mut on_progress)
        .with_context(|| format!("run {}", cell.name()))?;
    bar.finish_and_clear();
    eprintln!("{}: {}", cell.name(), summary_line(&summary));
    Ok(())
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

/// Whether cells can run as child processes of the running program.
fn can_spawn_children() -> bool {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.file_stem().map(|s| s == "equirl"))
        .unwrap_or(false)
}

/// Runs every runnable cell of `grid` (collecting the expert datasets it
/// needs first), with a progress display; writes `ROOT/sweep.json` and
/// `ROOT/spec.toml`.
pub fn execute(grid: &Grid, exec: &Execution) -> Result<SweepOutcome> {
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
    let (workers, threads) = pool_for(grid, exec, runnable.len());
    let mut outcome = SweepOutcome {
        skipped,
        pool: (workers, threads),
        ..SweepOutcome::default()
    };
    let multi = MultiProgress::with_draw_target(if exec.quiet {
        ProgressDrawTarget::hidden()
    } else {
        ProgressDrawTarget::stderr()
    });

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
        let bar = multi.add(ProgressBar::new(0));
        if let Ok(style) = ProgressStyle::with_template("{msg} {bar:20} {pos}/{len}") {
            bar.set_style(style);
        }
        bar.set_message(format!("dataset {}", d.path.display()));
        let stop = equirl_experiments::stop::stop_flag();
        let collected = grid.ensure_dataset(d, cores(), Some(stop), |done, total| {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        })?;
        bar.finish_and_clear();
        if collected {
            multi.suspend(|| eprintln!("collected {}", d.path.display()));
        }
    }
    if runnable.is_empty() {
        outcome.wall_s = start.elapsed().as_secs_f64();
        return Ok(outcome);
    }
    multi.suspend(|| {
        eprintln!(
            "sweep {}: {} of {} runs to do ({} done already) on {workers} worker{} × {threads} \
             thread{} → {}",
            grid.name,
            runnable.len(),
            grid.cells.len(),
            skipped,
            plural(workers),
            plural(threads),
            grid.root.display()
        )
    });

    let overall = multi.add(ProgressBar::new(runnable.len() as u64));
    if let Ok(style) =
        ProgressStyle::with_template("runs {bar:20} {pos}/{len} [{elapsed_precise}] {msg}")
    {
        overall.set_style(style);
    }
    let bars: Vec<ProgressBar> = (0..workers)
        .map(|_| multi.add(cell_bar(ProgressBar::new(1))))
        .collect();
    let stop = equirl_experiments::stop::stop_flag();
    let children = !exec.in_process && can_spawn_children();
    let device = Device::default();
    let execute_cell = |_: usize, index: usize, report: &mut (dyn FnMut(CellProgress) + Send)| {
        let cell = &grid.cells[index];
        if children {
            run_child(grid, &spec_copy, index, threads, report)
        } else {
            run_cell(
                grid,
                cell,
                threads,
                &device,
                Some(Arc::clone(&stop)),
                &mut |p: &CellProgress| report(p.clone()),
            )
            .map_err(|e| format!("{:#}", anyhow::Error::new(e)))
        }
    };
    let on_event = |event: &PoolEvent| match event {
        PoolEvent::Started { worker, index } => {
            let bar = &bars[*worker];
            bar.reset();
            bar.set_prefix(grid.cells[*index].name());
            bar.set_length(grid.cells[*index].updates);
            bar.set_message("starting");
        }
        PoolEvent::Progress {
            worker,
            index,
            progress,
        } => show_progress(&bars[*worker], &grid.cells[*index].name(), progress),
        PoolEvent::Finished {
            worker,
            index,
            result,
        } => {
            bars[*worker].set_message("idle");
            overall.inc(1);
            let line = match result {
                Ok(s) => summary_line(s),
                Err(e) => format!("FAILED: {e}"),
            };
            multi.suspend(|| {
                eprintln!(
                    "[{}/{}] {}: {line}",
                    overall.position(),
                    runnable.len(),
                    grid.cells[*index].name()
                )
            });
        }
    };
    let results = run_pool(&runnable, workers, &stop, execute_cell, on_event);
    for bar in &bars {
        bar.finish_and_clear();
    }
    overall.finish_and_clear();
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

/// Trains one cell in a child process of this binary; its stderr goes to
/// the cell's log, its stdout carries progress lines.
fn run_child(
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
    let exe = std::env::current_exe().map_err(|e| format!("cannot locate the binary: {e}"))?;
    let mut child = Command::new(exe)
        .arg("sweep")
        .arg(spec_copy)
        .args(["--only-index", &index.to_string()])
        .args(["--threads", &threads.to_string()])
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

#[cfg(test)]
mod tests;
