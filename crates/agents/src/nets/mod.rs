//! The networks the algorithms use: actor, critic and value.
//!
//! Each network is a `#[derive(Module)]` enum over its implementations, so
//! an algorithm holds an [`Actor`], a [`Critic`] and a [`Value`] and never
//! knows which kind it has: the paper's ablations (equivariant actor + CNN
//! critic and the reverse) are configurations, not code. Each enum has an
//! `Equivariant` variant (steerable C_N or D_N networks built on
//! `equirl-nn`, see [`equi`]; `nets.group` and `nets.group_order` pick the
//! group) and a `Cnn` variant (the baselines, see [`cnn`]) with the same
//! methods; `nets.{actor,critic,value}` picks one per network.
//!
//! # Interfaces
//!
//! - Actor: `forward(obs [B, C, H, H]) -> ActorOutput { mean [B, 5], log_std [B, 5] }`
//!   in network action order (p, dx, dy, dz, dθ), (dx, dy) in the world frame
//!   (the equivariant nets turn it into and out of the image's frame,
//!   [`PlaneFrame`]). The SAC/CQL actor predicts
//!   the log-std from the state; the IQL/BC actor has a learnable
//!   state-independent log-std ([`ActorStd`]).
//! - Critic (twin heads sharing one encoder): `encode(obs) -> CriticFeatures`
//!   and `q_from_features(&features, actions [B·K, 5]) -> (q1, q2)` scoring K
//!   actions per state, so CQL runs the encoder once per state for all of
//!   its 1 + 30 actions.
//! - Value: `forward(obs) -> [B]`.
//!
//! The observation has C = [`NetShape::in_channels`] channels: 2 for the
//! top-down view (depth, holding flag), 5 for the side view (R, G, B, depth,
//! holding flag); each enters the equivariant nets as a trivial field.
//!
//! # Encoder shape rule (both kinds)
//!
//! At H = 128 the encoder is four (conv k3 p1, ReLU, max-pool 2) stages
//! (128 → 8), then conv k3 p1 + ReLU (8), conv k3 p0 + ReLU + pool (6 → 3) and
//! conv k3 p0 + ReLU (→ 1 × 1). For H = 8·2^s with s < 4 the *first* 4 − s
//! pooled stages are dropped (the narrowest ones), so the map still ends at
//! 1 × 1 and the wide, parameter-heavy layers are unchanged; the first kept
//! stage takes the C input channels. [`encoder_layout`] implements the rule
//! for any width ladder, so the equivariant encoder (widths in regular
//! fields: n/8, n/4, n/2, n, 2n, n, n) and the CNN (n/4, n/2, n, 2n, 4n, 4n,
//! 2n channels) follow it identically.

pub mod check;
pub mod cnn;
pub mod equi;
pub mod flops;
pub mod frame;
pub(crate) mod init;
pub mod latent;

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use equirl_nn::Group;

use crate::config::{NetKind, NetsConfig, RunConfig};
use crate::error::AgentError;
use crate::rng::AgentRng;

pub use cnn::{CnnActor, CnnCritic, CnnEncoder, CnnValue, QHead};
pub use equi::{EquiActor, EquiCritic, EquiEncoder, EquiQHead, EquiValue};
pub use frame::PlaneFrame;

/// Number of action components (p, dx, dy, dz, dθ).
pub const ACTION_DIM: usize = 5;

/// Number of channels of the top-down observation (depth, holding flag),
/// which [`NetShape::new`] gives the networks.
pub const OBS_CHANNELS: usize = 2;

/// Number of pooled (conv, pool) stages for an observation side `h`:
/// `Some(s)` when `h = 8·2^s` with `s ≤ 4`, else `None`.
pub fn pooled_stages(h: usize) -> Option<usize> {
    (0..=4).find(|&s| h == 8 << s)
}

/// One convolution of an encoder: k3, `padding` 1 or 0, optionally followed by max-pool 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvSpec {
    /// Input width (channels or fields).
    pub in_width: usize,
    /// Output width (channels or fields).
    pub out_width: usize,
    /// Zero padding of the 3 × 3 convolution.
    pub padding: usize,
    /// Whether a 2 × 2 max-pool follows the ReLU.
    pub pool: bool,
}

