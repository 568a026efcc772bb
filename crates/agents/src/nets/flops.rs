//! Analytic FLOP counts of the networks, so a benchmark can say how close an
//! update runs to the machine's peak.
//!
//! Counted: convolutions and linear layers, a multiply–add as 2 FLOPs, from
//! the layer shapes (the equivariant nets' channels are fields × group
//! order); and, for the steerable nets, the expansion of every filter from
//! its basis (coefficients `[out·in fields, d]` × basis `[d, block size]` per
//! representation pair). Not counted: activations, pooling, group pooling,
//! reshapes and the optimizer (all linear in the activations or parameters,
//! and small next to the convolutions).
//!
//! A training pass costs its forward plus a backward of twice the forward
//! (input and weight gradients), except that the first encoder layer needs
//! no input gradient (the observation is data) and a filter expansion's
//! backward is once its forward (no gradient to the constant basis).

use equirl_nn::{EquivariantLayer, R2Conv};

use super::{
    Actor, Critic, NetShape, Value, cnn_widths, encoder_layout,
    equi::{EquiEncoder, equi_widths},
};
use crate::config::NetKind;

/// FLOPs of one network, per state or per scored row where they scale with
/// the batch.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct NetFlops {
    /// Encoder forward, per state.
    pub encoder: f64,
    /// Of which the first layer (its backward has no input gradient), per state.
    pub encoder_input_layer: f64,
    /// Head forward, per row: per state for actor and value, per scored
    /// action for the critic (both heads together).
    pub head: f64,
    /// Expanding every encoder filter once (0 for a CNN).
    pub encoder_expansion: f64,
    /// Expanding every head filter once (0 for a CNN).
    pub head_expansion: f64,
}

impl NetFlops {
    /// A pass without autodiff (a target network or a `valid()` copy, whose
    /// filters are expanded once): `states` encodings, `rows` head rows.
    pub fn inference(&self, states: usize, rows: usize) -> f64 {
        self.encoder * states as f64
            + self.head * rows as f64
            + self.encoder_expansion
            + self.head_expansion
    }

    /// A tracked forward pass and its backward.
    pub fn training(&self, states: usize, rows: usize) -> f64 {
        let s = states as f64;
        3.0 * (self.encoder * s + self.head * rows as f64) - self.encoder_input_layer * s
            + 2.0 * (self.encoder_expansion + self.head_expansion)
    }

    /// A tracked pass of the heads alone on given features, and its backward
    /// (e.g. the critic scoring the actor's actions).
    pub fn heads_training(&self, rows: usize) -> f64 {
        3.0 * self.head * rows as f64 + 2.0 * self.head_expansion
    }
}

/// 2 · multiply–adds of a k × k convolution over an `out_side`² output map.
fn conv(c_in: usize, c_out: usize, k: usize, out_side: usize) -> f64 {
    2.0 * (c_in * c_out * k * k * out_side * out_side) as f64
}

/// 2 · multiply–adds of a dense layer (or 1 × 1 convolution on a 1 × 1 map).
fn dense(d_in: usize, d_out: usize) -> f64 {
    2.0 * (d_in * d_out) as f64
}

/// Encoder forward FLOPs per state and those of its first layer, with
/// channels = widths × `multiplier` (1 for the CNN, |G| for regular fields).
fn encoder_per_state(shape: NetShape, widths: [usize; 7], multiplier: usize) -> (f64, f64) {
    let Ok(specs) = encoder_layout(shape.obs_size, shape.in_channels, widths) else {
        return (0.0, 0.0);
    };
    let (mut side, mut total, mut first) = (shape.obs_size, 0.0, 0.0);
    for (i, s) in specs.iter().enumerate() {
        let c_in = if i == 0 {
            shape.in_channels
        } else {
            s.in_width * multiplier
        };
        side = side + 2 * s.padding - 2;
        let f = conv(c_in, s.out_width * multiplier, 3, side);
        if i == 0 {
            first = f;
        }
        total += f;
        if s.pool {
            side /= 2;
        }
    }
    (total, first)
}

/// Features an encoder of `kind` outputs.
fn feature_width(kind: NetKind, shape: NetShape) -> usize {
    match kind {
        NetKind::Equivariant => shape.n_hidden * shape.group.order(),
        NetKind::Cnn => cnn_widths(shape.n_hidden)[6],
    }
}

fn encoder_for(kind: NetKind, shape: NetShape) -> (f64, f64) {
    match kind {
        NetKind::Equivariant => {
            encoder_per_state(shape, equi_widths(shape.n_hidden), shape.group.order())
        }
        NetKind::Cnn => encoder_per_state(shape, cnn_widths(shape.n_hidden), 1),
    }
}

/// FLOPs of expanding one steerable filter (and its biases) from the basis.
pub fn expansion_flops(conv: &R2Conv) -> f64 {
    let gs = conv.in_type().gspace();
    let size = |name: &str| gs.parse_type(name).map_or(0, |t| t.size());
    let k2 = conv.kernel_size() * conv.kernel_size();
    let filters: f64 = conv
        .block_summaries()
        .iter()
        .map(|b| {
            let coefficients = b.out_fields * b.in_fields * b.basis_dim;
            dense(coefficients, size(&b.out_repr) * size(&b.in_repr) * k2)
        })
        .sum();
    filters + dense(conv.out_type().trivial_count(), conv.out_type().size())
}

