//! Experiments built on runs: what sits between learning (`equirl-agents`)
//! and the `equirl` binary.
//!
//! - [`sweep`]: grids of runs (tasks × datasets × variants × seeds): spec,
//!   expansion, datasets made on demand, manifest and status, resuming, the
//!   worker pool; [`sweep::exec`] runs a grid (a child process per cell, or
//!   threads) and [`sweep::slurm`] writes it as a Slurm array job.
//! - [`report`]: a sweep's or any folder's runs read and aggregated into
//!   the paper's table rows (mean ± std over seeds) and learning curves.
//! - [`suboptimal`]: the sub-optimal dataset protocol (train SACfD to a
//!   return threshold, record with the greedy policy).
//! - [`analysis`]: the invariant-critic analysis (ΔQ of rotated (s, a) per angle).
//! - [`gif`]: animated GIFs of an episode's observations.
//! - [`stop`]: the process's stop flag, raised by Ctrl-C and SIGTERM.
//!
//! Depends on `agents`, `data` and `sim`; never on the binary. Argument
//! parsing, progress bars (fed by callbacks) and the report's renderers
//! (Markdown, LaTeX, CSV, plots) stay in `equirl-cli`.

#![warn(missing_docs)]

pub mod analysis;
pub mod gif;
pub mod report;
pub mod stop;
pub mod suboptimal;
pub mod sweep;
#[cfg(any(test, feature = "testutil"))]
#[doc(hidden)]
pub mod testutil;
