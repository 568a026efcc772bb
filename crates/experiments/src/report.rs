//! What the paper's tables and learning curves are made of, read from run
//! directories; the renderers (Markdown, LaTeX, CSV, plots) are the binary's.
//!
//! Rows are task × dataset, columns the algorithm variants (Equi CQL, Equi
//! IQL, Non-Equi CQL, Non-Equi IQL, ablations…), as in the paper's tables.
//! Each entry is the mean ± std over seeds of a run's best evaluation
//! discounted return (`summary.json`'s `best_eval`) and of its final one.
//! The std is the population one (divided by n, numpy's default `np.std`):
//! the paper does not say which it used, and with 3 seeds the sample std
//! would be √(3/2) ≈ 1.22× larger. The best mean of a row ([`best_in_row`])
//! is compared at the printed precision (4 decimals), so ties are all best,
//! as in the paper, but a row whose best mean is 0 has none.
//!
//! A sweep root is laid out by its `sweep.json` (row and column order and
//! labels); any other folder is searched for run directories, grouped by the
//! task and the variant their configuration implies ([`infer_variant`]) and
//! by their dataset folder's name.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use equirl_agents::RunStatus;
use equirl_agents::config::TaskKind;
use equirl_agents::error::AgentError;
use equirl_agents::metrics::read_eval_curve;
use equirl_agents::run::{RunError, RunOrigin, RunSummary, SUMMARY_FILE};

use crate::analysis::mean_std;
use crate::sweep::{
    DATASET_COLUMN, DATASETS_DIR, DEMOS_COLUMN, LOGS_DIR, Label, Manifest, infer_variant,
};

/// The folder of learning-curve figures a report writes beside its tables;
/// never searched for runs.
pub const CURVES_DIR: &str = "curves";

/// Errors of reading a folder of runs.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The folder to report on is not one.
    #[error("{} is not a folder of runs", dir.display())]
    NotAFolder {
        /// The path given.
        dir: PathBuf,
    },
    /// A folder could not be listed.
    #[error("listing {}", dir.display())]
    List {
        /// The folder.
        dir: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A folder without a manifest holds no run directory.
    #[error("no run directories (with {SUMMARY_FILE}) under {}", dir.display())]
    NoRuns {
        /// The folder.
        dir: PathBuf,
    },
    /// A run's configuration does not read.
    #[error("reading the configuration of {}", run_dir.display())]
    Config {
        /// The run directory.
        run_dir: PathBuf,
        /// Why (boxed: a training error is large).
        #[source]
        source: Box<RunError>,
    },
    /// A run's or the sweep's files do not read.
    #[error(transparent)]
    Agent(#[from] AgentError),
}

/// One run directory as the report sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRecord {
    /// Task.
    pub task: TaskKind,
    /// Dataset row name.
    pub dataset: String,
    /// Variant column name.
    pub variant: String,
    /// Training seed.
    pub seed: u64,
    /// The run directory.
    pub run_dir: PathBuf,
    /// Its summary (absent: not started).
    pub summary: Option<RunSummary>,
    /// (update, mean discounted return) of every evaluation, from `metrics.csv`.
    pub curve: Vec<(u64, f64)>,
}

/// Row and column order and labels of the tables.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// Caption (the sweep's title or name).
    pub title: String,
    /// Preset the runs used (as the sweep names it; empty when unknown).
    pub preset: String,
    /// Header of the dataset column (`Num. Demos`, `Dataset`).
    pub dataset_column: String,
    /// Tasks, in row order.
    pub tasks: Vec<TaskKind>,
    /// Dataset rows within a task.
    pub datasets: Vec<Label>,
    /// Variant columns.
    pub variants: Vec<Label>,
    /// Seeds each entry should have.
    pub seeds: usize,
}

/// Mean ± std over n values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stat {
    /// Mean.
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
    /// Number of values.
    pub n: usize,
}

