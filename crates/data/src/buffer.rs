//! The offline dataset as flat transitions, and seeded uniform minibatches.
//!
//! [`ReplayBuffer`] stores each transition with its own copy of obs and next
//! obs, so it can be appended one transition at a time (the online SACfD
//! agent's vector environments interleave episodes) and can evict the oldest
//! transitions once a capacity is reached. Offline datasets are small (≤ 1000
//! transitions, SPEC §1), so the duplicated frames cost little.
//!
//! A [`Batch`] is plain row-major arrays; the agents crate turns them into
//! tensors. Transitions are "done for bootstrapping" only when terminated,
//! never when truncated (docs/conventions.md): use [`Batch::not_done`].
//!
//! A buffer holds frames of one [`ObsView`], and a batch lays each
//! observation out as `[C, H, H]`, channel-major, exactly as
//! [`equirl_sim::Observation::write_channels`] does: top-down (C = 2) depth
//! then the holding flag tiled; side (C = 5) R, G, B, depth, holding.

use equirl_sim::ObsView;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::dataset::Dataset;
use crate::episode::{ACTION_DIM, Episode, Frame, RGB_CHANNELS, Transition, check_frame};
use crate::error::{DataError, Result};

/// A minibatch of B transitions as plain arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// Observation side length H.
    pub obs_size: usize,
    /// The camera of the observations, which fixes their channels C
    /// ([`Batch::channels`]).
    pub view: ObsView,
    /// `[B, C, H, H]`: top-down depth in channel 0 and the holding flag tiled
    /// in channel 1; side R, G, B in channels 0–2, depth in 3, holding in 4.
    pub obs: Vec<f32>,
    /// `[B, 5]`: (p, dx, dy, dz, dθ) in `[-1, 1]`.
    pub actions: Vec<f32>,
    /// `[B]`.
    pub rewards: Vec<f32>,
    /// `[B, C, H, H]`, as `obs`.
    pub next_obs: Vec<f32>,
    /// `[B]`: the transition ended the task (success); no bootstrapping.
    pub terminated: Vec<bool>,
    /// `[B]`: the episode was cut here (time limit or budget); bootstraps.
    pub truncated: Vec<bool>,
    /// `[B]`: the transition came from an expert (SACfD's BC term uses it).
    pub expert: Vec<bool>,
}

impl Batch {
    /// An empty batch for top-down observations of side `obs_size`, with
    /// room for `capacity` rows.
    pub fn with_capacity(obs_size: usize, capacity: usize) -> Self {
        Self::for_view(ObsView::TopDown, obs_size, capacity)
    }

    /// An empty batch for `view` observations of side `obs_size`, with room
    /// for `capacity` rows.
    pub fn for_view(view: ObsView, obs_size: usize, capacity: usize) -> Self {
        let frame = view.channels() * obs_size * obs_size;
        Self {
            obs_size,
            view,
            obs: Vec::with_capacity(capacity * frame),
            actions: Vec::with_capacity(capacity * ACTION_DIM),
            rewards: Vec::with_capacity(capacity),
            next_obs: Vec::with_capacity(capacity * frame),
            terminated: Vec::with_capacity(capacity),
            truncated: Vec::with_capacity(capacity),
            expert: Vec::with_capacity(capacity),
        }
    }

    /// Number of transitions B.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the batch holds no transition.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Channels C of an observation: 2 top-down, 5 side.
    pub fn channels(&self) -> usize {
        self.view.channels()
    }

    /// Values in one observation, `C · H · H`.
    pub fn frame_len(&self) -> usize {
        self.channels() * self.obs_size * self.obs_size
    }

    /// `[B]`: 0 where terminated, else 1 — the factor on γ·V(s') in a TD
    /// target. Truncated transitions keep 1: they bootstrap.
    pub fn not_done(&self) -> Vec<f32> {
        self.terminated
            .iter()
            .map(|&t| if t { 0.0 } else { 1.0 })
            .collect()
    }

    /// Observation `b` as `[C, H, H]`.
    pub fn obs_row(&self, b: usize) -> &[f32] {
        let n = self.frame_len();
        &self.obs[b * n..(b + 1) * n]
    }

    /// Next observation `b` as `[C, H, H]`.
    pub fn next_obs_row(&self, b: usize) -> &[f32] {
        let n = self.frame_len();
        &self.next_obs[b * n..(b + 1) * n]
    }

