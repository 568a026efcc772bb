//! Episodes as recorded: T + 1 observations, T actions and per-step outcomes,
//! plus the metadata a dataset carries about how it was made.
//!
//! An [`Episode`] can only be built through validation ([`Episode::from_parts`]
//! or [`EpisodeBuilder`]), so every episode in memory satisfies the invariants
//! the buffer and the agents rely on: consistent lengths, finite in-range
//! values, and exactly one ending transition (the last).
//!
//! An episode is of one [`ObsView`]: top-down frames hold a depth heightmap
//! and the holding flag (2 channels); side-view frames add the camera's
//! colour image (5 channels: R, G, B, depth, holding, as
//! [`equirl_sim::Observation::write_channels`] lays them out). What a value
//! may be depends on the view ([`depth_range`]): top-down depth is clipped
//! to `[0, DEPTH_MAX]`, side-view depth is the distance along the camera's
//! axis, between its near and far planes, and colour lies in `[0, 1]`.

use std::ops::RangeInclusive;

use equirl_sim::ObsView;
use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};

/// Components of an action: `(p, dx, dy, dz, dθ)` in network space `[-1, 1]`.
pub const ACTION_DIM: usize = 5;
/// Channels of a top-down observation: depth and the tiled holding flag
/// (`ObsView::TopDown.channels()`; a side-view one has 5, see
/// [`ObsView::channels`]).
pub const OBS_CHANNELS: usize = 2;
/// Largest depth value a top-down observation can hold, in metres: the
/// simulator's renderer clips depth to `[0, DEPTH_MAX]` (SPEC §2).
pub const DEPTH_MAX: f32 = equirl_sim::render::MAX_DEPTH;
/// Smallest depth of a side-view observation (m): the camera's near plane
/// (nearer surfaces are not drawn).
pub const SIDE_DEPTH_MIN: f32 = equirl_sim::side_view::camera::NEAR;
/// Largest depth of a side-view observation (m): the camera's far plane,
/// also the depth of a pixel that sees nothing.
pub const SIDE_DEPTH_MAX: f32 = equirl_sim::side_view::camera::FAR;
/// Colour planes of a side-view observation (R, G, B).
pub const RGB_CHANNELS: usize = 3;
/// Discount used for the returns datasets report (SPEC §2).
pub const GAMMA: f64 = 0.99;

/// The depth values an observation of `view` may hold (m): `[0, DEPTH_MAX]`
/// top-down, `[SIDE_DEPTH_MIN, SIDE_DEPTH_MAX]` (near to far plane) in the
/// side view.
pub fn depth_range(view: ObsView) -> RangeInclusive<f32> {
    match view {
        ObsView::TopDown => 0.0..=DEPTH_MAX,
        ObsView::Side => SIDE_DEPTH_MIN..=SIDE_DEPTH_MAX,
    }
}

/// One observation seen through an episode or a buffer: the depth channel
/// (`H × H`, row-major, metres), the holding flag that fills the last
/// channel and, in the side view, the colour image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame<'a> {
    /// Depth image, `H·H` values, row 0 at the top (docs/conventions.md).
    /// Top-down: metres below the camera plane; side: metres along the
    /// camera's optical axis.
    pub depth: &'a [f32],
    /// Whether the gripper holds an object.
    pub holding: bool,
    /// Side view only: colour, `3·H·H` values in `[0, 1]`, channel-major
    /// (all of R, then G, then B), each plane laid out as `depth`; `None` in
    /// the top-down view.
    pub rgb: Option<&'a [f32]>,
}

impl<'a> Frame<'a> {
    /// A top-down frame: depth and the holding flag.
    pub fn top_down(depth: &'a [f32], holding: bool) -> Self {
        Self {
            depth,
            holding,
            rgb: None,
        }
    }

    /// A side-view frame: colour (`3·H·H`, channel-major), depth and the holding flag.
    pub fn side(rgb: &'a [f32], depth: &'a [f32], holding: bool) -> Self {
        Self {
            depth,
            holding,
            rgb: Some(rgb),
        }
    }

    /// The view this frame is of: side if it carries colour.
    pub fn view(&self) -> ObsView {
        if self.rgb.is_some() {
            ObsView::Side
        } else {
            ObsView::TopDown
        }
    }