impl Stat {
    /// The statistics of `values`, none when empty.
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let (mean, std) = mean_std(values);
        Some(Self {
            mean,
            std,
            n: values.len(),
        })
    }
}

/// One table entry: a task × dataset × variant over its seeds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Entry {
    /// Run directories found.
    pub runs: usize,
    /// Of which complete.
    pub complete: usize,
    /// Best evaluation return (every run with an evaluation).
    pub best: Option<Stat>,
    /// Final evaluation return (complete runs).
    pub last: Option<Stat>,
    /// Success rate at the best evaluation.
    pub best_success: Option<Stat>,
    /// Success rate at the final evaluation.
    pub last_success: Option<Stat>,
}

/// A row: one task × dataset, one entry per variant.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Task.
    pub task: TaskKind,
    /// Dataset row.
    pub dataset: Label,
    /// One entry per layout variant.
    pub entries: Vec<Entry>,
}

/// Which evaluation a table shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// The best evaluation of each run.
    Best,
    /// The evaluation after the last update.
    Final,
}

impl Metric {
    /// The entry's statistics of this metric.
    pub fn of(self, e: &Entry) -> Option<Stat> {
        match self {
            Metric::Best => e.best,
            Metric::Final => e.last,
        }
    }
}

/// The report of a folder of runs: layout, runs, rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// Order and labels.
    pub layout: Layout,
    /// Every run found (or expected, for a sweep).
    pub runs: Vec<RunRecord>,
    /// Table rows.
    pub rows: Vec<Row>,
}

/// One variant's learning curve in a row: mean ± std over the seeds
/// evaluated at each update.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// The variant column.
    pub variant: Label,
    /// Seeds with at least one evaluation.
    pub seeds: usize,
    /// Updates with an evaluation, increasing.
    pub steps: Vec<u64>,
    /// Mean return at each.
    pub mean: Vec<f64>,
    /// Its population std.
    pub std: Vec<f64>,
}

/// How far a report's runs got and what they cost.
#[derive(Debug, Clone, PartialEq)]
pub struct Tally {
    /// Runs found (or expected, for a sweep).
    pub runs: usize,
    /// Of which started (with a summary).
    pub started: usize,
    /// Of which complete.
    pub complete: usize,
    /// The distinct updates per run of the started ones, increasing.
    pub updates: Vec<u64>,
    /// Their wall seconds, summed.
    pub wall_s: f64,
    /// The longest of them.
    pub longest_s: f64,
    /// The started runs not complete, by what they are now (`stale`: the
    /// process died), in word order.
    pub unfinished: BTreeMap<&'static str, usize>,
}

impl Report {
    /// The learning curves of a row, one per variant with evaluations, in
    /// column order; a running seed counts with the evaluations it has.
    pub fn curves(&self, row: &Row) -> Vec<Curve> {
        let mut out = Vec::new();
        for v in &self.layout.variants {
            let mut by_step: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
            let mut seeds = 0;
            for r in self.runs.iter().filter(|r| {
                r.task == row.task && r.dataset == row.dataset.name && r.variant == v.name
            }) {
                if !r.curve.is_empty() {
                    seeds += 1;
                }
                for &(step, ret) in &r.curve {
                    by_step.entry(step).or_default().push(ret);
                }
            }
            if by_step.is_empty() {
                continue;
            }
            let mut curve = Curve {
                variant: v.clone(),
                seeds,
                steps: Vec::new(),
                mean: Vec::new(),
                std: Vec::new(),
            };
            for (step, values) in by_step {
                let (m, sd) = mean_std(&values);
                curve.steps.push(step);
                curve.mean.push(m);
                curve.std.push(sd);
            }
            out.push(curve);
        }
        out
    }

