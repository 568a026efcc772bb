//! `equirl report`: the paper's tables and learning curves from run directories.
//!
//! Rows are task × dataset, columns the algorithm variants (Equi CQL, Equi
//! IQL, Non-Equi CQL, Non-Equi IQL, ablations…), as in the paper's tables.
//! Each entry is the mean ± std over seeds of a run's best evaluation
//! discounted return (`summary.json`'s `best_eval`) and, in a second table,
//! of its final one. The std is the population one (divided by n, numpy's
//! default `np.std`): the paper does not say which it used, and with 3 seeds
//! the sample std would be √(3/2) ≈ 1.22× larger. The best mean of a row is
//! bold; ties at the printed precision (4 decimals) are all bold, as in the
//! paper, but a row whose best mean is 0 has no bold entry. An entry with fewer seeds than the grid expects says so (`k/N`).
//!
//! A sweep root is laid out by its `sweep.json` (row and column order and
//! labels); any other folder is searched for run directories, grouped by the
//! task and the variant their configuration implies
//! (`equirl_experiments::sweep::infer_variant`) and by their dataset folder's name.

pub mod plot;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use equirl_agents::RunStatus;
use equirl_agents::config::TaskKind;
use equirl_agents::io::write_atomic;
use equirl_agents::metrics::read_eval_curve;
use equirl_agents::run::{RunOrigin, RunSummary, SUMMARY_FILE};
use equirl_experiments::analysis::mean_std;
use equirl_experiments::sweep::{Label, Manifest, infer_variant, task_label, task_str};

