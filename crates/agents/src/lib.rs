//! Networks and offline RL algorithms for equirl: what one run learns, and
//! the loops that train and evaluate it. Depends on `sim`, `data` and `nn`
//! only; grids of runs, the sub-optimal protocol and the analyses built on
//! runs live above it in `equirl-experiments`.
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
//! - [`train`](mod@train): the two training loops — offline (sample, augment, update,
//!   evaluate, checkpoint, exact resume; `equirl train`) and online SAC /
//!   SACfD (parallel environments, expert-seeded replay buffer, return
//!   threshold) — split into plan, resume, recorder and the loops.
//! - [`eval`]: greedy evaluation on fixed seeds in parallel environments.
//! - [`run`]: the run directory's layout, summary and errors.
//! - [`bench`](mod@bench): measured cost of one update (`equirl bench agents`).
//!
//! Devices are chosen by the caller: pass a plain device (`Device::flex()`
//! is Flex on CPU); agents train on its autodiff form.

#![warn(missing_docs)]

pub mod algos;
pub mod batch;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod device;
pub mod dist;
pub mod error;
pub mod eval;
pub mod io;
pub mod lock;
pub mod metrics;
pub mod nets;
pub(crate) mod paths;
pub mod policy;
pub mod rng;
pub mod run;
pub mod target;
#[cfg(any(test, feature = "testutil"))]
#[doc(hidden)]
pub mod testutil;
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
