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