use plot::{Band, Figure};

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
    fn of(self, e: &Entry) -> Option<Stat> {
        match self {
            Metric::Best => e.best,
            Metric::Final => e.last,
        }
    }

    fn caption(self) -> &'static str {
        match self {
            Metric::Best => "Best evaluation discounted return",
            Metric::Final => "Final evaluation discounted return",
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

/// Whether `dir` is a run directory (has a summary).
fn is_run_dir(dir: &Path) -> bool {
    dir.join(SUMMARY_FILE).is_file()
}

/// Every run directory under `dir` (depth first, sorted), not descending
/// into run directories or the sweep's `datasets`/`logs` folders.
fn find_run_dirs(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    if is_run_dir(dir) {
        out.push(dir.to_path_buf());
        return Ok(());
    }
    let mut subdirs = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let entry = entry.with_context(|| format!("listing {}", dir.display()))?;
        let path = entry.path();
        let name = entry.file_name();
        if path.is_dir() && !matches!(name.to_str(), Some("datasets" | "logs" | "curves")) {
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
pub fn collect(dir: &Path) -> Result<Report> {
    if !dir.is_dir() {
        bail!("{} is not a folder of runs", dir.display());
    }
    let (layout, runs) = match Manifest::read(dir)? {
        Some(m) => from_manifest(dir, m)?,
        None => discover(dir)?,
    };
    let rows = rows(&layout, &runs);
    Ok(Report { layout, runs, rows })
}

fn from_manifest(root: &Path, m: Manifest) -> Result<(Layout, Vec<RunRecord>)> {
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

fn discover(dir: &Path) -> Result<(Layout, Vec<RunRecord>)> {
    let mut dirs = Vec::new();
    find_run_dirs(dir, &mut dirs)?;
    if dirs.is_empty() {
        bail!(
            "no run directories (with {SUMMARY_FILE}) under {}",
            dir.display()
        );
    }
    let mut runs = Vec::new();
    let mut variants: BTreeMap<String, String> = BTreeMap::new();
    let mut presets = Vec::new();
    for run_dir in dirs {
        let config = equirl_agents::run::read_run_config(&run_dir)
            .with_context(|| format!("reading the configuration of {}", run_dir.display()))?;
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
        dataset_column: if all_demos { "Num. Demos" } else { "Dataset" }.into(),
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

/// `mean ± std` with 4 decimals, and ` (k/N)` when seeds are missing.
fn figure(stat: Option<Stat>, expected: usize, pm: &str) -> String {
    match stat {
        None => "–".into(),
        Some(s) => {
            let mut t = format!("{:.4}{pm}{:.4}", s.mean, s.std);
            if s.n < expected {
                t.push_str(&format!(" ({}/{expected})", s.n));
            }
            t
        }
    }
}

impl Report {
    fn note(&self) -> String {
        let preset = if self.layout.preset.is_empty() {
            String::new()
        } else {
            format!("preset `{}`, ", self.layout.preset)
        };
        format!(
            "{preset}mean ± std (population) over {} seed{} per entry; bold: best in the row; \
             (k/N): only k of N seeds have this figure",
            self.layout.seeds,
            if self.layout.seeds == 1 { "" } else { "s" }
        )
    }

    /// A Markdown table of one metric.
    pub fn markdown_table(&self, metric: Metric) -> String {
        let mut s = String::new();
        let _ = write!(s, "| Task | {} |", self.layout.dataset_column);
        for v in &self.layout.variants {
            let _ = write!(s, " {} |", v.label);
        }
        s.push_str("\n| --- | --- |");
        for _ in &self.layout.variants {
            s.push_str(" --- |");
        }
        s.push('\n');
        let mut previous = None;
        for row in &self.rows {
            let task = if previous == Some(row.task) {
                ""
            } else {
                task_label(row.task)
            };
            previous = Some(row.task);
            let _ = write!(s, "| {task} | {} |", row.dataset.label);
            for (e, best) in row.entries.iter().zip(best_in_row(row, metric)) {
                let f = figure(metric.of(e), self.layout.seeds, " ± ");
                if best {
                    let _ = write!(s, " **{f}** |");
                } else {
                    let _ = write!(s, " {f} |");
                }
            }
            s.push('\n');
        }
        s
    }

    /// What the runs amount to: how many are complete, their updates and
    /// their summed and longest wall time (the cost of the table).
    pub fn runs_line(&self) -> String {
        let summaries: Vec<&RunSummary> = self
            .runs
            .iter()
            .filter_map(|r| r.summary.as_ref())
            .collect();
        let complete = summaries
            .iter()
            .filter(|s| s.status == RunStatus::Complete)
            .count();
        let mut updates: Vec<u64> = summaries.iter().map(|s| s.updates).collect();
        updates.sort_unstable();
        updates.dedup();
        let updates: Vec<String> = updates.iter().map(u64::to_string).collect();
        let wall: f64 = summaries.iter().map(|s| s.wall_s).sum();
        let longest = summaries.iter().map(|s| s.wall_s).fold(0.0, f64::max);
        // The unfinished ones by what they are now (`stale`: the process died).
        let mut unfinished: BTreeMap<&str, usize> = BTreeMap::new();
        for r in &self.runs {
            if let Some(s) = r
                .summary
                .as_ref()
                .filter(|s| s.status != RunStatus::Complete)
            {
                *unfinished.entry(s.status.observed(&r.run_dir)).or_default() += 1;
            }
        }
        let unfinished: Vec<String> = unfinished
            .iter()
            .map(|(word, n)| format!("{n} {word}"))
            .collect();
        let started = if unfinished.is_empty() {
            format!("{} started", summaries.len())
        } else {
            format!("{} started: {}", summaries.len(), unfinished.join(", "))
        };
        format!(
            "{complete} of {} runs complete ({started}); updates per run: {}; run wall time \
             {:.2} h summed, {:.0} s the longest",
            self.runs.len(),
            if updates.is_empty() {
                "-".to_string()
            } else {
                updates.join(", ")
            },
            wall / 3600.0,
            longest
        )
    }

    /// The Markdown report: both tables and the list of curve files.
    pub fn markdown(&self, curves: &[CurveFiles]) -> String {
        let mut s = format!(
            "# {}\n\n{}.\n\n{}.\n",
            self.layout.title,
            self.note(),
            self.runs_line()
        );
        for metric in [Metric::Best, Metric::Final] {
            let _ = write!(
                s,
                "\n## {}\n\n{}",
                metric.caption(),
                self.markdown_table(metric)
            );
        }
        if !curves.is_empty() {
            s.push_str(
                "\n## Learning curves (evaluation return vs updates, mean ± std over seeds)\n\n",
            );
            for c in curves {
                let _ = writeln!(
                    s,
                    "- {}, {}: [{}]({}) ([svg]({}))",
                    task_label(c.task),
                    c.dataset_label,
                    c.png_name,
                    c.png_name,
                    c.svg_name
                );
            }
        }
        s
    }

    /// A LaTeX table (booktabs + multirow, the paper's layout) of one metric.
    pub fn latex_table(&self, metric: Metric) -> String {
        let esc = |t: &str| {
            t.replace('\\', "\\textbackslash{}")
                .replace('&', "\\&")
                .replace('%', "\\%")
                .replace('_', "\\_")
                .replace('#', "\\#")
                .replace('×', "$\\times$")
        };
        let n = self.layout.variants.len();
        let mut s = String::new();
        s.push_str("\\begin{table}[t]\n    \\centering\n    \\small\n    \\centerline{\n");
        let _ = writeln!(s, "    \\begin{{tabular}}{{ll|{}}}", "c".repeat(n));
        s.push_str("        \\toprule\n");
        let _ = write!(
            s,
            "        \\textbf{{Task}} & \\textbf{{{}}}",
            esc(&self.layout.dataset_column)
        );
        for v in &self.layout.variants {
            let _ = write!(s, " & \\textbf{{{}}}", esc(&v.label));
        }
        s.push_str(" \\\\\n");
        let mut previous = None;
        for row in &self.rows {
            let task_rows = self.rows.iter().filter(|r| r.task == row.task).count();
            let task = if previous == Some(row.task) {
                String::new()
            } else {
                s.push_str("        \\midrule\n");
                format!("\\multirow{{{task_rows}}}{{*}}{{{}}}", task_label(row.task))
            };
            previous = Some(row.task);
            let _ = write!(s, "        {task} & {}", esc(&row.dataset.label));
            for (e, best) in row.entries.iter().zip(best_in_row(row, metric)) {
                let f = match metric.of(e) {
                    None => "--".to_string(),
                    Some(st) => {
                        let mut f = format!("{:.4}\\scriptsize{{$\\pm${:.4}}}", st.mean, st.std);
                        if st.n < self.layout.seeds {
                            f.push_str(&format!(
                                "\\scriptsize{{ ({}/{})}}",
                                st.n, self.layout.seeds
                            ));
                        }
                        f
                    }
                };
                if best {
                    let _ = write!(s, " & \\textbf{{{f}}}");
                } else {
                    let _ = write!(s, " & {f}");
                }
            }
            s.push_str(" \\\\\n");
        }
        s.push_str("        \\bottomrule\n    \\end{tabular}\n    }\n");
        let _ = writeln!(
            s,
            "    \\caption{{{} -- {} ({})}}",
            metric.caption(),
            esc(&self.layout.title),
            esc(&self.note()).replace('±', "$\\pm$").replace('`', "")
        );
        s.push_str("\\end{table}\n");
        s
    }

    /// The LaTeX report: both tables (needs `booktabs` and `multirow`).
    pub fn latex(&self) -> String {
        format!(
            "% equirl report; needs \\usepackage{{booktabs,multirow}}\n{}\n{}",
            self.latex_table(Metric::Best),
            self.latex_table(Metric::Final)
        )
    }

    /// One CSV line per task × dataset × variant.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "task,task_label,dataset,dataset_label,variant,variant_label,seeds_expected,runs,\
             complete,best_mean,best_std,best_n,final_mean,final_std,final_n,\
             best_success_mean,final_success_mean\n",
        );
        let num = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v}"));
        for row in &self.rows {
            for (v, e) in self.layout.variants.iter().zip(&row.entries) {
                let fields = [
                    task_str(row.task).to_string(),
                    task_label(row.task).to_string(),
                    row.dataset.name.clone(),
                    row.dataset.label.clone(),
                    v.name.clone(),
                    v.label.clone(),
                    self.layout.seeds.to_string(),
                    e.runs.to_string(),
                    e.complete.to_string(),
                    num(e.best.map(|s| s.mean)),
                    num(e.best.map(|s| s.std)),
                    e.best.map_or(0, |s| s.n).to_string(),
                    num(e.last.map(|s| s.mean)),
                    num(e.last.map(|s| s.std)),
                    e.last.map_or(0, |s| s.n).to_string(),
                    num(e.best_success.map(|s| s.mean)),
                    num(e.last_success.map(|s| s.mean)),
                ];
                let line: Vec<String> = fields.iter().map(|f| csv_field(f)).collect();
                s.push_str(&line.join(","));
                s.push('\n');
            }
        }
        s
    }

    /// Learning-curve figures, one per table row: evaluation return vs
    /// updates, one line per variant (mean ± std over the seeds evaluated at
    /// each update).
    pub fn curve_figures(&self) -> Vec<(TaskKind, Label, Figure)> {
        let mut out = Vec::new();
        for row in &self.rows {
            let mut bands = Vec::new();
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
                let mut band = Band {
                    label: format!(
                        "{} ({seeds} seed{})",
                        v.label,
                        if seeds == 1 { "" } else { "s" }
                    ),
                    x: Vec::new(),
                    mean: Vec::new(),
                    std: Vec::new(),
                };
                for (step, values) in by_step {
                    let (m, sd) = mean_std(&values);
                    band.x.push(step as f64);
                    band.mean.push(m);
                    band.std.push(sd);
                }
                bands.push(band);
            }
            if bands.is_empty() {
                continue;
            }
            out.push((
                row.task,
                row.dataset.clone(),
                Figure {
                    title: format!("{}, {} {}", task_label(row.task), row.dataset.label, {
                        if self.layout.dataset_column == "Num. Demos" {
                            "demos"
                        } else {
                            ""
                        }
                    })
                    .trim_end()
                    .to_string(),
                    x_label: "gradient updates".into(),
                    y_label: "evaluation discounted return".into(),
                    bands,
                    y_include: vec![0.0, 1.0],
                },
            ));
        }
        out
    }
}

/// Quotes a CSV field when it holds a comma, quote or newline.
pub fn csv_field(f: &str) -> String {
    if f.contains([',', '"', '\n']) {
        format!("\"{}\"", f.replace('"', "\"\""))
    } else {
        f.to_string()
    }
}

/// The files of one learning-curve figure.
#[derive(Debug, Clone, PartialEq)]
pub struct CurveFiles {
    /// Task.
    pub task: TaskKind,
    /// Dataset label.
    pub dataset_label: String,
    /// PNG path.
    pub png: PathBuf,
    /// SVG path.
    pub svg: PathBuf,
    /// PNG path relative to the report folder.
    pub png_name: String,
    /// SVG path relative to the report folder.
    pub svg_name: String,
}

/// What [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportFiles {
    /// `report.md`.
    pub markdown: PathBuf,
    /// `report.tex`.
    pub latex: PathBuf,
    /// `report.csv`.
    pub csv: PathBuf,
    /// Learning curves, one per row.
    pub curves: Vec<CurveFiles>,
}

/// Writes `report.md`, `report.tex`, `report.csv` and `curves/<task>__<dataset>.{png,svg}`
/// into `out`, atomically.
pub fn write_report(report: &Report, out: &Path) -> Result<ReportFiles> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut curves = Vec::new();
    for (task, dataset, fig) in report.curve_figures() {
        let stem_name = format!("{}__{}", task_str(task), dataset.name);
        let (png, svg) = plot::write_figure(&fig, &out.join("curves").join(&stem_name))?;
        curves.push(CurveFiles {
            task,
            dataset_label: dataset.label.clone(),
            png,
            svg,
            png_name: format!("curves/{stem_name}.png"),
            svg_name: format!("curves/{stem_name}.svg"),
        });
    }
    let files = ReportFiles {
        markdown: out.join("report.md"),
        latex: out.join("report.tex"),
        csv: out.join("report.csv"),
        curves,
    };
    write_atomic(&files.markdown, report.markdown(&files.curves).as_bytes())?;
    write_atomic(&files.latex, report.latex().as_bytes())?;
    write_atomic(&files.csv, report.csv().as_bytes())?;
    Ok(files)
}

#[cfg(test)]
pub(crate) mod tests;
