//! The agent's own seeded random generator.
//!
//! Every random draw an agent makes (network initialisation, uniform CQL
//! actions, reparameterisation noise) comes from one [`AgentRng`] it owns, not
//! from burn's process-global device RNG: that one is shared by everything in
//! the process (parallel tests included) and cannot be saved, whereas this one
//! makes "same seed → same numbers" hold and is written into checkpoints so a
//! resumed run draws exactly the numbers the uninterrupted run would have.

use burn::tensor::{Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// A seeded ChaCha8 generator with a serialisable position.
#[derive(Debug, Clone)]
pub struct AgentRng {
    inner: ChaCha8Rng,
}

/// The complete state of an [`AgentRng`]: seed, stream and word position.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte ChaCha key, hex encoded.
    pub seed_hex: String,
    /// The ChaCha stream id.
    pub stream: u64,
    /// The position in the key stream, in 32-bit words (a decimal string: it is a u128).
    pub word_pos: String,
}

impl AgentRng {
    /// A generator seeded from `seed` (via `seed_from_u64`).
    pub fn seed_from_u64(seed: u64) -> Self {
        Self {
            inner: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Its exact state, for checkpoints.
    pub fn state(&self) -> RngState {
        let seed = self.inner.get_seed();
        RngState {
            seed_hex: seed.iter().map(|b| format!("{b:02x}")).collect(),
            stream: self.inner.get_stream(),
            word_pos: self.inner.get_word_pos().to_string(),
        }
    }

    /// Rebuilds a generator at the given state; `None` if the state is malformed.
    pub fn from_state(state: &RngState) -> Option<Self> {
        let hex = state.seed_hex.as_bytes();
        if hex.len() != 64 {
            return None;
        }
        let mut seed = [0u8; 32];
        for (i, byte) in seed.iter_mut().enumerate() {
            let pair = std::str::from_utf8(&hex[2 * i..2 * i + 2]).ok()?;
            *byte = u8::from_str_radix(pair, 16).ok()?;
        }
        let word_pos: u128 = state.word_pos.parse().ok()?;
        let mut inner = ChaCha8Rng::from_seed(seed);
        inner.set_stream(state.stream);
        inner.set_word_pos(word_pos);
        Some(Self { inner })
    }

    /// Puts the generator back to `before` if `result` is an error: an
    /// update refused before its optimizer steps leaves the agent's random
    /// stream as it was.
    pub(crate) fn rewind_on_err<T, E>(
        &mut self,
        before: AgentRng,
        result: Result<T, E>,
    ) -> Result<T, E> {
        if result.is_err() {
            *self = before;
        }
        result
    }

    /// `n` draws from U[lo, hi).
    pub fn uniform_vec(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.inner.random_range(lo..hi)).collect()
    }

    /// `n` draws from the standard normal.
    pub fn normal_vec(&mut self, n: usize) -> Vec<f32> {
        (0..n)
            .map(|_| StandardNormal.sample(&mut self.inner))
            .collect()
    }

    /// A `[rows, cols]` tensor of U[lo, hi) draws on `device`.
    pub fn uniform<const D: usize>(
        &mut self,
        shape: [usize; D],
        lo: f32,
        hi: f32,
        device: &Device,
    ) -> Tensor<D> {
        let n = shape.iter().product();
        Tensor::from_data(TensorData::new(self.uniform_vec(n, lo, hi), shape), device)
    }

    /// A tensor of standard-normal draws on `device`.
    pub fn normal<const D: usize>(&mut self, shape: [usize; D], device: &Device) -> Tensor<D> {
        let n = shape.iter().product();
        Tensor::from_data(TensorData::new(self.normal_vec(n), shape), device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_round_trip_continues_the_same_stream() {
        let mut a = AgentRng::seed_from_u64(7);
        let _ = a.normal_vec(13);
        let state = a.state();
        let mut b = AgentRng::from_state(&state).expect("valid state");
        assert_eq!(a.normal_vec(50), b.normal_vec(50));
        assert_eq!(a.uniform_vec(9, -1.0, 1.0), b.uniform_vec(9, -1.0, 1.0));
    }

    #[test]
    fn malformed_state_is_rejected() {
        let mut state = AgentRng::seed_from_u64(1).state();
        state.seed_hex.pop();
        assert!(AgentRng::from_state(&state).is_none());
        let mut state = AgentRng::seed_from_u64(1).state();
        state.word_pos = "x".into();
        assert!(AgentRng::from_state(&state).is_none());
    }

    #[test]
    fn uniform_draws_stay_in_range_and_differ_by_seed() {
        let mut a = AgentRng::seed_from_u64(0);
        let v = a.uniform_vec(1000, -1.0, 1.0);
        assert!(v.iter().all(|x| (-1.0..1.0).contains(x)));
        let mean = v.iter().sum::<f32>() / v.len() as f32;
        assert!(mean.abs() < 0.1, "mean {mean}");
        let w = AgentRng::seed_from_u64(1).uniform_vec(1000, -1.0, 1.0);
        assert_ne!(v, w);
    }
}
