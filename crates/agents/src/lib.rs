//! Networks and offline RL algorithms for equirl.
//!
//! - [`config`]: the run configuration (presets `paper`, `cpu`, `tiny` and overrides).
//! - [`nets`]: actor, twin critic and value networks behind kind-agnostic
//!   enums (C_N-equivariant or CNN, chosen per network).
//! - [`dist`]: the tanh-squashed Gaussian policy distribution.
//! - [`target`]: soft target updates for any module.
//! - [`algos`]: CQL, IQL and BC — configs, loss functions, `update` — and
//!   the [`Agent`] enum a training loop drives.
//! - [`batch`]: the tensor batch the algorithms consume, built from plain slices.
//! - [`policy`]: batched greedy inference for evaluation.
//! - [`checkpoint`]: atomic, exactly-resumable checkpoints.
//! - [`metrics`]: namespaced scalars to JSONL and CSV.
//! - [`online`]: the online loop of SAC / SACfD (parallel environments,
//!   expert-seeded replay buffer, return threshold, exact resume).
//! - [`suboptimal`]: the sub-optimal dataset protocol (train to a return
//!   threshold, record with the greedy policy).
//! - [`train`]: the offline training loop (sample, augment, update, evaluate,
//!   checkpoint, exact resume) behind `equirl train`.
//! - [`eval`]: greedy evaluation on fixed seeds in parallel environments.
//! - [`run`]: the run directory's layout, summary and errors.
//! - [`analysis`]: the invariant-critic analysis (ΔQ of rotated (s, a) per angle).
//! - [`sweep`]: grids of runs (tasks × datasets × variants × seeds): expansion,
//!   datasets, status, resuming, worker pool.
//! - [`gif`]: animated GIFs of an episode's observations.
//! - [`bench`]: measured cost of one update (`equirl bench agents`).
//!
//! Devices are chosen by the caller: pass a plain device (`Device::default()`
//! is Flex on CPU); agents train on its autodiff form.

#![warn(missing_docs)]

pub mod algos;
pub mod analysis;
pub mod batch;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod dist;
pub mod error;
pub mod eval;
pub mod gif;
pub mod io;
pub mod lock;
pub mod metrics;
pub mod nets;
pub mod online;
pub(crate) mod paths;
pub mod policy;
pub mod rng;
pub mod run;
pub mod suboptimal;
pub mod sweep;
pub mod target;
#[cfg(test)]
pub(crate) mod testutil;
pub mod train;

pub use algos::{Agent, UpdateMetrics};
pub use batch::{BatchSlices, TensorBatch};
pub use checkpoint::{Checkpoints, LoadedCheckpoint, load_checkpoint};
pub use config::{RunConfig, load_config};
pub use error::{AgentError, ConfigError};
pub use eval::{EvalResult, EvalSettings, Evaluator, evaluate};
pub use metrics::MetricsWriter;
pub use policy::GreedyPolicy;
pub use run::{EvalRecord, RunError, RunStatus, RunSummary};
pub use train::{RunSpec, StartMode, TrainPlan, TrainProgress, train};
