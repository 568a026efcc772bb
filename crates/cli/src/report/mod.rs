//! `equirl report`'s renderers: the paper's tables as Markdown, LaTeX and
//! CSV, and the learning curves as plots, of a [`Report`] read by
//! `equirl_experiments::report` (where the runs are found, grouped and
//! averaged). A row's best entries are bold; an entry with fewer seeds than
//! the grid expects says so (`k/N`).

pub mod plot;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use equirl_agents::config::TaskKind;
use equirl_agents::io::write_atomic;
use equirl_experiments::report::{CURVES_DIR, Metric, Report, Stat, best_in_row};
use equirl_experiments::sweep::{DEMOS_COLUMN, Label, task_label, task_str};

use plot::{Band, Figure};

/// The title of a metric's table.
fn caption(metric: Metric) -> &'static str {
    match metric {
        Metric::Best => "Best evaluation discounted return",
        Metric::Final => "Final evaluation discounted return",
    }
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

/// The tables' note: preset, what an entry is, the marks.
fn note(report: &Report) -> String {
    let preset = if report.layout.preset.is_empty() {
        String::new()
    } else {
        format!("preset `{}`, ", report.layout.preset)
    };
    format!(
        "{preset}mean ± std (population) over {} seed{} per entry; bold: best in the row; \
         (k/N): only k of N seeds have this figure",
        report.layout.seeds,
        if report.layout.seeds == 1 { "" } else { "s" }
    )
}