fn encoder_expansion(encoder: &EquiEncoder) -> f64 {
    encoder
        .layers()
        .layers
        .iter()
        .map(|l| match l {
            EquivariantLayer::Conv(c) => expansion_flops(c),
            _ => 0.0,
        })
        .sum()
}

impl Actor {
    /// The actor's FLOPs for observations of `shape` (at its own width).
    pub fn flops(&self, shape: NetShape) -> NetFlops {
        let shape = shape.actor();
        let (kind, state_dependent) = match self {
            Actor::Equivariant(a) => (NetKind::Equivariant, a.state_dependent_std()),
            Actor::Cnn(a) => (NetKind::Cnn, a.state_dependent_std()),
        };
        let outputs = if state_dependent {
            2 * super::ACTION_DIM
        } else {
            super::ACTION_DIM
        };
        let (encoder, encoder_input_layer) = encoder_for(kind, shape);
        let (encoder_expansion, head_expansion) = match self {
            Actor::Equivariant(a) => (encoder_expansion(a.encoder()), expansion_flops(a.head())),
            Actor::Cnn(_) => (0.0, 0.0),
        };
        NetFlops {
            encoder,
            encoder_input_layer,
            head: dense(feature_width(kind, shape), outputs),
            encoder_expansion,
            head_expansion,
        }
    }
}

impl Critic {
    /// The critic's FLOPs for observations of `shape` (the head figure is
    /// per scored action, both heads).
    pub fn flops(&self, shape: NetShape) -> NetFlops {
        let kind = self.kind();
        let f = feature_width(kind, shape);
        let a = super::ACTION_DIM;
        let head = match kind {
            // [features ‖ action] → h regular → group pooling → 1 (h = critic_head).
            NetKind::Equivariant => {
                dense(f + a, shape.critic_head * shape.group.order()) + dense(shape.critic_head, 1)
            }
            // [features ‖ action] → 2h → 1.
            NetKind::Cnn => {
                let hidden = 2 * shape.critic_head;
                dense(f + a, hidden) + dense(hidden, 1)
            }
        };
        let (encoder, encoder_input_layer) = encoder_for(kind, shape);
        let (encoder_expansion, head_expansion) = match self {
            Critic::Equivariant(c) => (
                encoder_expansion(c.encoder()),
                c.heads()
                    .iter()
                    .flat_map(|h| h.convs())
                    .map(expansion_flops)
                    .sum(),
            ),
            Critic::Cnn(_) => (0.0, 0.0),
        };
        NetFlops {
            encoder,
            encoder_input_layer,
            head: 2.0 * head,
            encoder_expansion,
            head_expansion,
        }
    }
}

impl Value {
    /// The value network's FLOPs for observations of `shape`.
    pub fn flops(&self, shape: NetShape) -> NetFlops {
        let kind = self.kind();
        let f = feature_width(kind, shape);
        let hidden = match kind {
            NetKind::Equivariant => f,
            NetKind::Cnn => 2 * shape.n_hidden,
        };
        let (encoder, encoder_input_layer) = encoder_for(kind, shape);
        let (encoder_expansion, head_expansion) = match self {
            Value::Equivariant(v) => (
                encoder_expansion(v.encoder()),
                v.convs().into_iter().map(expansion_flops).sum(),
            ),
            Value::Cnn(_) => (0.0, 0.0),
        };
        NetFlops {
            encoder,
            encoder_input_layer,
            head: dense(f, hidden) + dense(hidden, 1),
            encoder_expansion,
            head_expansion,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::{ActorStd, build_actor, build_critic};
    use crate::rng::AgentRng;
    use burn::tensor::Device;

    /// The analytic encoder count agrees with the nn crate's own count of
    /// the same layers, and the paper encoder's forward is ≈ 2.8 GFLOP per
    /// state (1.4 G multiply–adds).
    #[test]
    fn encoder_flops_match_the_layers() {
        let device = Device::flex();
        let shape = NetShape::paper();
        let mut rng = AgentRng::seed_from_u64(0);
        let actor = build_actor(
            NetKind::Equivariant,
            shape,
            ActorStd::StateDependent,
            &mut rng,
            &device,
        )
        .unwrap();
        let Actor::Equivariant(a) = &actor else {
            unreachable!()
        };
        let from_layers = a.encoder().layers().forward_flops(1, 128);
        let f = actor.flops(shape);
        assert!(
            (f.encoder - from_layers).abs() < 1.0,
            "{f:?} vs {from_layers}"
        );
        assert!((2.7e9..2.9e9).contains(&f.encoder), "{f:?}");
        assert_eq!(f.head, 2.0 * 512.0 * 10.0);
        assert!(f.encoder_expansion > 0.0 && f.head_expansion > 0.0);

        let small = NetShape {
            obs_size: 32,
            n_hidden: 16,
            critic_head: 16,
            actor_width: 16,
            ..NetShape::paper()
        };
        let cnn = build_critic(NetKind::Cnn, small, &mut rng, &device).unwrap();
        let f = cnn.flops(small);
        // Conv layers of the CNN at H = 32, n = 16: 16, 32, 64, 64, 32 channels.
        let expected = conv(2, 16, 3, 32)
            + conv(16, 32, 3, 16)
            + conv(32, 64, 3, 8)
            + conv(64, 64, 3, 6)
            + conv(64, 32, 3, 1);
        assert_eq!(f.encoder, expected);
        assert_eq!(f.encoder_input_layer, conv(2, 16, 3, 32));
        assert_eq!(f.head, 2.0 * (dense(32 + 5, 32) + dense(32, 1)));
        assert_eq!(f.encoder_expansion, 0.0);
    }
}
