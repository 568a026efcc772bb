//! The plain-CNN baselines (SPEC §3): the encoder ladder 16-32-64-128-256-256-128
//! at n = 64 in the equivariant encoder's pattern, then MLP heads 2n wide.
//!
//! At the paper preset (H 128, n 64) the parameter counts are exactly the
//! reference's: encoder 1,277,584; IQL actor = encoder + Linear(128 → 5) + 5
//! log-stds = 1,278,234; critic = encoder + 2 × ([128 ‖ 5] → 128 → 1) =
//! 1,312,146; value = encoder + 128 → 128 → 1 = 1,294,225. The CQL actor's head
//! is Linear(128 → 10) (means and log-stds). With the side view's 5 input
//! channels instead of 2 only the first convolution grows, by 3 · 9 · 16 =
//! 432 weights: IQL actor 1,278,666, critic 1,312,578, value 1,294,657.

use burn::module::{Module, Param};
use burn::nn::conv::Conv2d;
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{Linear, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::init::{conv3x3, linear};
use super::{ACTION_DIM, ActorOutput, ActorStd, NetShape, cnn_widths, encoder_layout};
use crate::error::AgentError;
use crate::rng::AgentRng;

/// Convolutional encoder: `[B, C, H, H] → [B, 2n]` (a 1 × 1 map, flattened),
/// C = [`NetShape::in_channels`].
#[derive(Module, Debug)]
pub struct CnnEncoder {
    convs: Vec<Conv2d>,
    pool: MaxPool2d,
    #[module(skip)]
    pool_after: Vec<bool>,
    #[module(skip)]
    out_features: usize,
}

impl CnnEncoder {
    /// An encoder for `shape`, following [`encoder_layout`]'s rule.
    pub fn new(shape: NetShape, rng: &mut AgentRng, device: &Device) -> Result<Self, AgentError> {
        let specs = encoder_layout(
            shape.obs_size,
            shape.in_channels,
            cnn_widths(shape.n_hidden),
        )?;
        let convs = specs
            .iter()
            .map(|s| conv3x3(s.in_width, s.out_width, s.padding, rng, device))
            .collect();
        Ok(Self {
            convs,
            pool: MaxPool2dConfig::new([2, 2]).init(),
            pool_after: specs.iter().map(|s| s.pool).collect(),
            out_features: specs.last().map_or(0, |s| s.out_width),
        })
    }

    /// Width of the flattened output.
    pub fn out_features(&self) -> usize {
        self.out_features
    }

    /// # Shapes
    /// - obs: `[B, C, H, H]`
    /// - output: `[B, 2n]`
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<2> {
        let mut x = obs;
        for (conv, &pool) in self.convs.iter().zip(&self.pool_after) {
            x = relu(conv_forward(conv, x));
            if pool {
                x = pool_forward(&self.pool, x);
            }
        }
        let [b, c, h, w] = x.dims();
        debug_assert_eq!((h, w), (1, 1), "encoder must end at 1 × 1");
        x.reshape([b, c * h * w])
    }
}

/// `conv.forward(x)` through `equirl-nn`'s convolution kernel (the same
/// function to float rounding, faster on Flex) where the layer is one it takes:
/// a square filter, symmetric padding, no dilation or groups.
fn conv_forward(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let padding = match conv.padding {
        PaddingConfig2d::Valid => Some(0),
        PaddingConfig2d::Explicit(t, l, b, r) if t == l && l == b && b == r => Some(t),
        _ => None,
    };
    let [k0, k1] = conv.kernel_size;
    let [s0, s1] = conv.stride;
    match padding {
        Some(p) if k0 == k1 && s0 == s1 && conv.dilation == [1, 1] && conv.groups == 1 => {
            let bias = conv.bias.as_ref().map(|b| b.val());
            equirl_nn::kernels::conv2d(x, conv.weight.val(), bias, s0, p)
        }
        _ => conv.forward(x),
    }
}

/// `pool.forward(x)` through `equirl-nn`'s max-pooling kernel where the
/// layer is one it takes: a square window, unpadded, no dilation, floor sizes.
fn pool_forward(pool: &MaxPool2d, x: Tensor<4>) -> Tensor<4> {
    let [k0, k1] = pool.kernel_size;
    let [s0, s1] = pool.stride;
    let plain = matches!(pool.padding, PaddingConfig2d::Valid)
        && k0 == k1
        && s0 == s1
        && pool.dilation == [1, 1]
        && !pool.ceil_mode;
    if plain {
        equirl_nn::kernels::max_pool2d(x, k0, s0)
    } else {
        pool.forward(x)
    }
}

/// CNN actor: encoder → one linear layer to the Gaussian's parameters.
#[derive(Module, Debug)]
pub struct CnnActor {
    encoder: CnnEncoder,
    head: Linear,
    /// The state-independent log-std (IQL / BC); `None` when the head predicts it.
    log_std: Option<Param<Tensor<1>>>,
}

impl CnnActor {
    /// An actor for `shape` with the given std parameterisation.
    pub fn new(
        shape: NetShape,
        std: ActorStd,
        rng: &mut AgentRng,
        device: &Device,
    ) -> Result<Self, AgentError> {
        let encoder = CnnEncoder::new(shape, rng, device)?;
        let f = encoder.out_features();
        let (outputs, log_std) = match std {
            ActorStd::StateDependent => (2 * ACTION_DIM, None),
            ActorStd::Learned { init } => (
                ACTION_DIM,
                Some(Param::from_tensor(Tensor::full(
                    [ACTION_DIM],
                    init as f32,
                    device,
                ))),
            ),
        };
        let head = linear(f, outputs, rng, device);
        Ok(Self {
            encoder,
            head,
            log_std,
        })
    }

    /// Whether the head predicts the log-std (SAC / CQL) rather than a learned constant.
    pub fn state_dependent_std(&self) -> bool {
        self.log_std.is_none()
    }

    /// # Shapes
    /// - obs: `[B, C, H, H]`
    /// - output: mean and log_std `[B, 5]`
    pub fn forward(&self, obs: Tensor<4>) -> ActorOutput {
        let out = self.head.forward(self.encoder.forward(obs));
        let b = out.dims()[0];
        match &self.log_std {
            Some(log_std) => ActorOutput {
                mean: out,
                log_std: log_std.val().unsqueeze_dim::<2>(0).repeat_dim(0, b),
            },
            None => ActorOutput {
                mean: out.clone().slice([0..b, 0..ACTION_DIM]),
                log_std: out.slice([0..b, ACTION_DIM..2 * ACTION_DIM]),
            },
        }
    }
}

/// One Q head: `[features ‖ action] → 2n → 1`.
#[derive(Module, Debug)]
pub struct QHead {
    fc1: Linear,
    fc2: Linear,
}

impl QHead {
    fn new(features: usize, hidden: usize, rng: &mut AgentRng, device: &Device) -> Self {
        Self {
            fc1: linear(features + ACTION_DIM, hidden, rng, device),
            fc2: linear(hidden, 1, rng, device),
        }
    }

    /// # Shapes
    /// - input: `[N, F + 5]`
    /// - output: `[N]`
    pub(super) fn forward(&self, input: Tensor<2>) -> Tensor<1> {
        let q = self.fc2.forward(relu(self.fc1.forward(input)));
        let n = q.dims()[0];
        q.reshape([n])
    }
}

/// CNN critic: one encoder shared by twin Q heads.
#[derive(Module, Debug)]
pub struct CnnCritic {
    pub(super) encoder: CnnEncoder,
    pub(super) q1: QHead,
    pub(super) q2: QHead,
}

impl CnnCritic {
    /// A critic for `shape`.
    pub fn new(shape: NetShape, rng: &mut AgentRng, device: &Device) -> Result<Self, AgentError> {
        let encoder = CnnEncoder::new(shape, rng, device)?;
        let f = encoder.out_features();
        let hidden = 2 * shape.critic_head;
        let q1 = QHead::new(f, hidden, rng, device);
        let q2 = QHead::new(f, hidden, rng, device);
        Ok(Self { encoder, q1, q2 })
    }
}

/// CNN value network: encoder → 2n → 1.
#[derive(Module, Debug)]
pub struct CnnValue {
    encoder: CnnEncoder,
    fc1: Linear,
    fc2: Linear,
}

impl CnnValue {
    /// A value network for `shape`.
    pub fn new(shape: NetShape, rng: &mut AgentRng, device: &Device) -> Result<Self, AgentError> {
        let encoder = CnnEncoder::new(shape, rng, device)?;
        let f = encoder.out_features();
        let hidden = 2 * shape.n_hidden;
        let fc1 = linear(f, hidden, rng, device);
        let fc2 = linear(hidden, 1, rng, device);
        Ok(Self { encoder, fc1, fc2 })
    }

    /// # Shapes
    /// - obs: `[B, C, H, H]`
    /// - output: `[B]`
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<1> {
        let v = self
            .fc2
            .forward(relu(self.fc1.forward(self.encoder.forward(obs))));
        let b = v.dims()[0];
        v.reshape([b])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::NetKind;
    use crate::nets::{build_actor, build_critic, build_value};

    #[test]
    fn paper_preset_parameter_counts_match_the_reference() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(0);
        let shape = NetShape::paper();
        let iql_actor = build_actor(
            NetKind::Cnn,
            shape,
            ActorStd::Learned { init: -1.0 },
            &mut rng,
            &device,
        )
        .unwrap();
        let critic = build_critic(NetKind::Cnn, shape, &mut rng, &device).unwrap();
        let value = build_value(NetKind::Cnn, shape, &mut rng, &device).unwrap();
        // SPEC §3 reference counts; within 1 % is required, these are exact.
        assert_eq!(iql_actor.num_params(), 1_278_234);
        assert_eq!(critic.num_params(), 1_312_146);
        assert_eq!(value.num_params(), 1_294_225);
        let sac_actor = build_actor(
            NetKind::Cnn,
            shape,
            ActorStd::StateDependent,
            &mut rng,
            &device,
        )
        .unwrap();
        assert_eq!(sac_actor.num_params(), 1_277_584 + 128 * 10 + 10);

        // The side view's 5 channels grow only the first convolution, by
        // 3 channels × 9 taps × 16 filters.
        let side = shape.with_in_channels(5);
        let learned = ActorStd::Learned { init: -1.0 };
        let count = |net: usize| net - 432;
        let actor = build_actor(NetKind::Cnn, side, learned, &mut rng, &device).unwrap();
        assert_eq!(count(actor.num_params()), 1_278_234);
        let critic = build_critic(NetKind::Cnn, side, &mut rng, &device).unwrap();
        assert_eq!(count(critic.num_params()), 1_312_146);
        let value = build_value(NetKind::Cnn, side, &mut rng, &device).unwrap();
        assert_eq!(count(value.num_params()), 1_294_225);
    }

    /// Any number of input channels: the nets take `[B, C, H, H]`.
    #[test]
    fn cnns_take_any_number_of_input_channels() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(2);
        for c in [1, 5] {
            let shape = NetShape {
                obs_size: 16,
                n_hidden: 8,
                critic_head: 8,
                actor_width: 8,
                ..NetShape::paper()
            }
            .with_in_channels(c);
            let obs = rng.uniform([2, c, 16, 16], 0.0, 0.3, &device);
            let actor = build_actor(
                NetKind::Cnn,
                shape,
                ActorStd::StateDependent,
                &mut rng,
                &device,
            )
            .unwrap();
            assert_eq!(actor.forward(obs.clone()).mean.dims(), [2, 5]);
            let critic = build_critic(NetKind::Cnn, shape, &mut rng, &device).unwrap();
            let actions = rng.uniform([2, 5], -1.0, 1.0, &device);
            assert_eq!(critic.forward(obs.clone(), actions).0.dims(), [2]);
            let value = build_value(NetKind::Cnn, shape, &mut rng, &device).unwrap();
            assert_eq!(value.forward(obs).dims(), [2]);
        }
    }

    #[test]
    fn shapes_and_action_repeat_are_consistent() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(1);
        let shape = NetShape {
            obs_size: 32,
            n_hidden: 8,
            critic_head: 8,
            actor_width: 8,
            ..NetShape::paper()
        };
        let critic = super::super::Critic::Cnn(CnnCritic::new(shape, &mut rng, &device).unwrap());
        let obs = rng.uniform([3, 2, 32, 32], 0.0, 0.3, &device);
        let actions = rng.uniform([3 * 4, 5], -1.0, 1.0, &device);
        let features = critic.encode(obs.clone());
        assert_eq!(features.tensor.dims(), [3, 16]);
        let (q1, q2) = critic.q_from_features(&features, actions.clone());
        assert_eq!(q1.dims(), [12]);
        // Row b·K + k of the batched call equals a one-action call for state b.
        let q1 = q1.into_data().try_to_vec::<f32>().unwrap();
        let q2 = q2.into_data().try_to_vec::<f32>().unwrap();
        for k in 0..4 {
            let rows: Vec<i64> = (0..3).map(|b| (b * 4 + k) as i64).collect();
            let idx = Tensor::<1, burn::tensor::Int>::from_data(rows.as_slice(), &device);
            let a_k = actions.clone().select(0, idx);
            let (p1, p2) = critic.q_from_features(&critic.encode(obs.clone()), a_k);
            let p1 = p1.into_data().try_to_vec::<f32>().unwrap();
            let p2 = p2.into_data().try_to_vec::<f32>().unwrap();
            for b in 0..3 {
                assert!((p1[b] - q1[b * 4 + k]).abs() < 1e-5);
                assert!((p2[b] - q2[b * 4 + k]).abs() < 1e-5);
            }
        }
        let actor =
            CnnActor::new(shape, ActorStd::Learned { init: -1.0 }, &mut rng, &device).unwrap();
        let out = actor.forward(obs.clone());
        assert_eq!(out.mean.dims(), [3, 5]);
        let ls = out.log_std.into_data().try_to_vec::<f32>().unwrap();
        assert!(ls.iter().all(|&x| x == -1.0));
        let value = CnnValue::new(shape, &mut rng, &device).unwrap();
        assert_eq!(value.forward(obs).dims(), [3]);
    }

    #[test]
    fn same_seed_same_weights() {
        let device = Device::flex();
        let shape = NetShape {
            obs_size: 16,
            n_hidden: 8,
            critic_head: 8,
            actor_width: 8,
            ..NetShape::paper()
        };
        let a = CnnValue::new(shape, &mut AgentRng::seed_from_u64(5), &device).unwrap();
        let b = CnnValue::new(shape, &mut AgentRng::seed_from_u64(5), &device).unwrap();
        let c = CnnValue::new(shape, &mut AgentRng::seed_from_u64(6), &device).unwrap();
        let obs = Tensor::<4>::ones([2, 2, 16, 16], &device);
        let va = a
            .forward(obs.clone())
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let vb = b
            .forward(obs.clone())
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let vc = c.forward(obs).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(va, vb);
        assert_ne!(va, vc);
    }
}
