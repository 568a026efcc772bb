//! Experiments built on runs: what sits between learning (`equirl-agents`)
//! and the `equirl` binary.
//!
//! - [`sweep`]: grids of runs (tasks × datasets × variants × seeds): spec,
//!   expansion, datasets made on demand, manifest and status, resuming, the
//!   worker pool.
//! - [`suboptimal`]: the sub-optimal dataset protocol (train SACfD to a
//!   return threshold, record with the greedy policy).
//! - [`analysis`]: the invariant-critic analysis (ΔQ of rotated (s, a) per angle).
//! - [`gif`]: animated GIFs of an episode's observations.
//! - [`stop`]: the process's stop flag, raised by Ctrl-C and SIGTERM.
//!
//! Depends on `agents`, `data` and `sim`; never on the binary. Argument
//! parsing, progress bars and the report's renderers stay in `equirl-cli`.

#![warn(missing_docs)]

pub mod analysis;
pub mod gif;
pub mod stop;
pub mod suboptimal;
pub mod sweep;