/// The encoder's layers for observation side `h`, input width `in_width` and
/// the H = 128 width ladder `widths` (see the module docs for the rule).
pub fn encoder_layout(
    h: usize,
    in_width: usize,
    widths: [usize; 7],
) -> Result<Vec<ConvSpec>, AgentError> {
    let stages = pooled_stages(h).ok_or_else(|| AgentError::Shape {
        what: "observation side".into(),
        expected: "8·2^s pixels with s ≤ 4".into(),
        got: h.to_string(),
    })?;
    if in_width == 0 {
        return Err(AgentError::Shape {
            what: "observation channels".into(),
            expected: "at least 1".into(),
            got: "0".into(),
        });
    }
    let mut specs = Vec::with_capacity(3 + stages);
    let mut prev = in_width;
    let mut push = |out: usize, padding: usize, pool: bool| {
        specs.push(ConvSpec {
            in_width: prev,
            out_width: out,
            padding,
            pool,
        });
        prev = out;
    };
    for &w in &widths[4 - stages..4] {
        push(w, 1, true);
    }
    push(widths[4], 1, false);
    push(widths[5], 0, true);
    push(widths[6], 0, false);
    Ok(specs)
}

/// The CNN encoder's channel ladder for width `n`: n/4, n/2, n, 2n, 4n, 4n, 2n
/// (SPEC §3's 16-32-64-128-256-256-128 at n = 64).
pub fn cnn_widths(n: usize) -> [usize; 7] {
    [n / 4, n / 2, n, 2 * n, 4 * n, 4 * n, 2 * n]
}

/// How an actor represents its standard deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ActorStd {
    /// Predicted from the state alongside the mean (SAC / CQL).
    StateDependent,
    /// One learnable log-std per action component, independent of the state
    /// (IQL, BC), initialised to the given value (paper: −1).
    Learned {
        /// Initial log-std.
        init: f64,
    },
}

/// What an actor predicts for a batch of states.
#[derive(Debug, Clone)]
pub struct ActorOutput {
    /// Pre-tanh means, `[B, 5]`.
    pub mean: Tensor<2>,
    /// Log-stds before clamping, `[B, 5]`.
    pub log_std: Tensor<2>,
}

/// A critic's per-state encoding, to be scored against one or many actions.
///
/// A plain `[B, F]` tensor: the equivariant critic's 1 × 1 map of n regular
/// fields flattens to `[B, n·|G|]` (the critic that made it knows the field
/// type), so both kinds share this type.
#[derive(Debug, Clone)]
pub struct CriticFeatures {
    /// `[B, F]`.
    pub tensor: Tensor<2>,
}

impl CriticFeatures {
    /// The same features cut from the autodiff graph (for losses that must not
    /// train the encoder, like the CQL actor loss).
    pub fn detach(&self) -> Self {
        Self {
            tensor: self.tensor.clone().detach(),
        }
    }

    /// Number of states B.
    pub fn batch(&self) -> usize {
        self.tensor.dims()[0]
    }
}

/// Row `b·K + k` of the result is state b's features followed by action row
/// `b·K + k`: the input of a critic head scoring K actions per state.
///
/// # Shapes
/// - features: `[B, F]`, actions: `[B·K, 5]`
/// - output: `[B·K, F + 5]`
///
/// # Panics
/// If the number of action rows is not a multiple of B.
pub(crate) fn features_with_actions(features: &CriticFeatures, actions: Tensor<2>) -> Tensor<2> {
    let [b, f] = features.tensor.dims();
    let [rows, a] = actions.dims();
    assert!(
        a == ACTION_DIM && b > 0 && rows % b == 0,
        "q_from_features: actions must be [B·K, {ACTION_DIM}] for B = {b}, got [{rows}, {a}]"
    );
    let k = rows / b;
    let feats = if k == 1 {
        features.tensor.clone()
    } else {
        features
            .tensor
            .clone()
            .unsqueeze_dim::<3>(1)
            .repeat_dim(1, k)
            .reshape([rows, f])
    };
    Tensor::cat(vec![feats, actions], 1)
}

