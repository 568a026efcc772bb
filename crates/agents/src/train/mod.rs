//! The two training loops, offline ([`offline`]: `equirl train`) and online
//! ([`online`]: SAC / SACfD, `equirl collect suboptimal`), and what they share.
//!
//! - [`plan`]: how a run starts — start mode, threads, device, stop flag,
//!   resume point — checked before anything is written.
//! - `reconcile`: the configuration against the dataset it trains on.
//! - `resume`: what makes a resume exact — the saved configuration
//!   compared key by key, floats stored without rounding, the loop state's
//!   format checked.
//! - `recorder`: the open run directory (lock, checkpoints, metrics,
//!   evaluator, wall clock), the evaluation history, the logging window of
//!   update scalars and the error of a diverged run.
//! - [`offline`] and [`online`]: the loops themselves.
//!
//! The batch of each update comes from the data crate ([`equirl_data::BatchDraw`]),
//! a function of `(seed, update)` alone.
//!
//! # Threads
//! `threads` (0: one per core) sizes one rayon pool that the whole loop runs
//! in, so burn-flex's parallel kernels use exactly that many threads; the
//! evaluation environments are stepped on their own pool of the same size
//! (training and evaluation alternate, so about `threads` cores are busy).
//! Numbers are reproducible for a given thread count; the simulator's do not
//! depend on it, the gradient kernels' last bits may. A resumed run is
//! bitwise the uninterrupted one (same thread count), except the `time/*`
//! columns.
//!
//! # Stopping
//! Setting the plan's stop flag (the CLI does on Ctrl-C) ends the run at
//! the next update (or vector step) boundary after writing a checkpoint;
//! `--resume` continues it. A killed run loses at most the steps since its
//! last checkpoint. A non-finite loss stops the run with
//! [`RunError::Diverged`](crate::run::RunError::Diverged): the update is
//! not applied, nothing written is touched, and `summary.json` says so.

pub mod offline;
pub mod online;
pub mod plan;
mod reconcile;
mod recorder;
mod resume;

pub use offline::{Phase, RunSpec, TrainPlan, TrainProgress, train, training_batch};
pub use online::{
    OnlinePhase, OnlinePlan, OnlineProgress, OnlineSpec, OnlineStatus, OnlineSummary, branch_run,
    train_online,
};
pub use plan::{KEEP_CHECKPOINTS, Launch, StartMode};
pub use reconcile::resolve_config;