    /// Action `b`.
    pub fn action_row(&self, b: usize) -> &[f32] {
        &self.actions[b * ACTION_DIM..(b + 1) * ACTION_DIM]
    }

    /// Appends row `b` of `other` (same observation size and view).
    pub(crate) fn push_row_of(&mut self, other: &Batch, b: usize) {
        self.obs.extend_from_slice(other.obs_row(b));
        self.next_obs.extend_from_slice(other.next_obs_row(b));
        self.actions.extend_from_slice(other.action_row(b));
        self.rewards.push(other.rewards[b]);
        self.terminated.push(other.terminated[b]);
        self.truncated.push(other.truncated[b]);
        self.expert.push(other.expert[b]);
    }

    /// Checks that every array has the length B implies.
    ///
    /// # Errors
    /// [`DataError::Usage`] naming the first array of the wrong length.
    pub fn check(&self) -> Result<()> {
        let b = self.len();
        let frame = self.frame_len();
        let lens = [
            ("obs", self.obs.len(), b * frame),
            ("next_obs", self.next_obs.len(), b * frame),
            ("actions", self.actions.len(), b * ACTION_DIM),
            ("terminated", self.terminated.len(), b),
            ("truncated", self.truncated.len(), b),
            ("expert", self.expert.len(), b),
        ];
        for (name, found, expected) in lens {
            if found != expected {
                return Err(DataError::Usage(format!(
                    "batch {name} has {found} values, expected {expected} for {b} transitions of {0}×{0} px",
                    self.obs_size
                )));
            }
        }
        Ok(())
    }
}

/// Flat transitions of one view, appendable, optionally bounded (oldest
/// evicted first).
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayBuffer {
    obs_size: usize,
    view: ObsView,
    capacity: Option<usize>,
    /// Slot overwritten next once the buffer is full.
    head: usize,
    depth: Vec<f32>,
    /// Side view: `3·H·H` colour values per slot; empty top-down.
    rgb: Vec<f32>,
    holding: Vec<bool>,
    next_depth: Vec<f32>,
    next_rgb: Vec<f32>,
    next_holding: Vec<bool>,
    actions: Vec<[f32; ACTION_DIM]>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    expert: Vec<bool>,
}

impl ReplayBuffer {
    /// An unbounded buffer for top-down observations of side `obs_size`.
    pub fn new(obs_size: usize) -> Self {
        Self::for_view(ObsView::TopDown, obs_size)
    }

    /// An unbounded buffer for `view` observations of side `obs_size`
    /// (bound it with [`ReplayBuffer::bounded`]).
    pub fn for_view(view: ObsView, obs_size: usize) -> Self {
        Self {
            obs_size,
            view,
            capacity: None,
            head: 0,
            depth: Vec::new(),
            rgb: Vec::new(),
            holding: Vec::new(),
            next_depth: Vec::new(),
            next_rgb: Vec::new(),
            next_holding: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            expert: Vec::new(),
        }
    }

    /// A buffer of top-down observations that keeps the latest `capacity`
    /// transitions.
    ///
    /// # Errors
    /// [`DataError::Usage`] if `capacity` is 0.
    pub fn with_capacity(obs_size: usize, capacity: usize) -> Result<Self> {
        Self::new(obs_size).bounded(capacity)
    }

    /// This empty buffer keeping only the latest `capacity` transitions.
    ///
    /// # Errors
    /// [`DataError::Usage`] if `capacity` is 0 or the buffer already holds
    /// transitions.
    pub fn bounded(self, capacity: usize) -> Result<Self> {
        if capacity == 0 {
            return Err(DataError::Usage(
                "replay buffer capacity must be at least 1".into(),
            ));
        }
        if !self.is_empty() {
            return Err(DataError::Usage(format!(
                "a buffer holding {} transitions cannot be given a capacity; bound it while empty",
                self.len()
            )));
        }
        Ok(Self {
            capacity: Some(capacity),
            ..self
        })
    }

    /// All transitions of `dataset` (of its view), marked expert or not.
    pub fn from_dataset(dataset: &Dataset, expert: bool) -> Self {
        let meta = dataset.meta();
        let mut buf = Self::for_view(meta.view, meta.obs_size);
        for ep in dataset.episodes() {
            buf.push_episode(ep, expert)
                .expect("a dataset's episodes match its observation size and view");
        }
        buf
    }