/// The policy network.
#[derive(Module, Debug)]
#[expect(
    clippy::large_enum_variant,
    reason = "burn's Module derive has no Box<T> impl, and an agent holds a handful of networks"
)]
pub enum Actor {
    /// C_N- or D_N-equivariant actor: (dx, dy) rotates (and mirrors) with the
    /// scene, dθ changes sign under mirrors, p and dz are invariant.
    Equivariant(EquiActor),
    /// Plain CNN actor.
    Cnn(CnnActor),
}

impl Actor {
    /// Means and log-stds of the pre-tanh Gaussian.
    ///
    /// # Shapes
    /// - obs: `[B, C, H, H]`
    /// - output: mean and log_std `[B, 5]`
    pub fn forward(&self, obs: Tensor<4>) -> ActorOutput {
        match self {
            Actor::Equivariant(net) => net.forward(obs),
            Actor::Cnn(net) => net.forward(obs),
        }
    }

    /// Greedy action tanh(mean), `[B, 5]` in [−1, 1].
    pub fn greedy(&self, obs: Tensor<4>) -> Tensor<2> {
        self.forward(obs).mean.tanh()
    }

    /// Which kind of network this is.
    pub fn kind(&self) -> NetKind {
        match self {
            Actor::Equivariant(_) => NetKind::Equivariant,
            Actor::Cnn(_) => NetKind::Cnn,
        }
    }
}

/// The twin-head Q network.
#[derive(Module, Debug)]
#[expect(
    clippy::large_enum_variant,
    reason = "burn's Module derive has no Box<T> impl, and an agent holds a handful of networks"
)]
pub enum Critic {
    /// Invariant critic: Q(g·s, g·a) = Q(s, a) for every g in C_N or D_N.
    Equivariant(EquiCritic),
    /// Plain CNN critic.
    Cnn(CnnCritic),
}

impl Critic {
    /// Encodes each state once.
    ///
    /// # Shapes
    /// - obs: `[B, C, H, H]`
    /// - output: `[B, F]` (`F` = n·|G|, the n regular fields' channels for the equivariant
    ///   critic, 2n for the CNN)
    pub fn encode(&self, obs: Tensor<4>) -> CriticFeatures {
        let tensor = match self {
            Critic::Equivariant(net) => net.encoder.forward(obs),
            Critic::Cnn(net) => net.encoder.forward(obs),
        };
        CriticFeatures { tensor }
    }

    /// Scores `K = actions.rows / B` actions per state; row `b·K + k` of
    /// `actions` belongs to state `b`.
    ///
    /// # Shapes
    /// - features: `[B, F]`
    /// - actions: `[B·K, 5]`
    /// - output: `(q1, q2)`, each `[B·K]`
    ///
    /// # Panics
    /// If the number of action rows is not a multiple of B.
    pub fn q_from_features(
        &self,
        features: &CriticFeatures,
        actions: Tensor<2>,
    ) -> (Tensor<1>, Tensor<1>) {
        match self {
            Critic::Equivariant(net) => {
                let input = features_with_actions(features, net.frame().to_image(actions));
                (net.q1.forward(input.clone()), net.q2.forward(input))
            }
            Critic::Cnn(net) => {
                let input = features_with_actions(features, actions);
                (net.q1.forward(input.clone()), net.q2.forward(input))
            }
        }
    }

    /// Both heads for one action per state.
    ///
    /// # Shapes
    /// - obs: `[B, C, H, H]`, actions: `[B, 5]`
    /// - output: `(q1, q2)`, each `[B]`
    pub fn forward(&self, obs: Tensor<4>, actions: Tensor<2>) -> (Tensor<1>, Tensor<1>) {
        let features = self.encode(obs);
        self.q_from_features(&features, actions)
    }

    /// Which kind of network this is.
    pub fn kind(&self) -> NetKind {
        match self {
            Critic::Equivariant(_) => NetKind::Equivariant,
            Critic::Cnn(_) => NetKind::Cnn,
        }
    }
}

/// The state-value network (IQL).
#[derive(Module, Debug)]
#[expect(
    clippy::large_enum_variant,
    reason = "burn's Module derive has no Box<T> impl, and an agent holds a handful of networks"
)]
pub enum Value {
    /// Invariant value network: V(g·s) = V(s) for every g in C_N or D_N.
    Equivariant(EquiValue),
    /// Plain CNN value network.
    Cnn(CnnValue),
}

