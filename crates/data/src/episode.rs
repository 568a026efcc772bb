//! Episodes as recorded: T + 1 observations, T actions and per-step outcomes,
//! plus the metadata a dataset carries about how it was made.
//!
//! An [`Episode`] can only be built through validation ([`Episode::from_parts`]
//! or [`EpisodeBuilder`]), so every episode in memory satisfies the invariants
//! the buffer and the agents rely on: consistent lengths, finite in-range
//! values, and exactly one ending transition (the last).

use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};

/// Components of an action: `(p, dx, dy, dz, dθ)` in network space `[-1, 1]`.
pub const ACTION_DIM: usize = 5;
/// Channels of an observation: depth and the tiled holding flag.
pub const OBS_CHANNELS: usize = 2;
/// Largest depth value an observation can hold, in metres: the simulator's
/// renderer clips depth to `[0, DEPTH_MAX]` (SPEC §2).
pub const DEPTH_MAX: f32 = equirl_sim::render::MAX_DEPTH;
/// Discount used for the returns datasets report (SPEC §2).
pub const GAMMA: f64 = 0.99;

/// One observation seen through an episode or a buffer: the depth channel
/// (`H × H`, row-major, metres) and the holding flag that fills channel 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame<'a> {
    /// Depth image, `H·H` values, row 0 at the top (docs/conventions.md).
    pub depth: &'a [f32],
    /// Whether the gripper holds an object.
    pub holding: bool,
}

impl<'a> From<&'a equirl_sim::Observation> for Frame<'a> {
    /// Views a simulator observation (its depth and holding flag) without copying.
    fn from(obs: &'a equirl_sim::Observation) -> Self {
        Self {
            depth: &obs.depth,
            holding: obs.holding,
        }
    }
}

/// Why an episode was cut short without success.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Truncation {
    /// The environment's step limit ended the episode.
    TimeLimit,
    /// The recording stopped because the dataset reached its transition
    /// budget (SPEC §5: "M transitions"); the episode would have continued.
    /// Its last transition is marked truncated, so it bootstraps like a
    /// time-limit cut and never counts as a success.
    Budget,
}

/// One step of an episode, borrowed from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition<'a> {
    /// Observation before the action.
    pub obs: Frame<'a>,
    /// Action taken, network space.
    pub action: [f32; ACTION_DIM],
    /// Reward received.
    pub reward: f32,
    /// Observation after the action (the final observation for the last step).
    pub next_obs: Frame<'a>,
    /// The task ended (success): do not bootstrap through this transition.
    pub terminated: bool,
    /// The episode was cut (time limit or budget): bootstrap through it.
    pub truncated: bool,
}

/// The raw arrays of an episode, as a reader or a collector produces them,
/// before validation turns them into an [`Episode`].
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeParts {
    /// Observation side length H.
    pub obs_size: usize,
    /// `(T + 1) · H · H` depth values.
    pub depth: Vec<f32>,
    /// `T + 1` holding flags.
    pub holding: Vec<bool>,
    /// `T` actions.
    pub actions: Vec<[f32; ACTION_DIM]>,
    /// `T` rewards.
    pub rewards: Vec<f32>,
    /// `T` termination flags (only the last may be set).
    pub terminations: Vec<bool>,
    /// `T` truncation flags (only the last may be set).
    pub truncations: Vec<bool>,
    /// Seed the environment was reset with, if known.
    pub seed: Option<u64>,
    /// Why the episode was truncated; `Some` exactly when the last
    /// transition is truncated.
    pub truncation: Option<Truncation>,
}

/// A validated episode: `T ≥ 1` transitions, `T + 1` observations.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    parts: EpisodeParts,
}

impl Episode {
    /// Validates `parts` and wraps them.
    ///
    /// # Errors
    /// [`DataError::Episode`] naming the first broken invariant: lengths that
    /// disagree with `T`, depth outside `[0, DEPTH_MAX]`, actions outside
    /// `[-1, 1]`, non-finite rewards, an ending flag before the last step, a
    /// last step that neither terminates nor truncates, or a truncation cause
    /// that disagrees with the flags.
    pub fn from_parts(parts: EpisodeParts) -> Result<Self> {
        validate_parts(&parts).map_err(DataError::Episode)?;
        Ok(Self { parts })
    }

    /// Wraps `parts` without validation, so tests can write what a foreign
    /// writer might.
    #[cfg(test)]
    pub(crate) fn from_parts_unchecked(parts: EpisodeParts) -> Self {
        Self { parts }
    }

