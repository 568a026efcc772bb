//! Offline datasets for equirl: episodes and their metadata, Minari-compatible
//! storage on disk, expert collection from the simulator, a replay buffer with
//! seeded uniform sampling, and the SO(2) augmentation that matches the
//! networks' symmetry (SPEC §4–5).
//!
//! Data flow: the simulator's episodes become [`Episode`]s, grouped in a
//! [`Dataset`] that [`minari::write_dataset`] stores and
//! [`minari::read_dataset`] reads back with full validation. A
//! [`ReplayBuffer`] flattens episodes into transitions; a [`Sampler`] draws
//! uniform minibatches ([`Batch`], plain arrays) and an [`Augmenter`] rotates
//! them.

pub mod augment;
pub mod bench;
pub mod buffer;
pub mod collect;
pub mod dataset;
pub mod episode;
pub mod error;
pub mod minari;

#[cfg(test)]
mod testutil;

pub use augment::{AugmentConfig, Augmenter, Rotation, expand_cn, rotate_batch};
pub use buffer::{Batch, ReplayBuffer, Sampler};
pub use collect::{CollectConfig, Limit, collect, collect_expert};
pub use dataset::{Dataset, DatasetMeta, Summary};
pub use episode::{
    ACTION_DIM, DEPTH_MAX, Episode, EpisodeBuilder, EpisodeParts, Frame, GAMMA, OBS_CHANNELS,
    Transition, Truncation,
};
pub use error::{DataError, Result};