impl Value {
    /// V(s).
    ///
    /// # Shapes
    /// - obs: `[B, C, H, H]`
    /// - output: `[B]`
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<1> {
        match self {
            Value::Equivariant(net) => net.forward(obs),
            Value::Cnn(net) => net.forward(obs),
        }
    }

    /// Which kind of network this is.
    pub fn kind(&self) -> NetKind {
        match self {
            Value::Equivariant(_) => NetKind::Equivariant,
            Value::Cnn(_) => NetKind::Cnn,
        }
    }
}

/// Observation size, widths and group every network of a run shares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetShape {
    /// Observation side H.
    pub obs_size: usize,
    /// Observation channels, each a trivial (invariant) field of the
    /// equivariant nets: 2 for the top-down view (depth, holding flag), 5 for
    /// the side view (R, G, B, depth, holding flag). [`NetShape::new`] gives
    /// [`OBS_CHANNELS`]; [`NetShape::with_in_channels`] sets another count.
    pub in_channels: usize,
    /// Width n (`nets.n_hidden`).
    pub n_hidden: usize,
    /// Width of the critic's Q heads in the same units as n: regular fields
    /// (equivariant) or half the hidden neurons (CNN); `nets.critic_head_width`,
    /// n when unset.
    pub critic_head: usize,
    /// Width of the actor's encoder and head in the same units as n
    /// (`nets.actor_width`, n when unset).
    pub actor_width: usize,
    /// The symmetry group of the equivariant nets, C_N or D_N
    /// (`nets.group` and `nets.group_order`; see [`NetsConfig::group`]).
    /// The CNNs ignore it.
    pub group: Group,
    /// How world (x, y) lie in the image, for the equivariant nets' (dx, dy)
    /// field: aligned top-down, turned by 90° in the side view
    /// ([`PlaneFrame`]). The CNNs ignore it.
    pub frame: PlaneFrame,
}

impl NetShape {
    /// The paper preset's shape: H 128, n 64, C8 (for tests).
    #[cfg(test)]
    pub(crate) fn paper() -> Self {
        Self {
            obs_size: 128,
            in_channels: OBS_CHANNELS,
            n_hidden: 64,
            critic_head: 64,
            actor_width: 64,
            group: Group::Cyclic(8),
            frame: PlaneFrame::Aligned,
        }
    }

    /// The shape of networks for `obs_size`-pixel observations of
    /// [`OBS_CHANNELS`] channels and the sizes and group of `nets`.
    pub fn new(obs_size: usize, nets: &NetsConfig) -> Self {
        Self {
            obs_size,
            in_channels: OBS_CHANNELS,
            n_hidden: nets.n_hidden,
            critic_head: nets.critic_head_width.unwrap_or(nets.n_hidden),
            actor_width: nets.actor_width.unwrap_or(nets.n_hidden),
            group: nets.group(),
            frame: PlaneFrame::Aligned,
        }
    }

    /// The shape of a run's networks: every agent, checkpoint load and
    /// check builds its nets from this, so the observation's channel count
    /// is set here once, from the view of the run's simulator configuration
    /// ([`crate::eval::sim_env_config`], [`NetShape::for_env`]): 2 channels
    /// for the top-down view, 5 for the side view. (The `[env]` section has
    /// no view yet, so every run is top-down until it gains one.)
    pub fn of_run(config: &RunConfig) -> Self {
        Self::for_env(&crate::eval::sim_env_config(&config.env), &config.nets)
    }

    /// The shape of networks for the observations of environment `env`
    /// (its side, its view's channels and plane frame) and the sizes and
    /// group of `nets`.
    pub fn for_env(env: &equirl_sim::EnvConfig, nets: &NetsConfig) -> Self {
        Self::new(env.obs_size, nets)
            .with_in_channels(env.view.channels())
            .with_frame(PlaneFrame::of_view(env.view))
    }

    /// The same shape with world (x, y) lying in the image as `frame` says.
    #[must_use]
    pub fn with_frame(self, frame: PlaneFrame) -> Self {
        Self { frame, ..self }
    }

    /// The same shape for observations of `channels` channels (≥ 1), e.g. 5
    /// for the side view's R, G, B, depth and holding flag.
    #[must_use]
    pub fn with_in_channels(self, channels: usize) -> Self {
        Self {
            in_channels: channels,
            ..self
        }
    }