    /// Starts recording an episode from its first observation.
    ///
    /// # Errors
    /// [`DataError::Episode`] if `depth` is not `obs_size²` in-range values.
    pub fn builder(obs_size: usize, depth: &[f32], holding: bool) -> Result<EpisodeBuilder> {
        if obs_size == 0 {
            return Err(DataError::Episode(
                "observation size must be at least 1 px".into(),
            ));
        }
        check_frame(obs_size, depth, 0).map_err(DataError::Episode)?;
        Ok(EpisodeBuilder {
            parts: EpisodeParts {
                obs_size,
                depth: depth.to_vec(),
                holding: vec![holding],
                actions: Vec::new(),
                rewards: Vec::new(),
                terminations: Vec::new(),
                truncations: Vec::new(),
                seed: None,
                truncation: None,
            },
        })
    }

    /// The arrays behind the episode.
    pub fn parts(&self) -> &EpisodeParts {
        &self.parts
    }

    /// Gives the arrays back.
    pub fn into_parts(self) -> EpisodeParts {
        self.parts
    }

    /// Number of transitions T.
    pub fn len(&self) -> usize {
        self.parts.actions.len()
    }

    /// Always false: a valid episode has at least one transition. Present so
    /// `len` has its usual companion.
    pub fn is_empty(&self) -> bool {
        self.parts.actions.is_empty()
    }

    /// Observation side length H.
    pub fn obs_size(&self) -> usize {
        self.parts.obs_size
    }

    /// Seed the environment was reset with, if recorded.
    pub fn seed(&self) -> Option<u64> {
        self.parts.seed
    }

    /// Why the episode was truncated, if it was.
    pub fn truncation(&self) -> Option<Truncation> {
        self.parts.truncation
    }

    /// Observation `t` (`0 ≤ t ≤ T`).
    ///
    /// # Panics
    /// If `t > T`.
    pub fn frame(&self, t: usize) -> Frame<'_> {
        let hh = self.parts.obs_size * self.parts.obs_size;
        Frame {
            depth: &self.parts.depth[t * hh..(t + 1) * hh],
            holding: self.parts.holding[t],
        }
    }

    /// Transition `t` (`0 ≤ t < T`).
    ///
    /// # Panics
    /// If `t ≥ T`.
    pub fn transition(&self, t: usize) -> Transition<'_> {
        Transition {
            obs: self.frame(t),
            action: self.parts.actions[t],
            reward: self.parts.rewards[t],
            next_obs: self.frame(t + 1),
            terminated: self.parts.terminations[t],
            truncated: self.parts.truncations[t],
        }
    }

    /// All transitions in order.
    pub fn transitions(&self) -> impl ExactSizeIterator<Item = Transition<'_>> + '_ {
        (0..self.len()).map(|t| self.transition(t))
    }

    /// Whether the episode ended in success (its last step terminated).
    pub fn is_success(&self) -> bool {
        self.parts.terminations.last().copied().unwrap_or(false)
    }

    /// `Σ_t γ^t r_t`; with the sparse reward a success at step T scores γ^(T−1).
    pub fn discounted_return(&self, gamma: f64) -> f64 {
        discounted_return(&self.parts.rewards, gamma)
    }

    /// `Σ_t r_t`.
    pub fn undiscounted_return(&self) -> f64 {
        self.parts.rewards.iter().map(|&r| f64::from(r)).sum()
    }
}

/// `Σ_t γ^t r_t` over a reward sequence.
pub fn discounted_return(rewards: &[f32], gamma: f64) -> f64 {
    let mut discount = 1.0;
    let mut total = 0.0;
    for &r in rewards {
        total += discount * f64::from(r);
        discount *= gamma;
    }
    total
}

/// Records an episode step by step; [`EpisodeBuilder::finish`] validates it.
#[derive(Debug, Clone)]
pub struct EpisodeBuilder {
    parts: EpisodeParts,
}

impl EpisodeBuilder {
    /// Appends one step: the action taken, its outcome and the observation
    /// that followed.
    ///
    /// # Errors
    /// [`DataError::Episode`] if the next observation has the wrong size or
    /// out-of-range values, or the action is outside `[-1, 1]`.
    pub fn push(
        &mut self,
        action: [f32; ACTION_DIM],
        reward: f32,
        terminated: bool,
        truncated: bool,
        next_depth: &[f32],
        next_holding: bool,
    ) -> Result<()> {
        let t = self.parts.actions.len();
        check_action(&action, t).map_err(DataError::Episode)?;
        check_frame(self.parts.obs_size, next_depth, t + 1).map_err(DataError::Episode)?;
        self.parts.actions.push(action);
        self.parts.rewards.push(reward);
        self.parts.terminations.push(terminated);
        self.parts.truncations.push(truncated);
        self.parts.depth.extend_from_slice(next_depth);
        self.parts.holding.push(next_holding);
        Ok(())
    }

    /// Number of steps recorded so far.
    pub fn len(&self) -> usize {
        self.parts.actions.len()
    }

    /// Whether no step has been recorded yet.
    pub fn is_empty(&self) -> bool {
        self.parts.actions.is_empty()
    }

