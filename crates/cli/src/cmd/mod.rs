//! One module per subcommand; each turns parsed arguments into library calls.
pub mod analyze;
pub mod bench;
pub mod collect;
pub mod data;
pub mod eval;
pub mod nets;
pub mod nn;
pub mod quickstart;
pub mod report;
pub mod sim;
pub mod sweep;
pub mod train;

/// A bar of `len` steps drawn with indicatif's `template`, or a hidden one
/// with `--quiet`; a template that does not parse keeps the default style.
pub(crate) fn progress_bar(len: u64, quiet: bool, template: &str) -> indicatif::ProgressBar {
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(len)
    };
    if let Ok(style) = indicatif::ProgressStyle::with_template(template) {
        bar.set_style(style);
    }
    bar
}

/// The progress-bar suffix of the latest evaluation (empty before the
/// first), with the return threshold a run stops at, if any.
pub(crate) fn eval_suffix(e: Option<equirl_agents::EvalRecord>, threshold: Option<f64>) -> String {
    e.map_or(String::new(), |e| {
        let target = threshold.map_or(String::new(), |t| format!(" (threshold {t})"));
        format!(
            " | eval@{}: return {:.3}{target}, success {:.0}%",
            e.step,
            e.mean_return,
            100.0 * e.success_rate
        )
    })
}