    /// Counts the runs by how far they got and sums their time.
    pub fn tally(&self) -> Tally {
        let summaries: Vec<&RunSummary> = self
            .runs
            .iter()
            .filter_map(|r| r.summary.as_ref())
            .collect();
        let mut updates: Vec<u64> = summaries.iter().map(|s| s.updates).collect();
        updates.sort_unstable();
        updates.dedup();
        let mut unfinished = BTreeMap::new();
        for r in &self.runs {
            if let Some(s) = r
                .summary
                .as_ref()
                .filter(|s| s.status != RunStatus::Complete)
            {
                *unfinished.entry(s.status.observed(&r.run_dir)).or_default() += 1;
            }
        }
        Tally {
            runs: self.runs.len(),
            started: summaries.len(),
            complete: summaries
                .iter()
                .filter(|s| s.status == RunStatus::Complete)
                .count(),
            updates,
            wall_s: summaries.iter().map(|s| s.wall_s).sum(),
            longest_s: summaries.iter().map(|s| s.wall_s).fold(0.0, f64::max),
            unfinished,
        }
    }
}

/// Whether `dir` is a run directory (has a summary).
fn is_run_dir(dir: &Path) -> bool {
    dir.join(SUMMARY_FILE).is_file()
}

/// Every run directory under `dir` (depth first, sorted), not descending
/// into run directories, the sweep's datasets and logs, or curves.
fn find_run_dirs(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), ReportError> {
    if is_run_dir(dir) {
        out.push(dir.to_path_buf());
        return Ok(());
    }
    let list_err = |e| ReportError::List {
        dir: dir.to_path_buf(),
        source: e,
    };
    let mut subdirs = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(list_err)? {
        let entry = entry.map_err(list_err)?;
        let path = entry.path();
        let name = entry.file_name();
        let skipped = name
            .to_str()
            .is_some_and(|n| [DATASETS_DIR, LOGS_DIR, CURVES_DIR].contains(&n));
        if path.is_dir() && !skipped {
            subdirs.push(path);
        }
    }
    subdirs.sort();
    for sub in subdirs {
        find_run_dirs(&sub, out)?;
    }
    Ok(())
}

/// The demo count of an expert episode dataset's folder name: `expert-5`
/// (whole episodes) and `expert-authors-5` (the authors' protocol) → 5.
fn demo_count(name: &str) -> Option<usize> {
    let n = name.strip_prefix("expert-")?;
    n.strip_prefix("authors-").unwrap_or(n).parse().ok()
}

/// Row labels for dataset folder names (see [`dataset_label`]); an authors'
/// set whose count another row also shows is marked ` (authors')`.
fn dataset_labels(names: &[String]) -> Vec<String> {
    let labels: Vec<String> = names.iter().map(|n| dataset_label(n)).collect();
    names
        .iter()
        .zip(&labels)
        .map(|(name, label)| {
            let shared = labels.iter().filter(|l| *l == label).count() > 1;
            if shared && name.starts_with("expert-authors-") {
                format!("{label} (authors')")
            } else {
                label.clone()
            }
        })
        .collect()
}

/// A row label for a dataset folder name: `expert-5` and `expert-authors-5`
/// → `5`, `expert-1000t` → `1000 transitions`, anything else as it is.
fn dataset_label(name: &str) -> String {
    if let Some(n) = demo_count(name) {
        return n.to_string();
    }
    match name.strip_prefix("expert-") {
        Some(n) if n.parse::<usize>().is_ok() => n.to_string(),
        Some(n)
            if n.strip_suffix('t')
                .is_some_and(|m| m.parse::<usize>().is_ok()) =>
        {
            format!("{} transitions", &n[..n.len() - 1])
        }
        _ => name.to_string(),
    }
}

/// Sort key that puts `expert-5` before `expert-10`.
fn natural_key(name: &str) -> (String, u64, String) {
    let digits_at = name
        .find(|c: char| c.is_ascii_digit())
        .unwrap_or(name.len());
    let digits: String = name[digits_at..]
        .chars()
        .take_while(char::is_ascii_digit)
        .collect();
    (
        name[..digits_at].to_string(),
        digits.parse().unwrap_or(0),
        name.to_string(),
    )
}