    /// Observation side length H.
    pub fn obs_size(&self) -> usize {
        self.obs_size
    }

    /// The camera of the observations held.
    pub fn view(&self) -> ObsView {
        self.view
    }

    /// Channels C of a sampled observation ([`Batch::channels`]): 2 top-down, 5 side.
    pub fn channels(&self) -> usize {
        self.view.channels()
    }

    /// The capacity, `None` when unbounded.
    pub fn capacity(&self) -> Option<usize> {
        self.capacity
    }

    /// Number of transitions held.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether no transition is held.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Number of transitions held that are marked expert.
    pub fn expert_count(&self) -> usize {
        self.expert.iter().filter(|&&e| e).count()
    }

    /// Appends every transition of `episode`.
    ///
    /// # Errors
    /// [`DataError::Usage`] if the episode's observation size or view differs.
    pub fn push_episode(&mut self, episode: &Episode, expert: bool) -> Result<()> {
        if episode.obs_size() != self.obs_size {
            return Err(DataError::Usage(format!(
                "episode of {0}×{0} px observations pushed into a buffer of {1}×{1} px",
                episode.obs_size(),
                self.obs_size
            )));
        }
        if episode.view() != self.view {
            return Err(DataError::Usage(format!(
                "episode of {} observations pushed into a buffer of {} observations",
                episode.view(),
                self.view
            )));
        }
        for t in episode.transitions() {
            self.push_unchecked(&t, expert);
        }
        Ok(())
    }

    /// Appends one transition (evicting the oldest when full).
    ///
    /// # Errors
    /// [`DataError::Usage`] if a frame is of another view or has the wrong
    /// size, a depth is outside the view's [`crate::episode::depth_range`] or
    /// a colour outside `[0, 1]`, an action outside `[-1, 1]` or the reward
    /// is not finite.
    pub fn push(&mut self, transition: &Transition<'_>, expert: bool) -> Result<()> {
        let hh = self.obs_size * self.obs_size;
        for (name, frame) in [("obs", &transition.obs), ("next_obs", &transition.next_obs)] {
            if frame.view() != self.view {
                return Err(DataError::Usage(format!(
                    "transition {name} is a {} frame, the buffer holds {} frames",
                    frame.view(),
                    self.view
                )));
            }
            if frame.depth.len() != hh {
                return Err(DataError::Usage(format!(
                    "transition {name} has {} depth values, the buffer's frames {hh}",
                    frame.depth.len()
                )));
            }
            check_frame(self.view, self.obs_size, *frame, 0).map_err(|problem| {
                DataError::Usage(format!(
                    "transition {name}: {}",
                    problem.trim_start_matches("observation 0 ")
                ))
            })?;
        }
        if let Some(v) = transition
            .action
            .iter()
            .find(|v| !((-1.0..=1.0).contains(*v)))
        {
            return Err(DataError::Usage(format!(
                "transition action component {v} is outside [-1, 1]"
            )));
        }
        if !transition.reward.is_finite() {
            return Err(DataError::Usage(format!(
                "transition reward {} is not finite",
                transition.reward
            )));
        }
        self.push_unchecked(transition, expert);
        Ok(())
    }

    fn push_unchecked(&mut self, t: &Transition<'_>, expert: bool) {
        let full = self.capacity.is_some_and(|c| self.len() >= c);
        if !full {
            self.depth.extend_from_slice(t.obs.depth);
            self.rgb.extend_from_slice(t.obs.rgb.unwrap_or_default());
            self.holding.push(t.obs.holding);
            self.next_depth.extend_from_slice(t.next_obs.depth);
            self.next_rgb
                .extend_from_slice(t.next_obs.rgb.unwrap_or_default());
            self.next_holding.push(t.next_obs.holding);
            self.actions.push(t.action);
            self.rewards.push(t.reward);
            self.terminated.push(t.terminated);
            self.truncated.push(t.truncated);
            self.expert.push(expert);
            return;
        }
        let i = self.head;
        let hh = self.obs_size * self.obs_size;
        self.depth[i * hh..(i + 1) * hh].copy_from_slice(t.obs.depth);
        self.holding[i] = t.obs.holding;
        self.next_depth[i * hh..(i + 1) * hh].copy_from_slice(t.next_obs.depth);
        self.next_holding[i] = t.next_obs.holding;
        if let (Some(rgb), Some(next_rgb)) = (t.obs.rgb, t.next_obs.rgb) {
            let colour = RGB_CHANNELS * hh;
            self.rgb[i * colour..(i + 1) * colour].copy_from_slice(rgb);
            self.next_rgb[i * colour..(i + 1) * colour].copy_from_slice(next_rgb);
        }
        self.actions[i] = t.action;
        self.rewards[i] = t.reward;
        self.terminated[i] = t.terminated;
        self.truncated[i] = t.truncated;
        self.expert[i] = expert;
        self.head = (i + 1) % self.len();
    }