    /// Finishes an episode that ended by itself (its last step terminated or
    /// truncated by the time limit).
    ///
    /// # Errors
    /// [`DataError::Episode`] if the episode breaks an invariant (no step,
    /// an ending flag before the last step, a last step that does not end it).
    pub fn finish(mut self, seed: Option<u64>) -> Result<Episode> {
        self.parts.seed = seed;
        self.parts.truncation = match self.parts.truncations.last() {
            Some(true) => Some(Truncation::TimeLimit),
            _ => None,
        };
        Episode::from_parts(self.parts)
    }

    /// Finishes an episode that the recording cut because the dataset's
    /// transition budget was reached: the last step is marked truncated
    /// (cause [`Truncation::Budget`]) unless it already ended the episode by
    /// itself, in which case this is [`EpisodeBuilder::finish`].
    ///
    /// # Errors
    /// As [`EpisodeBuilder::finish`].
    pub fn cut(mut self, seed: Option<u64>) -> Result<Episode> {
        let ended = self.parts.terminations.last() == Some(&true)
            || self.parts.truncations.last() == Some(&true);
        if ended || self.parts.actions.is_empty() {
            return self.finish(seed);
        }
        if let Some(last) = self.parts.truncations.last_mut() {
            *last = true;
        }
        self.parts.seed = seed;
        self.parts.truncation = Some(Truncation::Budget);
        Episode::from_parts(self.parts)
    }
}

fn check_frame(obs_size: usize, depth: &[f32], t: usize) -> Result<(), String> {
    let hh = obs_size * obs_size;
    if depth.len() != hh {
        return Err(format!(
            "observation {t} has {} depth values, expected {obs_size}×{obs_size} = {hh}",
            depth.len()
        ));
    }
    check_depth_values(depth).map_err(|(i, v)| {
        format!(
            "observation {t} pixel ({}, {}) has depth {v}, expected a finite value in [0, {DEPTH_MAX}]",
            i / obs_size,
            i % obs_size
        )
    })
}

/// First depth value outside `[0, DEPTH_MAX]` (or non-finite), as (index, value).
pub(crate) fn check_depth_values(depth: &[f32]) -> Result<(), (usize, f32)> {
    // `!(0 ≤ v ≤ max)` also catches NaN.
    match depth
        .iter()
        .position(|&v| !((0.0..=DEPTH_MAX).contains(&v)))
    {
        Some(i) => Err((i, depth[i])),
        None => Ok(()),
    }
}

fn check_action(action: &[f32; ACTION_DIM], t: usize) -> Result<(), String> {
    match action.iter().position(|&v| !((-1.0..=1.0).contains(&v))) {
        Some(i) => Err(format!(
            "action {t} component {i} is {}, expected a finite value in [-1, 1]",
            action[i]
        )),
        None => Ok(()),
    }
}