/// A Markdown table of one metric.
pub fn markdown_table(report: &Report, metric: Metric) -> String {
    let mut s = String::new();
    let _ = write!(s, "| Task | {} |", report.layout.dataset_column);
    for v in &report.layout.variants {
        let _ = write!(s, " {} |", v.label);
    }
    s.push_str("\n| --- | --- |");
    for _ in &report.layout.variants {
        s.push_str(" --- |");
    }
    s.push('\n');
    let mut previous = None;
    for row in &report.rows {
        let task = if previous == Some(row.task) {
            ""
        } else {
            task_label(row.task)
        };
        previous = Some(row.task);
        let _ = write!(s, "| {task} | {} |", row.dataset.label);
        for (e, best) in row.entries.iter().zip(best_in_row(row, metric)) {
            let f = figure(metric.of(e), report.layout.seeds, " ± ");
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
pub fn runs_line(report: &Report) -> String {
    let t = report.tally();
    let unfinished: Vec<String> = t
        .unfinished
        .iter()
        .map(|(word, n)| format!("{n} {word}"))
        .collect();
    let started = if unfinished.is_empty() {
        format!("{} started", t.started)
    } else {
        format!("{} started: {}", t.started, unfinished.join(", "))
    };
    let updates: Vec<String> = t.updates.iter().map(u64::to_string).collect();
    format!(
        "{} of {} runs complete ({started}); updates per run: {}; run wall time \
         {:.2} h summed, {:.0} s the longest",
        t.complete,
        t.runs,
        if updates.is_empty() {
            "-".to_string()
        } else {
            updates.join(", ")
        },
        t.wall_s / 3600.0,
        t.longest_s
    )
}

/// The Markdown report: both tables and the list of curve files.
pub fn markdown(report: &Report, curves: &[CurveFiles]) -> String {
    let mut s = format!(
        "# {}\n\n{}.\n\n{}.\n",
        report.layout.title,
        note(report),
        runs_line(report)
    );
    for metric in [Metric::Best, Metric::Final] {
        let _ = write!(
            s,
            "\n## {}\n\n{}",
            caption(metric),
            markdown_table(report, metric)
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
pub fn latex_table(report: &Report, metric: Metric) -> String {
    let esc = |t: &str| {
        t.replace('\\', "\\textbackslash{}")
            .replace('&', "\\&")
            .replace('%', "\\%")
            .replace('_', "\\_")
            .replace('#', "\\#")
            .replace('×', "$\\times$")
    };
    let n = report.layout.variants.len();
    let mut s = String::new();
    s.push_str("\\begin{table}[t]\n    \\centering\n    \\small\n    \\centerline{\n");
    let _ = writeln!(s, "    \\begin{{tabular}}{{ll|{}}}", "c".repeat(n));
    s.push_str("        \\toprule\n");
    let _ = write!(
        s,
        "        \\textbf{{Task}} & \\textbf{{{}}}",
        esc(&report.layout.dataset_column)
    );
    for v in &report.layout.variants {
        let _ = write!(s, " & \\textbf{{{}}}", esc(&v.label));
    }
    s.push_str(" \\\\\n");
    let mut previous = None;
    for row in &report.rows {
        let task_rows = report.rows.iter().filter(|r| r.task == row.task).count();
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
                    if st.n < report.layout.seeds {
                        f.push_str(&format!(
                            "\\scriptsize{{ ({}/{})}}",
                            st.n, report.layout.seeds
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
        caption(metric),
        esc(&report.layout.title),
        esc(&note(report)).replace('±', "$\\pm$").replace('`', "")
    );
    s.push_str("\\end{table}\n");
    s
}

/// The LaTeX report: both tables (needs `booktabs` and `multirow`).
pub fn latex(report: &Report) -> String {
    format!(
        "% equirl report; needs \\usepackage{{booktabs,multirow}}\n{}\n{}",
        latex_table(report, Metric::Best),
        latex_table(report, Metric::Final)
    )
}

/// One CSV line per task × dataset × variant.
pub fn csv(report: &Report) -> String {
    let mut s = String::from(
        "task,task_label,dataset,dataset_label,variant,variant_label,seeds_expected,runs,\
         complete,best_mean,best_std,best_n,final_mean,final_std,final_n,\
         best_success_mean,final_success_mean\n",
    );
    let num = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v}"));
    for row in &report.rows {
        for (v, e) in report.layout.variants.iter().zip(&row.entries) {
            let fields = [
                task_str(row.task).to_string(),
                task_label(row.task).to_string(),
                row.dataset.name.clone(),
                row.dataset.label.clone(),
                v.name.clone(),
                v.label.clone(),
                report.layout.seeds.to_string(),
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
pub fn curve_figures(report: &Report) -> Vec<(TaskKind, Label, Figure)> {
    let mut out = Vec::new();
    for row in &report.rows {
        let bands: Vec<Band> = report
            .curves(row)
            .into_iter()
            .map(|c| Band {
                label: format!(
                    "{} ({} seed{})",
                    c.variant.label,
                    c.seeds,
                    if c.seeds == 1 { "" } else { "s" }
                ),
                x: c.steps.iter().map(|&s| s as f64).collect(),
                mean: c.mean,
                std: c.std,
            })
            .collect();
        if bands.is_empty() {
            continue;
        }
        out.push((
            row.task,
            row.dataset.clone(),
            Figure {
                title: format!("{}, {} {}", task_label(row.task), row.dataset.label, {
                    if report.layout.dataset_column == DEMOS_COLUMN {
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
    for (task, dataset, fig) in curve_figures(report) {
        let stem_name = format!("{}__{}", task_str(task), dataset.name);
        let (png, svg) = plot::write_figure(&fig, &out.join(CURVES_DIR).join(&stem_name))?;
        curves.push(CurveFiles {
            task,
            dataset_label: dataset.label.clone(),
            png,
            svg,
            png_name: format!("{CURVES_DIR}/{stem_name}.png"),
            svg_name: format!("{CURVES_DIR}/{stem_name}.svg"),
        });
    }
    let files = ReportFiles {
        markdown: out.join("report.md"),
        latex: out.join("report.tex"),
        csv: out.join("report.csv"),
        curves,
    };
    write_atomic(&files.markdown, markdown(report, &files.curves).as_bytes())?;
    write_atomic(&files.latex, latex(report).as_bytes())?;
    write_atomic(&files.csv, csv(report).as_bytes())?;
    Ok(files)
}

#[cfg(test)]
pub(crate) mod tests;