    /// Channels of [`Frame::extend_channels`]: 2 top-down, 5 side.
    pub fn channels(&self) -> usize {
        self.view().channels()
    }

    /// Appends the `C × H × H` network input, exactly as
    /// [`equirl_sim::Observation::write_channels`] lays it out: top-down
    /// depth then the holding flag (0.0 or 1.0) tiled; side R, G, B, depth,
    /// holding. `H·H` is taken from `depth`.
    pub fn extend_channels(&self, out: &mut Vec<f32>) {
        if let Some(rgb) = self.rgb {
            out.extend_from_slice(rgb);
        }
        out.extend_from_slice(self.depth);
        out.extend(std::iter::repeat_n(
            if self.holding { 1.0 } else { 0.0 },
            self.depth.len(),
        ));
    }
}

impl<'a> From<&'a equirl_sim::Observation> for Frame<'a> {
    /// Views a simulator observation (its depth, holding flag and, in the
    /// side view, colour) without copying.
    fn from(obs: &'a equirl_sim::Observation) -> Self {
        Self {
            depth: &obs.depth,
            holding: obs.holding,
            rgb: obs.rgb.as_deref(),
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
    /// The camera the observations come from.
    pub view: ObsView,
    /// `(T + 1) · H · H` depth values.
    pub depth: Vec<f32>,
    /// Side view: `(T + 1) · 3 · H · H` colour values, each frame's R, G and
    /// B planes in turn; empty in the top-down view.
    pub rgb: Vec<f32>,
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
    /// disagree with `T` (colour present in a top-down episode or missing in
    /// a side-view one included), depth outside the view's [`depth_range`],
    /// colour outside `[0, 1]`, actions outside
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

    /// Starts recording a top-down episode from its first observation
    /// ([`Episode::builder_from`] with [`Frame::top_down`]).
    ///
    /// # Errors
    /// [`DataError::Episode`] if `depth` is not `obs_size²` in-range values.
    pub fn builder(obs_size: usize, depth: &[f32], holding: bool) -> Result<EpisodeBuilder> {
        Self::builder_from(obs_size, Frame::top_down(depth, holding))
    }

    /// Starts recording an episode from its first observation, whose view
    /// (colour or not) every later observation must share.
    ///
    /// # Errors
    /// [`DataError::Episode`] if the frame does not hold `obs_size²` depth
    /// values (and `3·obs_size²` colour values in the side view) in range.
    pub fn builder_from(obs_size: usize, first: Frame<'_>) -> Result<EpisodeBuilder> {
        if obs_size == 0 {
            return Err(DataError::Episode(
                "observation size must be at least 1 px".into(),
            ));
        }
        let view = first.view();
        check_frame(view, obs_size, first, 0).map_err(DataError::Episode)?;
        Ok(EpisodeBuilder {
            parts: EpisodeParts {
                obs_size,
                view,
                depth: first.depth.to_vec(),
                rgb: first.rgb.unwrap_or_default().to_vec(),
                holding: vec![first.holding],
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

    /// The camera the observations come from.
    pub fn view(&self) -> ObsView {
        self.parts.view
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
        let colour = RGB_CHANNELS * hh;
        Frame {
            depth: &self.parts.depth[t * hh..(t + 1) * hh],
            holding: self.parts.holding[t],
            rgb: match self.parts.view {
                ObsView::TopDown => None,
                ObsView::Side => Some(&self.parts.rgb[t * colour..(t + 1) * colour]),
            },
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
    /// Appends one step of a top-down episode: the action taken, its
    /// outcome and the observation that followed ([`EpisodeBuilder::push_frame`]
    /// with [`Frame::top_down`]).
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
        self.push_frame(
            action,
            reward,
            terminated,
            truncated,
            Frame::top_down(next_depth, next_holding),
        )
    }

    /// Appends one step: the action taken, its outcome and the observation
    /// that followed, of the episode's view.
    ///
    /// # Errors
    /// [`DataError::Episode`] if the next observation is of another view, has
    /// the wrong size or out-of-range values, or the action is outside `[-1, 1]`.
    pub fn push_frame(
        &mut self,
        action: [f32; ACTION_DIM],
        reward: f32,
        terminated: bool,
        truncated: bool,
        next: Frame<'_>,
    ) -> Result<()> {
        let t = self.parts.actions.len();
        check_action(&action, t).map_err(DataError::Episode)?;
        check_frame(self.parts.view, self.parts.obs_size, next, t + 1)
            .map_err(DataError::Episode)?;
        self.parts.actions.push(action);
        self.parts.rewards.push(reward);
        self.parts.terminations.push(terminated);
        self.parts.truncations.push(truncated);
        self.parts.depth.extend_from_slice(next.depth);
        self.parts
            .rgb
            .extend_from_slice(next.rgb.unwrap_or_default());
        self.parts.holding.push(next.holding);
        Ok(())
    }

    /// The view of the episode being recorded.
    pub fn view(&self) -> ObsView {
        self.parts.view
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

/// Checks one observation `t` of an episode of `view`: its view, sizes and
/// values; the message names the observation, the pixel, the value found and
/// the range expected.
pub(crate) fn check_frame(
    view: ObsView,
    obs_size: usize,
    frame: Frame<'_>,
    t: usize,
) -> Result<(), String> {
    if frame.view() != view {
        return Err(format!(
            "observation {t} is a {} frame ({} channels), but the episode is of the {view} view \
             ({} channels)",
            frame.view(),
            frame.channels(),
            view.channels()
        ));
    }
    let hh = obs_size * obs_size;
    if frame.depth.len() != hh {
        return Err(format!(
            "observation {t} has {} depth values, expected {obs_size}×{obs_size} = {hh}",
            frame.depth.len()
        ));
    }
    let pixel = |i: usize| (i % hh / obs_size, i % obs_size);
    if let Err((i, v)) = check_depth_values(view, frame.depth) {
        let (r, c) = pixel(i);
        let range = depth_range(view);
        let what = match view {
            ObsView::TopDown => "",
            ObsView::Side => " (side view: metres along the camera axis, near to far plane)",
        };
        return Err(format!(
            "observation {t} pixel ({r}, {c}) has depth {v}, expected a finite value in [{}, {}]{what}",
            range.start(),
            range.end()
        ));
    }
    if let Some(rgb) = frame.rgb {
        if rgb.len() != RGB_CHANNELS * hh {
            return Err(format!(
                "observation {t} has {} colour values, expected {RGB_CHANNELS}×{obs_size}×{obs_size} = {}",
                rgb.len(),
                RGB_CHANNELS * hh
            ));
        }
        if let Some(i) = rgb.iter().position(|v| !(0.0..=1.0).contains(v)) {
            let (r, c) = pixel(i);
            return Err(format!(
                "observation {t} channel {} pixel ({r}, {c}) is {}, expected a finite colour value in [0, 1]",
                ObsView::Side.channel_names()[i / hh],
                rgb[i]
            ));
        }
    }
    Ok(())
}

/// First depth value outside `view`'s [`depth_range`] (or non-finite), as (index, value).
fn check_depth_values(view: ObsView, depth: &[f32]) -> Result<(), (usize, f32)> {
    let range = depth_range(view);
    // `!(lo ≤ v ≤ hi)` also catches NaN.
    match depth.iter().position(|v| !range.contains(v)) {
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
    let colour = match p.view {
        ObsView::TopDown => 0,
        ObsView::Side => RGB_CHANNELS * hh,
    };
    if p.rgb.len() != (t_len + 1) * colour {
        return Err(format!(
            "rgb has length {}, expected {} for {t_len} actions of the {} view",
            p.rgb.len(),
            (t_len + 1) * colour,
            p.view
        ));
    }
    expect("holding", p.holding.len(), t_len + 1)?;
    expect("rewards", p.rewards.len(), t_len)?;
    expect("terminations", p.terminations.len(), t_len)?;
    expect("truncations", p.truncations.len(), t_len)?;
    for t in 0..=t_len {
        let frame = Frame {
            depth: &p.depth[t * hh..(t + 1) * hh],
            holding: p.holding[t],
            rgb: (colour > 0).then(|| &p.rgb[t * colour..(t + 1) * colour]),
        };
        check_frame(p.view, p.obs_size, frame, t)?;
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

    /// A side-view frame of side `h`: colour `c`, depth `d`.
    fn side(h: usize, c: f32, d: f32) -> (Vec<f32>, Vec<f32>) {
        (vec![c; 3 * h * h], vec![d; h * h])
    }

    #[test]
    fn side_view_frames_carry_colour_and_unclipped_depth() {
        let h = 3;
        let (rgb0, d0) = side(h, 0.2, 0.8);
        let (rgb1, d1) = side(h, 1.0, SIDE_DEPTH_MAX);
        let mut b = Episode::builder_from(h, Frame::side(&rgb0, &d0, false)).unwrap();
        assert_eq!(b.view(), ObsView::Side);
        // Depth 0.8 m and the far plane: far outside the top-down [0, 0.32].
        b.push_frame([0.0; 5], 1.0, true, false, Frame::side(&rgb1, &d1, true))
            .unwrap();
        let ep = b.finish(None).unwrap();
        assert_eq!(ep.view(), ObsView::Side);
        assert_eq!(ep.parts().rgb.len(), 2 * 3 * h * h);
        let f = ep.frame(1);
        assert_eq!(f.rgb, Some(rgb1.as_slice()));
        assert_eq!(f.depth, d1.as_slice());
        assert_eq!((f.view(), f.channels()), (ObsView::Side, 5));
        // The network layout of the simulator: R, G, B, depth, holding.
        let obs = equirl_sim::Observation {
            size: h,
            depth: d1.clone(),
            holding: true,
            rgb: Some(rgb1.clone()),
        };
        let mut channels = Vec::new();
        f.extend_channels(&mut channels);
        assert_eq!(channels, obs.to_channels());
        assert_eq!(Frame::from(&obs), f);
        // A top-down frame keeps its two channels.
        let mut top = Vec::new();
        three_step(2).frame(2).extend_channels(&mut top);
        assert_eq!(top, [0.3, 0.3, 0.3, 0.3, 1.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn side_view_values_are_checked_against_the_camera() {
        let h = 2;
        let (rgb, d) = side(h, 0.5, 1.0);
        let mut b = Episode::builder_from(h, Frame::side(&rgb, &d, false)).unwrap();
        let mut push = |rgb: &[f32], depth: &[f32]| {
            b.push_frame([0.0; 5], 0.0, true, false, Frame::side(rgb, depth, false))
                .unwrap_err()
                .to_string()
        };
        let mut near = d.clone();
        near[2] = 0.05;
        let err = push(&rgb, &near);
        assert!(
            err.contains(
                "observation 1 pixel (1, 0) has depth 0.05, expected a finite value in [0.1, 3]"
            ) && err.contains("side view"),
            "{err}"
        );
        let mut far = d.clone();
        far[1] = f32::INFINITY;
        assert!(push(&rgb, &far).contains("pixel (0, 1) has depth inf"));
        let mut bright = rgb.clone();
        bright[h * h + 3] = 1.5; // G plane, pixel (1, 1)
        let err = push(&bright, &d);
        assert!(
            err.contains("observation 1 channel g pixel (1, 1) is 1.5, expected a finite colour value in [0, 1]"),
            "{err}"
        );
        let err = push(&rgb[1..], &d);
        assert!(
            err.contains("11 colour values, expected 3×2×2 = 12"),
            "{err}"
        );
        // A top-down frame in a side-view episode, and the other way round.
        let err = b
            .push([0.0; 5], 0.0, true, false, &[0.1; 4], false)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("observation 1 is a top-down frame (2 channels), but the episode is of the side view (5 channels)"),
            "{err}"
        );
        let mut top = Episode::builder(h, &[0.1; 4], false).unwrap();
        let err = top
            .push_frame([0.0; 5], 0.0, true, false, Frame::side(&rgb, &d, false))
            .unwrap_err()
            .to_string();
        assert!(err.contains("is a side frame"), "{err}");
        // Parts: colour must match the view.
        b.push_frame([0.0; 5], 1.0, true, false, Frame::side(&rgb, &d, true))
            .unwrap();
        let mut parts = b.finish(None).unwrap().into_parts();
        parts.rgb.pop();
        let err = Episode::from_parts(parts.clone()).unwrap_err().to_string();
        assert!(
            err.contains("rgb has length 23, expected 24 for 1 actions of the side view"),
            "{err}"
        );
        parts.rgb.clear();
        parts.view = ObsView::TopDown;
        // Top-down again: side-view depths of 1 m are now out of range.
        let err = Episode::from_parts(parts).unwrap_err().to_string();
        assert!(
            err.contains("has depth 1, expected a finite value in [0, 0.32]"),
            "{err}"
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