fn validate_parts(p: &EpisodeParts) -> Result<(), String> {
    if p.obs_size == 0 {
        return Err("observation size must be at least 1 px".into());
    }
    let t_len = p.actions.len();
    if t_len == 0 {
        return Err("an episode needs at least one transition".into());
    }
    let hh = p.obs_size * p.obs_size;
    let expect = |what: &str, found: usize, expected: usize| -> Result<(), String> {
        if found == expected {
            Ok(())
        } else {
            Err(format!(
                "{what} has length {found}, expected {expected} for {t_len} actions"
            ))
        }
    };
    expect("depth", p.depth.len(), (t_len + 1) * hh)?;
    expect("holding", p.holding.len(), t_len + 1)?;
    expect("rewards", p.rewards.len(), t_len)?;
    expect("terminations", p.terminations.len(), t_len)?;
    expect("truncations", p.truncations.len(), t_len)?;
    for (t, chunk) in p.depth.chunks_exact(hh).enumerate() {
        check_frame(p.obs_size, chunk, t)?;
    }
    for (t, a) in p.actions.iter().enumerate() {
        check_action(a, t)?;
    }
    if let Some(t) = p.rewards.iter().position(|r| !r.is_finite()) {
        return Err(format!(
            "reward {t} is {}, expected a finite value",
            p.rewards[t]
        ));
    }
    let last = t_len - 1;
    for t in 0..last {
        if p.terminations[t] || p.truncations[t] {
            return Err(format!(
                "transition {t} of {t_len} ends the episode (terminated {}, truncated {}); only the last may",
                p.terminations[t], p.truncations[t]
            ));
        }
    }
    if !p.terminations[last] && !p.truncations[last] {
        return Err(format!(
            "the last transition ({last}) neither terminates nor truncates the episode"
        ));
    }
    match (p.truncations[last], p.truncation) {
        (true, None) => {
            Err("the last transition is truncated but no truncation cause is recorded".into())
        }
        (false, Some(cause)) => Err(format!(
            "truncation cause {cause:?} is recorded but the last transition is not truncated"
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(h: usize, v: f32) -> Vec<f32> {
        vec![v; h * h]
    }

    fn three_step(h: usize) -> Episode {
        let mut b = Episode::builder(h, &frame(h, 0.1), false).unwrap();
        b.push([0.0; 5], 0.0, false, false, &frame(h, 0.2), false)
            .unwrap();
        b.push(
            [1.0, -1.0, 0.5, 0.0, 0.0],
            0.0,
            false,
            false,
            &frame(h, 0.3),
            true,
        )
        .unwrap();
        b.push([0.0; 5], 1.0, true, false, &frame(h, 0.32), true)
            .unwrap();
        b.finish(Some(7)).unwrap()
    }

    #[test]
    fn builder_records_t_plus_one_observations() {
        let ep = three_step(4);
        assert_eq!(ep.len(), 3);
        assert_eq!(ep.parts().depth.len(), 4 * 16);
        assert_eq!(ep.frame(3).depth, frame(4, 0.32).as_slice());
        assert!(ep.frame(2).holding);
        let tr = ep.transition(1);
        assert_eq!(tr.obs.depth[0], 0.2);
        assert_eq!(tr.next_obs.depth[0], 0.3);
        assert_eq!(tr.action, [1.0, -1.0, 0.5, 0.0, 0.0]);
        assert!(ep.is_success());
        assert_eq!(ep.truncation(), None);
        assert_eq!(ep.seed(), Some(7));
    }

    #[test]
    fn success_at_step_t_scores_gamma_to_t_minus_one() {
        let ep = three_step(2);
        assert!((ep.discounted_return(0.99) - 0.99f64.powi(2)).abs() < 1e-12);
        assert_eq!(ep.undiscounted_return(), 1.0);
    }

    #[test]
    fn rejects_out_of_range_values_with_location() {
        let mut b = Episode::builder(2, &frame(2, 0.1), false).unwrap();
        let mut bad = frame(2, 0.1);
        bad[3] = 0.5;
        let err = b
            .push([0.0; 5], 0.0, true, false, &bad, false)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("observation 1 pixel (1, 1) has depth 0.5"),
            "{err}"
        );
        let mut bad_action = |a: [f32; 5]| {
            b.push(a, 0.0, true, false, &frame(2, 0.1), false)
                .unwrap_err()
                .to_string()
        };
        let err = bad_action([0.0, 0.0, 1.5, 0.0, 0.0]);
        assert!(err.contains("action 0 component 2 is 1.5"), "{err}");
        let err = bad_action([f32::NAN, 0.0, 0.0, 0.0, 0.0]);
        assert!(err.contains("component 0 is NaN"), "{err}");
        assert!(Episode::builder(2, &[0.0; 3], false).is_err());
    }

    #[test]
    fn rejects_bad_endings() {
        let mut b = Episode::builder(1, &[0.0], false).unwrap();
        b.push([0.0; 5], 0.0, false, false, &[0.0], false).unwrap();
        let err = b.clone().finish(None).unwrap_err().to_string();
        assert!(err.contains("neither terminates nor truncates"), "{err}");
        b.push([0.0; 5], 0.0, false, true, &[0.0], false).unwrap();
        let mut parts = b.clone().finish(None).unwrap().into_parts();
        assert_eq!(parts.truncation, Some(Truncation::TimeLimit));
        parts.terminations[0] = true;
        let err = Episode::from_parts(parts.clone()).unwrap_err().to_string();
        assert!(err.contains("transition 0 of 2 ends the episode"), "{err}");
        parts.terminations[0] = false;
        parts.truncation = None;
        assert!(Episode::from_parts(parts.clone()).is_err());
        parts.rewards.pop();
        let err = Episode::from_parts(parts).unwrap_err().to_string();
        assert!(err.contains("rewards has length 1, expected 2"), "{err}");
        assert!(
            Episode::builder(1, &[0.0], false)
                .unwrap()
                .finish(None)
                .is_err()
        );
    }

    #[test]
    fn cut_marks_a_budget_truncation() {
        let mut b = Episode::builder(1, &[0.0], false).unwrap();
        b.push([0.0; 5], 0.0, false, false, &[0.1], false).unwrap();
        let ep = b.clone().cut(Some(3)).unwrap();
        assert_eq!(ep.truncation(), Some(Truncation::Budget));
        assert!(ep.transition(0).truncated && !ep.transition(0).terminated);
        assert!(!ep.is_success());
        // A step that already terminated keeps its own ending.
        let mut b = Episode::builder(1, &[0.0], false).unwrap();
        b.push([0.0; 5], 1.0, true, false, &[0.1], false).unwrap();
        let ep = b.cut(None).unwrap();
        assert_eq!(ep.truncation(), None);
        assert!(ep.is_success());
    }
}
