//! `equirl report DIR`: tables (Markdown, LaTeX, CSV) and learning curves
//! (PNG, SVG) of a sweep root or any folder of run directories: read by
//! `equirl_experiments::report`, rendered by [`crate::report`].

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use equirl_experiments::report::{Metric, collect};

use crate::report::{markdown_table, runs_line, write_report};

/// Arguments of `report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// A sweep root (with sweep.json) or any folder holding run directories.
    pub dir: PathBuf,
    /// Where to write report.md, report.tex, report.csv and curves/ (default: DIR).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print only the file paths, not the tables.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `equirl report`.
pub fn run(args: &ReportArgs) -> Result<()> {
    let report = collect(&args.dir)?;
    let out = args.out.clone().unwrap_or_else(|| args.dir.clone());
    let files = write_report(&report, &out)?;
    if !args.quiet {
        for metric in [Metric::Best, Metric::Final] {
            println!(
                "{}:\n{}",
                match metric {
                    Metric::Best => "best evaluation discounted return",
                    Metric::Final => "final evaluation discounted return",
                },
                markdown_table(&report, metric)
            );
        }
    }
    println!("{}", runs_line(&report));
    println!(
        "wrote {}, {}, {} and {} learning-curve plot{} (PNG + SVG) under {}",
        files.markdown.display(),
        files.latex.display(),
        files.csv.display(),
        files.curves.len(),
        if files.curves.len() == 1 { "" } else { "s" },
        out.join("curves").display()
    );
    Ok(())
}