    /// The shape the actor is built with: width n replaced by the actor's.
    pub fn actor(self) -> Self {
        Self {
            n_hidden: self.actor_width,
            ..self
        }
    }
}

/// Builds an actor of the given kind, initialised from `rng`.
pub fn build_actor(
    kind: NetKind,
    shape: NetShape,
    std: ActorStd,
    rng: &mut AgentRng,
    device: &Device,
) -> Result<Actor, AgentError> {
    let shape = shape.actor();
    match kind {
        NetKind::Equivariant => Ok(Actor::Equivariant(EquiActor::new(shape, std, rng, device)?)),
        NetKind::Cnn => Ok(Actor::Cnn(CnnActor::new(shape, std, rng, device)?)),
    }
}

/// Builds a twin-head critic of the given kind, initialised from `rng`.
pub fn build_critic(
    kind: NetKind,
    shape: NetShape,
    rng: &mut AgentRng,
    device: &Device,
) -> Result<Critic, AgentError> {
    match kind {
        NetKind::Equivariant => Ok(Critic::Equivariant(EquiCritic::new(shape, rng, device)?)),
        NetKind::Cnn => Ok(Critic::Cnn(CnnCritic::new(shape, rng, device)?)),
    }
}

/// Builds a value network of the given kind, initialised from `rng`.
pub fn build_value(
    kind: NetKind,
    shape: NetShape,
    rng: &mut AgentRng,
    device: &Device,
) -> Result<Value, AgentError> {
    match kind {
        NetKind::Equivariant => Ok(Value::Equivariant(EquiValue::new(shape, rng, device)?)),
        NetKind::Cnn => Ok(Value::Cnn(CnnValue::new(shape, rng, device)?)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_ends_at_one_pixel_for_every_supported_size() {
        for s in 0..=4 {
            let h = 8 << s;
            let specs = encoder_layout(h, 2, cnn_widths(64)).unwrap();
            assert_eq!(specs.len(), s + 3);
            assert_eq!(specs[0].in_width, 2);
            let mut side = h;
            for spec in &specs {
                side = side + 2 * spec.padding - 2;
                if spec.pool {
                    side /= 2;
                }
            }
            assert_eq!(side, 1, "H = {h}");
            // The wide layers do not depend on H.
            assert_eq!(specs[s].out_width, 256);
            assert_eq!(specs[s + 2].out_width, 128);
        }
        assert!(encoder_layout(100, 2, cnn_widths(64)).is_err());
        assert!(encoder_layout(256, 2, cnn_widths(64)).is_err());
    }

    #[test]
    fn smaller_inputs_drop_the_narrowest_stages() {
        let w: Vec<usize> = encoder_layout(32, 2, cnn_widths(64))
            .unwrap()
            .iter()
            .map(|s| s.out_width)
            .collect();
        assert_eq!(w, vec![64, 128, 256, 256, 128]);
    }

    /// The nets' input channels follow the environment's view.
    #[test]
    fn in_channels_follow_the_view() {
        use equirl_sim::{EnvConfig, ObsView, TaskKind};
        let cfg = crate::testutil::tiny_config(crate::config::AlgoKind::Cql, &[]);
        let run = NetShape::of_run(&cfg);
        assert_eq!(run.in_channels, OBS_CHANNELS);
        assert_eq!(run, NetShape::new(cfg.env.obs_size, &cfg.nets));
        let env = |view| EnvConfig {
            obs_size: 32,
            view,
            ..EnvConfig::for_task(TaskKind::BlockInBowl)
        };
        let side = NetShape::for_env(&env(ObsView::Side), &cfg.nets);
        assert_eq!((side.in_channels, side.obs_size), (5, 32));
        assert_eq!(
            NetShape::for_env(&env(ObsView::TopDown), &cfg.nets).in_channels,
            2
        );
        assert_eq!(
            side,
            NetShape::new(32, &cfg.nets)
                .with_in_channels(5)
                .with_frame(PlaneFrame::QuarterTurn)
        );
        assert_eq!(NetShape::of_run(&cfg).frame, PlaneFrame::Aligned);
    }
}
