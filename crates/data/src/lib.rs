//! Offline datasets for equirl: episodes and their metadata, Minari-compatible
//! storage on disk, expert collection from the simulator, a replay buffer with
//! seeded uniform sampling, and the SO(2) augmentation that matches the
//! networks' symmetry (SPEC §4–5). Depends on `sim` only: no tensors, no
//! burn, so it can feed any learner.
//!
//! Data flow: the simulator's episodes become [`Episode`]s, grouped in a
//! [`Dataset`] that [`minari::write_dataset`] stores and
//! [`minari::read_dataset`] reads back with full validation. A
//! [`ReplayBuffer`] flattens episodes into transitions; a [`Sampler`] draws
//! uniform minibatches ([`Batch`], plain arrays) and an [`Augmenter`] rotates
//! them. The training loops draw update `u`'s batch as a function of
//! `(seed, u)` alone ([`BatchDraw`], [`update_seed`]), and an online run
//! logs every transition it pushes ([`ReplayLog`]) to restore its buffer
//! exactly. [`collect::collect_expert`] records datasets from the simulator.
//!
//! Observations are of one [`ObsView`] per dataset: the top-down heightmap
//! (2 channels: depth, holding) or the side-view RGB-D camera (5: R, G, B,
//! depth, holding). The view is recorded in the metadata, checked against
//! every episode file, carried by the buffer into each [`Batch`]
//! (`[B, C, H, H]`), and the augmenter refuses side-view batches unless
//! forced ([`augment`] says why).
//!
//! # Example
//! ```
//! use equirl_data::minari::{Expect, read_dataset, write_dataset};
//! use equirl_data::{
//!     AugmentConfig, Augmenter, Collection, Dataset, DatasetMeta, Episode, ReplayBuffer, Sampler,
//! };
//! use equirl_sim::{ObsView, TaskKind};
//!
//! // A one-step episode of 4×4 px observations that ends in success.
//! let mut rec = Episode::builder(4, &[0.3; 16], false)?;
//! rec.push([1.0, 0.5, 0.0, -0.2, 0.0], 1.0, true, false, &[0.1; 16], true)?;
//! let meta = DatasetMeta {
//!     dataset_id: DatasetMeta::default_id(TaskKind::BlockInBowl, "expert"),
//!     task: TaskKind::BlockInBowl,
//!     obs_size: 4,
//!     view: ObsView::TopDown,
//!     policy: "expert".into(),
//!     seed: 0,
//!     env_config: serde_json::json!({}),
//!     description: "doc example".into(),
//!     provenance: serde_json::Value::Null,
//!     collection: Collection::WholeEpisodes,
//! };
//! let dataset = Dataset::new(meta, vec![rec.finish(Some(0))?])?;
//!
//! let dir = std::env::temp_dir().join(format!("equirl-doc-{}", std::process::id()));
//! write_dataset(&dir, &dataset, true)?;
//! let back = read_dataset(&dir, &Expect { task: Some(TaskKind::BlockInBowl), obs_size: Some(4), ..Expect::default() })?;
//! assert_eq!(back, dataset);
//! # std::fs::remove_dir_all(&dir).ok();
//!
//! let buffer = ReplayBuffer::from_dataset(&back, true);
//! let batch = Sampler::new(0).sample(&buffer, 8)?;
//! let batch = Augmenter::new(AugmentConfig::default(), 0)?.apply(batch)?;
//! assert_eq!(batch.obs.len(), 8 * 2 * 4 * 4);
//! # Ok::<(), equirl_data::DataError>(())
//! ```

#![warn(missing_docs)]

pub mod augment;
pub mod bench;
pub mod buffer;
pub mod checksum;
pub mod collect;
pub mod dataset;
pub mod draw;
pub mod episode;
pub mod error;
pub mod lock;
pub mod minari;
pub mod replay_log;

#[cfg(test)]
mod testutil;

pub use augment::{
    AugmentConfig, Augmenter, Rotation, SideViewRotation, expand_cn, expand_cn_with, rotate_batch,
    rotate_batch_with,
};
pub use buffer::{Batch, ReplayBuffer, Sampler};
pub use collect::{
    AUTHORS_ENVS, CollectConfig, Collection, Limit, LockStepPlan, Protocol, collect,
    collect_expert, lock_step_plan,
};
pub use dataset::{Dataset, DatasetMeta, Summary};
pub use draw::{BatchDraw, RotationKind, update_seed};
pub use episode::{
    ACTION_DIM, DEPTH_MAX, Episode, EpisodeBuilder, EpisodeParts, Frame, GAMMA, OBS_CHANNELS,
    RGB_CHANNELS, SIDE_DEPTH_MAX, SIDE_DEPTH_MIN, Transition, Truncation, depth_range,
};
pub use equirl_sim::ObsView;
pub use error::{DataError, Result};
pub use replay_log::ReplayLog;