    /// Transition in slot `i` and its expert flag. Slots are in insertion
    /// order until the buffer wraps; after that the oldest lives at the head.
    ///
    /// # Panics
    /// If `i ≥ len()`.
    pub fn get(&self, i: usize) -> (Transition<'_>, bool) {
        let hh = self.obs_size * self.obs_size;
        let colour = RGB_CHANNELS * hh;
        let side = self.view == ObsView::Side;
        let colours = i * colour..(i + 1) * colour;
        let t = Transition {
            obs: Frame {
                depth: &self.depth[i * hh..(i + 1) * hh],
                holding: self.holding[i],
                rgb: side.then(|| &self.rgb[colours.clone()]),
            },
            action: self.actions[i],
            reward: self.rewards[i],
            next_obs: Frame {
                depth: &self.next_depth[i * hh..(i + 1) * hh],
                holding: self.next_holding[i],
                rgb: side.then(|| &self.next_rgb[colours]),
            },
            terminated: self.terminated[i],
            truncated: self.truncated[i],
        };
        (t, self.expert[i])
    }

    /// The transitions in slots `indices`, in that order, as a [`Batch`]
    /// (observations `[C, H, H]` as [`Frame::extend_channels`] lays them out).
    ///
    /// # Errors
    /// [`DataError::Usage`] if an index is out of range.
    pub fn gather(&self, indices: &[usize]) -> Result<Batch> {
        if let Some(&i) = indices.iter().find(|&&i| i >= self.len()) {
            return Err(DataError::Usage(format!(
                "transition index {i} out of range for a buffer of {}",
                self.len()
            )));
        }
        let mut batch = Batch::for_view(self.view, self.obs_size, indices.len());
        for &i in indices {
            let (t, expert) = self.get(i);
            t.obs.extend_channels(&mut batch.obs);
            t.next_obs.extend_channels(&mut batch.next_obs);
            batch.actions.extend_from_slice(&t.action);
            batch.rewards.push(t.reward);
            batch.terminated.push(t.terminated);
            batch.truncated.push(t.truncated);
            batch.expert.push(expert);
        }
        Ok(batch)
    }
}

/// Seeded uniform sampling of transitions (with replacement), owning its
/// generator so the same seed gives the same batches.
#[derive(Debug, Clone)]
pub struct Sampler {
    rng: ChaCha8Rng,
}

impl Sampler {
    /// A sampler seeded with `seed` (stream 0; the augmenter uses its own stream).
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// `batch_size` indices uniform in `0..len`.
    ///
    /// # Errors
    /// [`DataError::Usage`] if `len` is 0.
    pub fn indices(&mut self, len: usize, batch_size: usize) -> Result<Vec<usize>> {
        if len == 0 {
            return Err(DataError::Usage(
                "cannot sample from an empty buffer".into(),
            ));
        }
        Ok((0..batch_size)
            .map(|_| self.rng.random_range(0..len))
            .collect())
    }