/// The paper's column order first, then the rest by name.
fn variant_rank(name: &str) -> (usize, String) {
    const ORDER: [&str; 4] = ["equi_cql", "equi_iql", "cql", "iql"];
    let rank = ORDER.iter().position(|o| *o == name).unwrap_or(ORDER.len());
    (rank, name.to_string())
}

fn task_rank(t: TaskKind) -> usize {
    match t {
        TaskKind::DrawerOpening => 0,
        TaskKind::BlockInBowl => 1,
        TaskKind::BlockStacking => 2,
    }
}

/// Reads a sweep root (laid out by its manifest) or any folder of run directories.
pub fn collect(dir: &Path) -> Result<Report, ReportError> {
    if !dir.is_dir() {
        return Err(ReportError::NotAFolder {
            dir: dir.to_path_buf(),
        });
    }
    let (layout, runs) = match Manifest::read(dir)? {
        Some(m) => from_manifest(dir, m)?,
        None => discover(dir)?,
    };
    let rows = rows(&layout, &runs);
    Ok(Report { layout, runs, rows })
}

fn from_manifest(root: &Path, m: Manifest) -> Result<(Layout, Vec<RunRecord>), ReportError> {
    let mut runs = Vec::new();
    for cell in &m.cells {
        let run_dir = root.join(&cell.run_dir);
        let summary = if is_run_dir(&run_dir) {
            Some(RunSummary::read(&run_dir)?)
        } else {
            None
        };
        runs.push(RunRecord {
            task: cell.task,
            dataset: cell.dataset.clone(),
            variant: cell.variant.clone(),
            seed: cell.seed,
            curve: read_eval_curve(&run_dir)?,
            run_dir,
            summary,
        });
    }
    let layout = Layout {
        title: m.title.clone().unwrap_or_else(|| m.name.clone()),
        preset: m.preset.clone(),
        dataset_column: m.dataset_column.clone(),
        tasks: m.tasks.clone(),
        datasets: m.datasets.clone(),
        variants: m.variants.clone(),
        seeds: m.seeds.len(),
    };
    Ok((layout, runs))
}

fn discover(dir: &Path) -> Result<(Layout, Vec<RunRecord>), ReportError> {
    let mut dirs = Vec::new();
    find_run_dirs(dir, &mut dirs)?;
    if dirs.is_empty() {
        return Err(ReportError::NoRuns {
            dir: dir.to_path_buf(),
        });
    }
    let mut runs = Vec::new();
    let mut variants: BTreeMap<String, String> = BTreeMap::new();
    let mut presets = Vec::new();
    for run_dir in dirs {
        let config =
            equirl_agents::run::read_run_config(&run_dir).map_err(|e| ReportError::Config {
                run_dir: run_dir.clone(),
                source: Box::new(e),
            })?;
        let origin = RunOrigin::read(&run_dir)?;
        let dataset = origin
            .dataset
            .file_name()
            .map_or_else(|| "dataset".into(), |n| n.to_string_lossy().into_owned());
        let (variant, label) = infer_variant(&config);
        variants.insert(variant.clone(), label);
        if !presets.contains(&origin.source) {
            presets.push(origin.source.clone());
        }
        runs.push(RunRecord {
            task: config.env.task,
            dataset,
            variant,
            seed: config.seed,
            summary: Some(RunSummary::read(&run_dir)?),
            curve: read_eval_curve(&run_dir)?,
            run_dir,
        });
    }
    let mut tasks: Vec<TaskKind> = Vec::new();
    let mut datasets: Vec<String> = Vec::new();
    for r in &runs {
        if !tasks.contains(&r.task) {
            tasks.push(r.task);
        }
        if !datasets.contains(&r.dataset) {
            datasets.push(r.dataset.clone());
        }
    }
    tasks.sort_by_key(|t| task_rank(*t));
    datasets.sort_by_key(|d| natural_key(d));
    let mut variant_names: Vec<String> = variants.keys().cloned().collect();
    variant_names.sort_by_key(|v| variant_rank(v));
    let mut seeds: BTreeMap<(usize, &str, &str), usize> = BTreeMap::new();
    for r in &runs {
        *seeds
            .entry((task_rank(r.task), r.dataset.as_str(), r.variant.as_str()))
            .or_default() += 1;
    }
    let all_demos = datasets.iter().all(|d| demo_count(d).is_some());
    let labels = dataset_labels(&datasets);
    let layout = Layout {
        title: format!("Runs under {}", dir.display()),
        preset: presets.join(", "),
        dataset_column: if all_demos {
            DEMOS_COLUMN
        } else {
            DATASET_COLUMN
        }
        .into(),
        tasks,
        datasets: datasets
            .iter()
            .zip(labels)
            .map(|(d, label)| Label {
                name: d.clone(),
                label,
            })
            .collect(),
        variants: variant_names
            .iter()
            .map(|v| Label {
                name: v.clone(),
                label: variants[v].clone(),
            })
            .collect(),
        seeds: seeds.values().copied().max().unwrap_or(0),
    };
    Ok((layout, runs))
}

