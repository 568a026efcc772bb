//! The training batch of update `u` as a function of `(seed, u)` alone.
//!
//! Both training loops draw update `u`'s batch from generators seeded by
//! the run's seed and `u` (one stream for the indices, one for the rotation
//! angles) instead of carrying a sampler's state, so a run resumed from the
//! checkpoint of update `k` draws for `k + 1, …` exactly the batches the
//! uninterrupted run drew, with nothing but the buffer to restore.

use std::f64::consts::TAU;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::augment::{expand_cn, rotate_batch};
use crate::buffer::{Batch, ReplayBuffer, Sampler};
use crate::error::Result;

/// Which random rotation augments a sampled transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RotationKind {
    /// A uniform angle in [0, 2π), bilinear resampling (the paper).
    So2,
    /// A uniform element of C_N (N = the draw's group order); exact on pixels for N = 4.
    Cn,
}

/// Splitmix64's finaliser: decorrelates nearby seeds.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of stream `stream` of update (or step) `update` of a run of
/// seed `seed`. Streams 0 and 1 are [`BatchDraw`]'s indices and angles;
/// callers number their own draws from 2 on.
pub fn update_seed(seed: u64, update: u64, stream: u64) -> u64 {
    mix(mix(mix(seed) ^ update) ^ stream)
}

/// How every update's batch is drawn: uniform indices with replacement,
/// then (optionally) one random rotation per transition, then (optionally)
/// the N× expansion by the C_N rotations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchDraw {
    /// The run's master seed.
    pub seed: u64,
    /// Transitions drawn per update (before any C_N expansion).
    pub batch_size: usize,
    /// The random rotation of each transition, if any.
    pub rotation: Option<RotationKind>,
    /// N of C_N, for [`RotationKind::Cn`] and the expansion.
    pub group_order: usize,
    /// Expand each batch N× by the C_N rotations (the paper's 8× baseline).
    pub expand_cn: bool,
}

impl BatchDraw {
    /// The (augmented) batch of update `update` (1-based) from `buffer`.
    ///
    /// # Errors
    /// [`crate::DataError::Usage`] for an empty buffer or a group order of 0.
    pub fn batch(&self, buffer: &ReplayBuffer, update: u64) -> Result<Batch> {
        let mut sampler = Sampler::new(update_seed(self.seed, update, 0));
        let mut batch = sampler.sample(buffer, self.batch_size)?;
        if let Some(rotation) = self.rotation {
            let mut rng = ChaCha8Rng::seed_from_u64(update_seed(self.seed, update, 1));
            let n = self.group_order;
            let angles: Vec<f64> = (0..batch.len())
                .map(|_| match rotation {
                    RotationKind::So2 => rng.random::<f64>() * TAU,
                    RotationKind::Cn => TAU * rng.random_range(0..n) as f64 / n as f64,
                })
                .collect();
            rotate_batch(&mut batch, &angles)?;
        }
        if self.expand_cn {
            batch = expand_cn(&batch, self.group_order)?;
        }
        Ok(batch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::random_dataset;
    use equirl_sim::TaskKind;

    fn draw(rotation: Option<RotationKind>, expand_cn: bool) -> BatchDraw {
        BatchDraw {
            seed: 3,
            batch_size: 6,
            rotation,
            group_order: 4,
            expand_cn,
        }
    }

    #[test]
    fn the_batch_of_an_update_depends_on_seed_and_update_only() {
        let ds = random_dataset(2, TaskKind::BlockInBowl, 8, 3);
        let buffer = ReplayBuffer::from_dataset(&ds, true);
        let d = draw(Some(RotationKind::So2), false);
        // Drawing other updates first changes nothing: no state is carried.
        let _ = d.batch(&buffer, 1).unwrap();
        assert_eq!(d.batch(&buffer, 7).unwrap(), d.batch(&buffer, 7).unwrap());
        assert_ne!(d.batch(&buffer, 7).unwrap(), d.batch(&buffer, 8).unwrap());
        let other_seed = BatchDraw { seed: 4, ..d };
        assert_ne!(
            d.batch(&buffer, 7).unwrap(),
            other_seed.batch(&buffer, 7).unwrap()
        );
    }

    #[test]
    fn rotation_and_expansion_are_applied_to_the_plain_draw() {
        let ds = random_dataset(2, TaskKind::BlockInBowl, 8, 3);
        let buffer = ReplayBuffer::from_dataset(&ds, true);
        let plain = draw(None, false).batch(&buffer, 5).unwrap();
        // The same indices as the plain draw, rotated by C4 angles: exact permutations.
        let c4 = draw(Some(RotationKind::Cn), false)
            .batch(&buffer, 5)
            .unwrap();
        assert_eq!(c4.rewards, plain.rewards);
        assert_ne!(c4.obs, plain.obs);
        let sorted = |v: &[f32]| {
            let mut v = v.to_vec();
            v.sort_by(f32::total_cmp);
            v
        };
        assert_eq!(sorted(&c4.obs), sorted(&plain.obs));
        let expanded = draw(None, true).batch(&buffer, 5).unwrap();
        assert_eq!(expanded, expand_cn(&plain, 4).unwrap());
    }

    #[test]
    fn a_side_view_buffer_is_drawn_plain_but_not_rotated() {
        use crate::testutil::random_dataset_of;
        use equirl_sim::ObsView;
        let ds = random_dataset_of(2, ObsView::Side, TaskKind::BlockInBowl, 4, 3);
        let buffer = ReplayBuffer::from_dataset(&ds, true);
        let plain = draw(None, false).batch(&buffer, 1).unwrap();
        assert_eq!((plain.view, plain.obs.len()), (ObsView::Side, 6 * 5 * 16));
        for d in [draw(Some(RotationKind::So2), false), draw(None, true)] {
            let e = d.batch(&buffer, 1).unwrap_err().to_string();
            assert!(e.starts_with("SO(2) rotation of a side-view image"), "{e}");
        }
    }

    #[test]
    fn update_seeds_of_nearby_inputs_differ() {
        let seeds: Vec<u64> = (0..4)
            .flat_map(|u| (0..3).map(move |s| update_seed(0, u, s)))
            .collect();
        let mut unique = seeds.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), seeds.len());
    }
}