    /// A uniform minibatch of `batch_size` transitions of `buffer`.
    ///
    /// # Errors
    /// [`DataError::Usage`] if the buffer is empty.
    pub fn sample(&mut self, buffer: &ReplayBuffer, batch_size: usize) -> Result<Batch> {
        let idx = self.indices(buffer.len(), batch_size)?;
        buffer.gather(&idx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::random_dataset;
    use equirl_sim::TaskKind;

    #[test]
    fn batch_rows_are_the_dataset_transitions() {
        let ds = random_dataset(1, TaskKind::BlockInBowl, 3, 4);
        let buf = ReplayBuffer::from_dataset(&ds, true);
        assert_eq!(buf.len(), ds.total_steps());
        assert_eq!(buf.expert_count(), buf.len());
        let all: Vec<usize> = (0..buf.len()).collect();
        let batch = buf.gather(&all).unwrap();
        batch.check().unwrap();
        let mut b = 0;
        for ep in ds.episodes() {
            for t in ep.transitions() {
                let row = batch.obs_row(b);
                assert_eq!(&row[..9], t.obs.depth);
                assert!(
                    row[9..]
                        .iter()
                        .all(|&v| v == if t.obs.holding { 1.0 } else { 0.0 })
                );
                let next = batch.next_obs_row(b);
                assert_eq!(&next[..9], t.next_obs.depth);
                assert_eq!(batch.action_row(b), &t.action);
                assert_eq!(batch.rewards[b], t.reward);
                assert_eq!(batch.terminated[b], t.terminated);
                assert_eq!(batch.truncated[b], t.truncated);
                b += 1;
            }
        }
        // Only termination stops bootstrapping.
        for (i, nd) in batch.not_done().iter().enumerate() {
            assert_eq!(*nd == 0.0, batch.terminated[i]);
        }
        assert!(
            batch.truncated.iter().any(|&t| t),
            "fixture has a truncated episode"
        );
    }

    #[test]
    fn sampling_is_seeded_and_uniform() {
        let ds = random_dataset(2, TaskKind::DrawerOpening, 2, 6);
        let buf = ReplayBuffer::from_dataset(&ds, false);
        let a = Sampler::new(5).sample(&buf, 8).unwrap();
        let b = Sampler::new(5).sample(&buf, 8).unwrap();
        let c = Sampler::new(6).sample(&buf, 8).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_eq!(a.len(), 8);
        // Uniform: counts over many draws stay within 5 σ of the mean.
        let n = buf.len();
        let draws = 20_000;
        let mut counts = vec![0usize; n];
        for i in Sampler::new(9).indices(n, draws).unwrap() {
            counts[i] += 1;
        }
        let mean = draws as f64 / n as f64;
        let sd = (mean * (1.0 - 1.0 / n as f64)).sqrt();
        for (i, &c) in counts.iter().enumerate() {
            assert!(
                (c as f64 - mean).abs() < 5.0 * sd,
                "index {i}: {c} draws, mean {mean}"
            );
        }
        assert!(Sampler::new(0).sample(&ReplayBuffer::new(2), 1).is_err());
    }

    #[test]
    fn bounded_buffer_evicts_oldest() {
        let ds = random_dataset(3, TaskKind::BlockStacking, 2, 5);
        let transitions: Vec<_> = ds.episodes().iter().flat_map(|e| e.transitions()).collect();
        let mut buf = ReplayBuffer::with_capacity(2, 4).unwrap();
        for (k, t) in transitions.iter().enumerate() {
            buf.push(t, k % 2 == 0).unwrap();
        }
        assert_eq!(buf.len(), 4);
        let kept: Vec<f32> = (0..4).map(|i| buf.get(i).0.obs.depth[0]).collect();
        let n = transitions.len();
        let mut expected: Vec<f32> = transitions[n - 4..]
            .iter()
            .map(|t| t.obs.depth[0])
            .collect();
        expected.sort_by(f32::total_cmp);
        let mut kept_sorted = kept.clone();
        kept_sorted.sort_by(f32::total_cmp);
        assert_eq!(kept_sorted, expected);
        assert!(ReplayBuffer::with_capacity(2, 0).is_err());
    }

    #[test]
    fn a_side_view_buffer_samples_five_channel_batches() {
        use crate::testutil::random_dataset_of;
        let h = 4;
        let hh = h * h;
        let ds = random_dataset_of(6, ObsView::Side, TaskKind::BlockInBowl, h, 3);
        let buf = ReplayBuffer::from_dataset(&ds, false);
        assert_eq!((buf.view(), buf.channels()), (ObsView::Side, 5));
        let all: Vec<usize> = (0..buf.len()).collect();
        let batch = buf.gather(&all).unwrap();
        batch.check().unwrap();
        assert_eq!(
            (batch.view, batch.channels(), batch.frame_len()),
            (ObsView::Side, 5, 5 * hh)
        );
        assert_eq!(batch.obs.len(), buf.len() * 5 * hh);
        let transitions: Vec<_> = ds.episodes().iter().flat_map(|e| e.transitions()).collect();
        for (b, t) in transitions.iter().enumerate() {
            let row = batch.obs_row(b);
            assert_eq!(&row[..3 * hh], t.obs.rgb.unwrap());
            assert_eq!(&row[3 * hh..4 * hh], t.obs.depth);
            let flag = if t.obs.holding { 1.0 } else { 0.0 };
            assert!(row[4 * hh..].iter().all(|&v| v == flag));
            assert_eq!(&batch.next_obs_row(b)[..3 * hh], t.next_obs.rgb.unwrap());
        }
        // A sample is the gathered rows of its indices.
        let idx = Sampler::new(2).indices(buf.len(), 5).unwrap();
        assert_eq!(
            Sampler::new(2).sample(&buf, 5).unwrap(),
            buf.gather(&idx).unwrap()
        );

        // A bounded side buffer overwrites colour with the rest.
        let mut bounded = ReplayBuffer::for_view(ObsView::Side, h).bounded(2).unwrap();
        for t in &transitions {
            bounded.push(t, true).unwrap();
        }
        let n = transitions.len();
        let mut kept: Vec<_> = (0..2).map(|i| bounded.get(i).0).collect();
        kept.sort_by(|x, y| x.obs.depth[0].total_cmp(&y.obs.depth[0]));
        let mut last: Vec<_> = transitions[n - 2..].to_vec();
        last.sort_by(|x, y| x.obs.depth[0].total_cmp(&y.obs.depth[0]));
        assert_eq!(kept, last);
        assert!(ReplayBuffer::for_view(ObsView::Side, h).bounded(0).is_err());
        assert!(
            buf.clone()
                .bounded(3)
                .unwrap_err()
                .to_string()
                .contains("bound it while empty")
        );

        // Frames of the other view, or out of the camera's range, are refused.
        let mut side = ReplayBuffer::for_view(ObsView::Side, h);
        let depth = [0.1f32; 16];
        let top_t = Transition {
            obs: Frame::top_down(&depth, false),
            next_obs: Frame::top_down(&depth, false),
            ..transitions[0]
        };
        let err = side.push(&top_t, false).unwrap_err().to_string();
        assert!(
            err.contains("transition obs is a top-down frame, the buffer holds side frames"),
            "{err}"
        );
        let rgb = [2.0f32; 48];
        let bad = Transition {
            next_obs: Frame::side(&rgb, transitions[0].obs.depth, false),
            ..transitions[0]
        };
        let err = side.push(&bad, false).unwrap_err().to_string();
        assert!(
            err.contains("transition next_obs: channel r pixel (0, 0) is 2"),
            "{err}"
        );
        let top_ep = crate::testutil::random_dataset(6, TaskKind::BlockInBowl, h, 1)
            .into_parts()
            .1;
        let err = side
            .push_episode(&top_ep[0], false)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("episode of top-down observations pushed into a buffer of side"),
            "{err}"
        );
        assert!(side.is_empty());
    }

    #[test]
    fn push_rejects_bad_transitions() {
        let mut buf = ReplayBuffer::new(2);
        let depth = [0.1f32; 4];
        let wrong = [0.1f32; 3];
        let good = Transition {
            obs: Frame {
                depth: &depth,
                holding: false,
                rgb: None,
            },
            action: [0.0; 5],
            reward: 0.0,
            next_obs: Frame {
                depth: &depth,
                holding: true,
                rgb: None,
            },
            terminated: false,
            truncated: false,
        };
        buf.push(&good, false).unwrap();
        let bad = Transition {
            next_obs: Frame {
                depth: &wrong,
                holding: true,
                rgb: None,
            },
            ..good
        };
        assert!(
            buf.push(&bad, false)
                .unwrap_err()
                .to_string()
                .contains("next_obs has 3 depth values")
        );
        let bad = Transition {
            action: [0.0, 2.0, 0.0, 0.0, 0.0],
            ..good
        };
        assert!(buf.push(&bad, false).is_err());
        assert!(buf.gather(&[1]).is_err());
        let ep = random_dataset(4, TaskKind::BlockInBowl, 3, 1)
            .into_parts()
            .1
            .remove(0);
        assert!(buf.push_episode(&ep, false).is_err());
    }
}