/// Groups runs into table rows (every task × dataset of the layout that has
/// at least one run directory).
pub fn rows(layout: &Layout, runs: &[RunRecord]) -> Vec<Row> {
    let mut out = Vec::new();
    for &task in &layout.tasks {
        for dataset in &layout.datasets {
            let entries: Vec<Entry> = layout
                .variants
                .iter()
                .map(|v| {
                    let group: Vec<&RunRecord> = runs
                        .iter()
                        .filter(|r| {
                            r.task == task && r.dataset == dataset.name && r.variant == v.name
                        })
                        .collect();
                    entry(&group)
                })
                .collect();
            if entries.iter().any(|e| e.runs > 0)
                || runs
                    .iter()
                    .any(|r| r.task == task && r.dataset == dataset.name)
            {
                out.push(Row {
                    task,
                    dataset: dataset.clone(),
                    entries,
                });
            }
        }
    }
    out
}

fn entry(group: &[&RunRecord]) -> Entry {
    let summaries: Vec<&RunSummary> = group.iter().filter_map(|r| r.summary.as_ref()).collect();
    let best: Vec<_> = summaries.iter().filter_map(|s| s.best_eval).collect();
    let last: Vec<_> = summaries
        .iter()
        .filter(|s| s.status == RunStatus::Complete)
        .filter_map(|s| s.final_eval)
        .collect();
    Entry {
        runs: summaries.len(),
        complete: summaries
            .iter()
            .filter(|s| s.status == RunStatus::Complete)
            .count(),
        best: Stat::of(&best.iter().map(|e| e.mean_return).collect::<Vec<_>>()),
        last: Stat::of(&last.iter().map(|e| e.mean_return).collect::<Vec<_>>()),
        best_success: Stat::of(&best.iter().map(|e| e.success_rate).collect::<Vec<_>>()),
        last_success: Stat::of(&last.iter().map(|e| e.success_rate).collect::<Vec<_>>()),
    }
}

/// Which entries of a row are its best (highest mean at 4 decimals). A row
/// whose best is 0 (nothing learnt anywhere) has none.
pub fn best_in_row(row: &Row, metric: Metric) -> Vec<bool> {
    let key = |s: Stat| (s.mean * 1e4).round() as i64;
    let top = row
        .entries
        .iter()
        .filter_map(|e| metric.of(e).map(key))
        .max()
        .filter(|&k| k > 0);
    row.entries
        .iter()
        .map(|e| metric.of(e).map(key).is_some_and(|k| Some(k) == top))
        .collect()
}

#[cfg(test)]
mod tests;
