//! The steerable networks of the paper (SPEC §3) for C_N, and the same
//! networks for D_N (the latent-symmetry paper's side-view experiment, Wang
//! et al. 2023, with D4), built from `equirl-nn`.
//!
//! - Encoder: 3 × 3 R2Convs from the C trivial input channels
//!   ([`NetShape::in_channels`]: 2 top-down, 5 side view) through n/8, n/4,
//!   n/2, n, 2n, n, n regular fields (ReLU, max-pools), following
//!   [`encoder_layout`]'s rule like the CNN, to a 1 × 1 map of n regular
//!   fields. A regular field has |G| channels: 8 for C8 and for D4.
//! - Actor: encoder → 1 × 1 R2Conv to the action fields (p, (dx, dy), dz, dθ)
//!   = trivial + ρ1 + trivial + pseudo-scalar ([`action_type`]), in network
//!   action order, so the output needs no reassembly; the SAC/CQL actor adds
//!   5 trivial log-std fields, the IQL/BC actor keeps a learnable
//!   state-independent log-std instead.
//! - Critic: one encoder shared by twin heads; each head takes
//!   `encoder type + action type` (the action entered as the same fields),
//!   1 × 1 R2Conv → n regular, ReLU, group pooling, 1 × 1 R2Conv → 1
//!   trivial: an invariant Q.
//! - Value: own encoder, 1 × 1 R2Conv n regular → n regular, ReLU, 1 × 1 → 1
//!   trivial: an invariant V.
//!
//! The action's fields: (dx, dy) is a plane vector, the standard irrep ρ1
//! (C_N's irrep 1, D_N's (1, 1)); p and dz are invariant; dθ, a turn about
//! the vertical axis, is invariant under rotations but changes sign under a
//! mirror (a mirrored scene turns the other way), the pseudo-scalar
//! [`GSpace::pseudoscalar_repr`]: the trivial irrep for C_N, irrep (1, 0)
//! for D_N. Typing dθ as trivial for D_N (as the authors' offline-RL code
//! did) would build a net that is not equivariant under mirrors: its dθ
//! could not follow a mirrored scene.
//!
//! Field types are stated on the layers, so equivariance follows from
//! construction; the tests measure it. At the paper preset (H 128, n 64, C8)
//! the parameter counts equal the reference exactly: encoder 1,112,536, IQL
//! actor 1,112,864, SAC actor 1,113,184, critic 1,178,970, value 1,145,433.
//! D4 at the same sizes with the side view's 5 input channels (e2cnn 0.2.3
//! gives the same for the same field types, `tools/e2cnn_param_counts.py`):
//! encoder 1,112,680, IQL actor 1,113,007, SAC actor 1,113,327, critic
//! 1,179,114, value 1,145,577: C8's plus 144 in the first layer (5 input
//! channels instead of 2; a D4 and a C8 regular field both have 8 channels
//! and the same number of basis filters between them), and the actors one
//! less, as dθ, a pseudo-scalar, has no bias.
//!
//! Coefficients use e2cnn's generalised He initialisation, each layer seeded
//! from the agent's generator ([`R2ConvConfig::seed`]), so a network is a pure
//! function of the run's seed. Training passes expand every filter from its
//! basis; copies without autodiff (targets, `valid()`) expand each filter
//! once and reuse it until the parameters change.

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor};
use equirl_nn::{
    EquivariantLayer, FieldType, GSpace, GeometricTensor, Group, GroupPooling, NnError,
    PointwiseMaxPool, R2Conv, R2ConvConfig, ReLU, SequentialModule,
};

use super::{ACTION_DIM, ActorOutput, ActorStd, NetShape, PlaneFrame, encoder_layout};
use crate::error::AgentError;
use crate::rng::AgentRng;

/// The equivariant encoder's width ladder in regular fields for width `n`:
/// n/8, n/4, n/2, n, 2n, n, n (SPEC §3).
pub fn equi_widths(n: usize) -> [usize; 7] {
    [n / 8, n / 4, n / 2, n, 2 * n, n, n]
}

/// The group (C_N or D_N) a network of `shape` is equivariant to.
pub fn net_gspace(shape: NetShape) -> Result<GSpace, AgentError> {
    match shape.group {
        Group::Cyclic(n) => {
            GSpace::rot2d_on_r2(n).map_err(nn_error("the group of nets.group_order"))
        }
        Group::Dihedral(n) => GSpace::flip_rot2d_on_r2(n)
            .map_err(nn_error("the group of nets.group and nets.group_order")),
    }
}

/// The field type of an action in network order (p, dx, dy, dz, dθ):
/// trivial + ρ1 + trivial + pseudo-scalar, so a `[B, 5]` action tensor is a
/// 1 × 1 map of this type as it stands. For C_N the pseudo-scalar is the
/// trivial representation (trivial + ρ1 + 2 trivial); for D_N it is irrep
/// (1, 0), so dθ changes sign under a mirror (see the module docs).
pub fn action_type(gspace: GSpace) -> Result<FieldType, AgentError> {
    let rho1 = gspace
        .standard_repr()
        .map_err(nn_error("the action's (dx, dy) field"))?;
    if rho1.size() != 2 {
        let groups = match gspace.group() {
            Group::Cyclic(_) => "C_N with N ≥ 3",
            Group::Dihedral(_) => "D_N with N ≥ 3",
        };
        return Err(AgentError::Shape {
            what: "the action's (dx, dy) field (nets.group_order)".into(),
            expected: format!("a 2-dimensional rotation irrep, i.e. {groups}"),
            got: format!(
                "{}'s `{}` of size {}",
                gspace.group(),
                rho1.name(),
                rho1.size()
            ),
        });
    }
    let t = gspace.trivial_repr();
    FieldType::new(gspace, vec![t.clone(), rho1, t, gspace.pseudoscalar_repr()])
        .map_err(nn_error("the action field type"))
}

fn nn_error(what: &'static str) -> impl Fn(NnError) -> AgentError {
    move |source| AgentError::Network {
        what: format!("building {what}"),
        source: Box::new(source),
    }
}

/// Panics with the nn crate's message: the types of a network's own layers
/// were checked when it was built, so only an input of the wrong shape (a
/// caller's programming error, as for the CNN) can fail here.
fn expect_ok<T>(result: equirl_nn::Result<T>, what: &str) -> T {
    result.unwrap_or_else(|e| panic!("{what}: {e}"))
}

/// A seed for one layer's initialisation, drawn from the agent's generator
/// (48 random bits from two draws of 24-bit integers).
fn layer_seed(rng: &mut AgentRng) -> u64 {
    const SPAN: f32 = (1u32 << 24) as f32;
    let v = rng.uniform_vec(2, 0.0, SPAN);
    ((v[0] as u64) << 24) | v[1] as u64
}

/// A 1 × 1 R2Conv between two types, seeded from `rng`.
fn conv1x1(
    in_type: FieldType,
    out_type: FieldType,
    rng: &mut AgentRng,
    device: &Device,
    what: &'static str,
) -> Result<R2Conv, AgentError> {
    R2ConvConfig::new(in_type, out_type, 1)
        .with_seed(Some(layer_seed(rng)))
        .init(device)
        .map_err(nn_error(what))
}

/// Steerable encoder: `[B, C, H, H]` (C trivial fields) → a 1 × 1 map of n
/// regular fields, flattened to `[B, n·|G|]`.
#[derive(Module, Debug)]
pub struct EquiEncoder {
    net: SequentialModule,
    #[module(skip)]
    in_type: FieldType,
}

impl EquiEncoder {
    /// An encoder for `shape`, following [`encoder_layout`]'s rule.
    pub fn new(shape: NetShape, rng: &mut AgentRng, device: &Device) -> Result<Self, AgentError> {
        let gs = net_gspace(shape)?;
        let specs = encoder_layout(
            shape.obs_size,
            shape.in_channels,
            equi_widths(shape.n_hidden),
        )?;
        if let Some(bad) = specs.iter().find(|s| s.out_width == 0) {
            return Err(AgentError::Shape {
                what: "equivariant encoder width (nets.n_hidden)".into(),
                expected: "at least 1 regular field in every layer, i.e. n_hidden ≥ 8".into(),
                got: format!(
                    "{} fields from n_hidden = {}",
                    bad.out_width, shape.n_hidden
                ),
            });
        }
        let in_type = FieldType::trivial(gs, shape.in_channels);
        let mut layers: Vec<EquivariantLayer> = Vec::with_capacity(3 * specs.len());
        let mut ty = in_type.clone();
        for spec in &specs {
            let out = FieldType::regular(gs, spec.out_width);
            let conv = R2ConvConfig::new(ty, out.clone(), 3)
                .with_padding(spec.padding)
                .with_seed(Some(layer_seed(rng)))
                .init(device)
                .map_err(nn_error("an encoder convolution"))?;
            layers.push(conv.into());
            layers.push(
                ReLU::new(out.clone())
                    .map_err(nn_error("an encoder ReLU"))?
                    .into(),
            );
            if spec.pool {
                let pool = PointwiseMaxPool::new(out.clone(), 2)
                    .map_err(nn_error("an encoder max-pool"))?;
                layers.push(pool.into());
            }
            ty = out;
        }
        let net = SequentialModule::new(layers).map_err(nn_error("the encoder stack"))?;
        Ok(Self { net, in_type })
    }

    /// The stack of steerable layers.
    pub fn layers(&self) -> &SequentialModule {
        &self.net
    }

    /// Output field type: n regular fields.
    pub fn out_type(&self) -> &FieldType {
        self.net.out_type()
    }

    /// # Shapes
    /// - obs: `[B, C, H, H]`
    /// - output: `[B, n·|G|]` (the 1 × 1 map of n regular fields)
    ///
    /// # Panics
    /// If `obs` does not have C channels or a side this encoder reduces to 1 × 1.
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<2> {
        let x = expect_ok(
            GeometricTensor::new(obs, self.in_type.clone()),
            "equivariant encoder input",
        );
        let y = expect_ok(self.net.forward(x), "equivariant encoder").into_tensor();
        let [b, c, h, w] = y.dims();
        assert_eq!(
            (h, w),
            (1, 1),
            "equivariant encoder: the observation side does not reduce to 1 × 1"
        );
        y.reshape([b, c])
    }
}

/// Runs 1 × 1 layers on a `[rows, C]` tensor viewed as `rows` 1 × 1 maps.
fn on_pixels(
    x: Tensor<2>,
    ty: &FieldType,
    layers: impl FnOnce(GeometricTensor) -> equirl_nn::Result<GeometricTensor>,
    what: &str,
) -> Tensor<2> {
    let [rows, c] = x.dims();
    let g = expect_ok(
        GeometricTensor::new(x.reshape([rows, c, 1, 1]), ty.clone()),
        what,
    );
    let y = expect_ok(layers(g), what).into_tensor();
    let c_out = y.dims()[1];
    y.reshape([rows, c_out])
}

/// Equivariant actor: encoder → 1 × 1 R2Conv to the action fields (and, for
/// the state-dependent std, 5 trivial log-std fields).
#[derive(Module, Debug)]
pub struct EquiActor {
    encoder: EquiEncoder,
    head: R2Conv,
    /// The state-independent log-std (IQL / BC); `None` when the head predicts it.
    log_std: Option<Param<Tensor<1>>>,
    /// How the head's (dx, dy) field lies in the world ([`NetShape::frame`]).
    #[module(skip)]
    frame: PlaneFrame,
}

impl EquiActor {
    /// An actor for `shape` with the given std parameterisation.
    pub fn new(
        shape: NetShape,
        std: ActorStd,
        rng: &mut AgentRng,
        device: &Device,
    ) -> Result<Self, AgentError> {
        let encoder = EquiEncoder::new(shape, rng, device)?;
        let gs = net_gspace(shape)?;
        let means = action_type(gs)?;
        let (head_type, log_std) = match std {
            ActorStd::StateDependent => (means + FieldType::trivial(gs, ACTION_DIM), None),
            ActorStd::Learned { init } => (
                means,
                Some(Param::from_tensor(Tensor::full(
                    [ACTION_DIM],
                    init as f32,
                    device,
                ))),
            ),
        };
        let head = conv1x1(
            encoder.out_type().clone(),
            head_type,
            rng,
            device,
            "the actor head",
        )?;
        Ok(Self {
            encoder,
            head,
            log_std,
            frame: shape.frame,
        })
    }

    /// The mean's (dx, dy) is in the world frame: the head's field, in the
    /// image's frame, turned by [`PlaneFrame::to_world`]. The log-stds are
    /// trivial fields, the same in either frame.
    ///
    /// # Shapes
    /// - obs: `[B, C, H, H]`
    /// - output: mean and log_std `[B, 5]`
    pub fn forward(&self, obs: Tensor<4>) -> ActorOutput {
        let features = self.encoder.forward(obs);
        let out = on_pixels(
            features,
            self.head.in_type(),
            |x| self.head.forward(x),
            "equivariant actor head",
        );
        let b = out.dims()[0];
        match &self.log_std {
            Some(log_std) => ActorOutput {
                mean: self.frame.to_world(out),
                log_std: log_std.val().unsqueeze_dim::<2>(0).repeat_dim(0, b),
            },
            None => ActorOutput {
                mean: self
                    .frame
                    .to_world(out.clone().slice([0..b, 0..ACTION_DIM])),
                log_std: out.slice([0..b, ACTION_DIM..2 * ACTION_DIM]),
            },
        }
    }

    /// The encoder.
    pub fn encoder(&self) -> &EquiEncoder {
        &self.encoder
    }

    /// Whether the head predicts the log-std (SAC / CQL) rather than a learned constant.
    pub fn state_dependent_std(&self) -> bool {
        self.log_std.is_none()
    }

    /// The output layer.
    pub fn head(&self) -> &R2Conv {
        &self.head
    }

    /// The frame the head's (dx, dy) field is in.
    pub fn frame(&self) -> PlaneFrame {
        self.frame
    }
}

/// One invariant Q head: `[encoder fields ‖ action fields]` → n regular →
/// ReLU → group pooling → 1 trivial.
#[derive(Module, Debug)]
pub struct EquiQHead {
    conv1: R2Conv,
    relu: ReLU,
    pool: GroupPooling,
    conv2: R2Conv,
}

impl EquiQHead {
    fn new(
        in_type: FieldType,
        n: usize,
        rng: &mut AgentRng,
        device: &Device,
    ) -> Result<Self, AgentError> {
        let gs = in_type.gspace();
        let hidden = FieldType::regular(gs, n);
        let conv1 = conv1x1(in_type, hidden.clone(), rng, device, "a Q head")?;
        let relu = ReLU::new(hidden.clone()).map_err(nn_error("a Q head ReLU"))?;
        let pool = GroupPooling::new(hidden).map_err(nn_error("a Q head group pooling"))?;
        let conv2 = conv1x1(
            pool.out_type().clone(),
            FieldType::trivial(gs, 1),
            rng,
            device,
            "a Q head output",
        )?;
        Ok(Self {
            conv1,
            relu,
            pool,
            conv2,
        })
    }

    /// # Shapes
    /// - input: `[N, F + 5]` of the head's input type
    /// - output: `[N]`
    pub(super) fn forward(&self, input: Tensor<2>) -> Tensor<1> {
        let q = on_pixels(
            input,
            self.conv1.in_type(),
            |x| {
                let x = self.relu.forward(self.conv1.forward(x)?)?;
                self.conv2.forward(self.pool.forward(x)?)
            },
            "equivariant Q head",
        );
        let n = q.dims()[0];
        q.reshape([n])
    }

    /// The head's layers in order (for inspection and FLOP counts).
    pub fn convs(&self) -> [&R2Conv; 2] {
        [&self.conv1, &self.conv2]
    }
}

/// Invariant twin critic: one equivariant encoder shared by two invariant heads.
#[derive(Module, Debug)]
pub struct EquiCritic {
    pub(super) encoder: EquiEncoder,
    pub(super) q1: EquiQHead,
    pub(super) q2: EquiQHead,
    /// How the heads' (dx, dy) field lies in the world ([`NetShape::frame`]):
    /// world-frame actions are turned into it before they enter a head.
    #[module(skip)]
    frame: PlaneFrame,
}

impl EquiCritic {
    /// A critic for `shape`.
    pub fn new(shape: NetShape, rng: &mut AgentRng, device: &Device) -> Result<Self, AgentError> {
        let encoder = EquiEncoder::new(shape, rng, device)?;
        let in_type = encoder
            .out_type()
            .concat(&action_type(net_gspace(shape)?)?)
            .map_err(nn_error("the Q head input type"))?;
        let q1 = EquiQHead::new(in_type.clone(), shape.critic_head, rng, device)?;
        let q2 = EquiQHead::new(in_type, shape.critic_head, rng, device)?;
        Ok(Self {
            encoder,
            q1,
            q2,
            frame: shape.frame,
        })
    }

    /// The frame the heads' (dx, dy) field is in.
    pub fn frame(&self) -> PlaneFrame {
        self.frame
    }

    /// The shared encoder.
    pub fn encoder(&self) -> &EquiEncoder {
        &self.encoder
    }

    /// The twin heads.
    pub fn heads(&self) -> [&EquiQHead; 2] {
        [&self.q1, &self.q2]
    }
}

/// Invariant value network: encoder → 1 × 1 R2Conv n regular → n regular → ReLU → 1 trivial.
#[derive(Module, Debug)]
pub struct EquiValue {
    encoder: EquiEncoder,
    conv1: R2Conv,
    relu: ReLU,
    conv2: R2Conv,
}

impl EquiValue {
    /// A value network for `shape`.
    pub fn new(shape: NetShape, rng: &mut AgentRng, device: &Device) -> Result<Self, AgentError> {
        let encoder = EquiEncoder::new(shape, rng, device)?;
        let gs = net_gspace(shape)?;
        let hidden = FieldType::regular(gs, shape.n_hidden);
        let conv1 = conv1x1(
            encoder.out_type().clone(),
            hidden.clone(),
            rng,
            device,
            "the value head",
        )?;
        let relu = ReLU::new(hidden.clone()).map_err(nn_error("the value head ReLU"))?;
        let conv2 = conv1x1(
            hidden,
            FieldType::trivial(gs, 1),
            rng,
            device,
            "the value output",
        )?;
        Ok(Self {
            encoder,
            conv1,
            relu,
            conv2,
        })
    }

    /// # Shapes
    /// - obs: `[B, C, H, H]`
    /// - output: `[B]`
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<1> {
        let v = on_pixels(
            self.encoder.forward(obs),
            self.conv1.in_type(),
            |x| {
                let x = self.relu.forward(self.conv1.forward(x)?)?;
                self.conv2.forward(x)
            },
            "equivariant value head",
        );
        let b = v.dims()[0];
        v.reshape([b])
    }

    /// The encoder.
    pub fn encoder(&self) -> &EquiEncoder {
        &self.encoder
    }

    /// The head's layers in order.
    pub fn convs(&self) -> [&R2Conv; 2] {
        [&self.conv1, &self.conv2]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::NetKind;
    use crate::nets::check::ErrorScale::{Output, Spread};
    use crate::nets::check::{check_actor, check_critic, check_greedy, check_value, error_at};
    use crate::nets::{Actor, Critic, Value, build_actor, build_critic, build_value};
    use burn::module::Module;
    use equirl_nn::{CheckOptions, GroupElement};

    const TOL: f64 = 1e-4;

    fn small() -> NetShape {
        NetShape {
            obs_size: 32,
            n_hidden: 16,
            critic_head: 16,
            actor_width: 16,
            ..NetShape::paper()
        }
    }

    fn options() -> CheckOptions {
        CheckOptions {
            batch: 3,
            seed: 4,
            ..CheckOptions::default()
        }
    }

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn paper_preset_parameter_counts_match_the_reference() {
        let device = Device::flex();
        let shape = NetShape::paper();
        let mut rng = AgentRng::seed_from_u64(0);
        let encoder = EquiEncoder::new(shape, &mut rng, &device).unwrap();
        let reference = equirl_nn::bench::ReferenceArch::paper()
            .encoder(&device)
            .unwrap();
        assert_eq!(encoder.num_params(), reference.num_params());
        assert_eq!(encoder.num_params(), 1_112_536);
        let learned = ActorStd::Learned { init: -1.0 };
        let kind = NetKind::Equivariant;
        let iql_actor = build_actor(kind, shape, learned, &mut rng, &device).unwrap();
        let sac_actor =
            build_actor(kind, shape, ActorStd::StateDependent, &mut rng, &device).unwrap();
        let critic = build_critic(kind, shape, &mut rng, &device).unwrap();
        let value = build_value(kind, shape, &mut rng, &device).unwrap();
        // SPEC §3 reference counts (e2cnn 0.2.3); within 1 % is required, these are exact.
        assert_eq!(iql_actor.num_params(), 1_112_864);
        assert_eq!(sac_actor.num_params(), 1_113_184);
        assert_eq!(critic.num_params(), 1_178_970);
        assert_eq!(value.num_params(), 1_145_433);

        // The CNN baselines are within 15 % of them.
        let cnn = NetKind::Cnn;
        let pairs = [
            (
                build_actor(cnn, shape, learned, &mut rng, &device)
                    .unwrap()
                    .num_params(),
                iql_actor.num_params(),
            ),
            (
                build_actor(cnn, shape, ActorStd::StateDependent, &mut rng, &device)
                    .unwrap()
                    .num_params(),
                sac_actor.num_params(),
            ),
            (
                build_critic(cnn, shape, &mut rng, &device)
                    .unwrap()
                    .num_params(),
                critic.num_params(),
            ),
            (
                build_value(cnn, shape, &mut rng, &device)
                    .unwrap()
                    .num_params(),
                value.num_params(),
            ),
        ];
        for (c, e) in pairs {
            let ratio = c as f64 / e as f64;
            assert!((0.85..=1.15).contains(&ratio), "CNN {c} vs equivariant {e}");
        }
    }

    #[test]
    fn actors_are_equivariant_at_90_degrees() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(1);
        for std in [ActorStd::StateDependent, ActorStd::Learned { init: -1.0 }] {
            let actor = build_actor(NetKind::Equivariant, small(), std, &mut rng, &device).unwrap();
            for scale in [Output, Spread] {
                let report = check_actor(&actor, small(), scale, &options(), &device).unwrap();
                assert!(report.max_exact_rel() < TOL, "{std:?} {scale:?}\n{report}");
                let greedy = check_greedy(&actor, small(), scale, &options(), &device).unwrap();
                assert!(greedy.max_exact_rel() < TOL, "{std:?} {scale:?}\n{greedy}");
                assert!(error_at(&report, 90).exact && !error_at(&report, 45).exact);
            }
            // Not vacuous: a quarter turn really moves (dx, dy) — the
            // outputs at s and g·s differ — and the CNN fails the same check.
            let x = rng.uniform([2, 2, 32, 32], -1.0, 1.0, &device);
            // A quarter turn as displayed: out[r][c] = in[c][H − 1 − r].
            let turned = x.clone().flip([3]).swap_dims(2, 3);
            let (a, b) = (values(actor.greedy(x)), values(actor.greedy(turned)));
            // (dx, dy) ↦ (−dy, dx); p, dz, dθ unchanged.
            for s in 0..2 {
                let (a, b) = (&a[s * 5..s * 5 + 5], &b[s * 5..s * 5 + 5]);
                let expected = [a[0], -a[2], a[1], a[3], a[4]];
                for (x, y) in b.iter().zip(expected) {
                    assert!((x - y).abs() < 1e-5, "{b:?} vs {expected:?}");
                }
                assert!((a[1] - b[1]).abs() > 1e-6, "(dx, dy) did not move: {a:?}");
            }
            let cnn = build_actor(NetKind::Cnn, small(), std, &mut rng, &device).unwrap();
            let report = check_actor(&cnn, small(), Output, &options(), &device).unwrap();
            assert!(report.max_exact_rel() > 1e-2, "CNN\n{report}");
        }
    }

    #[test]
    fn critic_and_value_are_invariant_at_90_degrees() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(2);
        let critic = build_critic(NetKind::Equivariant, small(), &mut rng, &device).unwrap();
        let value = build_value(NetKind::Equivariant, small(), &mut rng, &device).unwrap();
        for scale in [Output, Spread] {
            for k in [1, 4] {
                let report = check_critic(&critic, small(), k, scale, &options(), &device).unwrap();
                assert!(report.max_exact_rel() < TOL, "K = {k} {scale:?}\n{report}");
            }
            let report = check_value(&value, small(), scale, &options(), &device).unwrap();
            assert!(report.max_exact_rel() < TOL, "{scale:?}\n{report}");
        }

        // Not vacuous: Q depends on the state and on (dx, dy), and the CNN fails.
        let obs = rng.uniform([2, 2, 32, 32], 0.0, 0.3, &device);
        let actions = rng.uniform([2, 5], -1.0, 1.0, &device);
        let (q, _) = critic.forward(obs.clone(), actions.clone());
        let q = values(q);
        assert!((q[0] - q[1]).abs() > 1e-6, "{q:?}");
        let swapped = Tensor::cat(
            vec![
                actions.clone().slice([0..2, 0..1]),
                actions.clone().slice([0..2, 2..3]),
                actions.clone().slice([0..2, 1..2]),
                actions.slice([0..2, 3..5]),
            ],
            1,
        );
        let q_swapped = values(critic.forward(obs.clone(), swapped).0);
        assert!((q[0] - q_swapped[0]).abs() > 1e-7, "{q:?} {q_swapped:?}");
        let v = values(value.forward(obs));
        assert!((v[0] - v[1]).abs() > 1e-7, "{v:?}");
        let cnn = build_critic(NetKind::Cnn, small(), &mut rng, &device).unwrap();
        let report = check_critic(&cnn, small(), 2, Spread, &options(), &device).unwrap();
        assert!(report.max_exact_rel() > 1e-2, "CNN\n{report}");
        let cnn = build_value(NetKind::Cnn, small(), &mut rng, &device).unwrap();
        let report = check_value(&cnn, small(), Spread, &options(), &device).unwrap();
        assert!(report.max_exact_rel() > 1e-2, "CNN\n{report}");
    }

    /// `nets.critic_head_width` widens only the Q heads: each 1 × 1 head gains
    /// h·(8n + 5) weights (8 per regular input field, 1 per trivial, 2 for ρ1)
    /// plus h biases and h pooled weights per field, and stays invariant.
    #[test]
    fn a_wider_q_head_adds_its_parameters_and_stays_invariant() {
        let device = Device::flex();
        let wide = NetShape {
            critic_head: 32,
            ..small()
        };
        let mut rng = AgentRng::seed_from_u64(2);
        let base = build_critic(NetKind::Equivariant, small(), &mut rng, &device).unwrap();
        let critic = build_critic(NetKind::Equivariant, wide, &mut rng, &device).unwrap();
        let (n, extra) = (small().n_hidden, 32 - small().critic_head);
        assert_eq!(
            critic.num_params() - base.num_params(),
            2 * extra * (8 * n + 7)
        );
        for k in [1, 4] {
            let report = check_critic(&critic, small(), k, Spread, &options(), &device).unwrap();
            assert!(report.max_exact_rel() < TOL, "K = {k}\n{report}");
        }
    }

    /// `nets.actor_width` widens the actor alone: its parameters are those
    /// of an actor built at n = actor_width, it stays equivariant, and the
    /// critic and value of the same shape keep n_hidden.
    #[test]
    fn a_wider_actor_is_the_actor_of_that_width_and_nothing_else_changes() {
        let device = Device::flex();
        let wide = NetShape {
            actor_width: 2 * small().n_hidden,
            ..small()
        };
        let same_width = NetShape {
            n_hidden: wide.actor_width,
            actor_width: wide.actor_width,
            ..small()
        };
        let mut rng = AgentRng::seed_from_u64(5);
        for std in [ActorStd::StateDependent, ActorStd::Learned { init: -1.0 }] {
            let a = build_actor(NetKind::Equivariant, wide, std, &mut rng, &device).unwrap();
            let b = build_actor(NetKind::Equivariant, same_width, std, &mut rng, &device).unwrap();
            let narrow =
                build_actor(NetKind::Equivariant, small(), std, &mut rng, &device).unwrap();
            assert_eq!(a.num_params(), b.num_params());
            assert!(a.num_params() > 2 * narrow.num_params());
            let report = check_actor(&a, small(), Spread, &options(), &device).unwrap();
            assert!(report.max_exact_rel() < TOL, "{report}");
        }
        let critic = |shape| {
            build_critic(
                NetKind::Equivariant,
                shape,
                &mut AgentRng::seed_from_u64(1),
                &device,
            )
        };
        assert_eq!(
            critic(wide).unwrap().num_params(),
            critic(small()).unwrap().num_params()
        );
        let value = |shape| {
            build_value(
                NetKind::Equivariant,
                shape,
                &mut AgentRng::seed_from_u64(1),
                &device,
            )
        };
        assert_eq!(
            value(wide).unwrap().num_params(),
            value(small()).unwrap().num_params()
        );
    }

    /// Other sizes and groups: H 64 and 128 (n 8) with C8, and C4 at H 32.
    #[test]
    fn every_input_size_is_equivariant() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(3);
        let opts = CheckOptions {
            batch: 1,
            ..options()
        };
        for (obs_size, n_hidden, group_order) in [(64, 8, 8), (128, 8, 8), (32, 8, 4)] {
            let shape = NetShape {
                obs_size,
                n_hidden,
                critic_head: n_hidden,
                actor_width: n_hidden,
                group: Group::Cyclic(group_order),
                ..NetShape::paper()
            };
            let kind = NetKind::Equivariant;
            let std = ActorStd::StateDependent;
            let actor = build_actor(kind, shape, std, &mut rng, &device).unwrap();
            let r = check_actor(&actor, shape, Output, &opts, &device).unwrap();
            assert!(r.max_exact_rel() < TOL, "{shape:?}\n{r}");
            let critic = build_critic(kind, shape, &mut rng, &device).unwrap();
            let r = check_critic(&critic, shape, 2, Output, &opts, &device).unwrap();
            assert!(r.max_exact_rel() < TOL, "{shape:?}\n{r}");
            let value = build_value(kind, shape, &mut rng, &device).unwrap();
            let r = check_value(&value, shape, Output, &opts, &device).unwrap();
            assert!(r.max_exact_rel() < TOL, "{shape:?}\n{r}");
        }
    }

    #[test]
    fn k_actions_per_state_score_like_one_at_a_time() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(5);
        let critic = build_critic(NetKind::Equivariant, small(), &mut rng, &device).unwrap();
        let (b, k) = (3, 4);
        let obs = rng.uniform([b, 2, 32, 32], 0.0, 0.3, &device);
        let actions = rng.uniform([b * k, 5], -1.0, 1.0, &device);
        let features = critic.encode(obs.clone());
        assert_eq!(features.tensor.dims(), [b, 16 * 8]);
        let (q1, q2) = critic.q_from_features(&features, actions.clone());
        let (q1, q2) = (values(q1), values(q2));
        for j in 0..k {
            let rows: Vec<i64> = (0..b).map(|s| (s * k + j) as i64).collect();
            let idx = Tensor::<1, burn::tensor::Int>::from_data(rows.as_slice(), &device);
            let (p1, p2) = critic.forward(obs.clone(), actions.clone().select(0, idx));
            let (p1, p2) = (values(p1), values(p2));
            for s in 0..b {
                assert!((p1[s] - q1[s * k + j]).abs() < 1e-5);
                assert!((p2[s] - q2[s * k + j]).abs() < 1e-5);
            }
        }
        // The twin heads are initialised independently.
        assert!((q1[0] - q2[0]).abs() > 1e-7);
    }

    /// An equivariant agent saved and loaded mid-run continues exactly: the
    /// steerable coefficients round-trip, the constant bases are rebuilt, and
    /// the filter caches of the loaded targets start empty. The D4 IQL agent
    /// (actor, critic and value over D4) reads its group back from the
    /// checkpoint's config.json.
    #[test]
    fn equivariant_agents_resume_exactly() {
        use crate::algos::Agent;
        use crate::checkpoint::Checkpoints;
        use crate::testutil::fixed_batch;
        let device = Device::flex();
        let d4 = ["nets.group=dihedral", "nets.group_order=4"];
        for (algo, extra) in [("cql", &[][..]), ("iql", &[]), ("bc", &[]), ("iql", &d4)] {
            let mut overrides = vec![format!("algo={algo}")];
            overrides.extend(extra.iter().map(|s| s.to_string()));
            let cfg = crate::config::load_config("tiny", &overrides).unwrap();
            let algo = format!("{algo}-{}", cfg.nets.group());
            let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
            let data: Vec<_> = (0..4)
                .map(|i| fixed_batch(40 + i, b, h, &device).0)
                .collect();
            let mut straight = Agent::new(&cfg, &device).unwrap();
            let mut expected = Vec::new();
            for batch in &data {
                expected = straight.update(batch).unwrap();
            }
            let mut first = Agent::new(&cfg, &device).unwrap();
            for batch in &data[..2] {
                first.update(batch).unwrap();
            }
            let dir = std::env::temp_dir()
                .join(format!("equirl-equi-resume-{algo}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            let checkpoints = Checkpoints::new(&dir, 1);
            checkpoints
                .save(&first, &cfg, &serde_json::Value::Null)
                .unwrap();
            let mut resumed = checkpoints.load_latest(&device).unwrap().unwrap().agent;
            let mut got = Vec::new();
            for batch in &data[2..] {
                got = resumed.update(batch).unwrap();
            }
            assert_eq!(got, expected, "{algo}");
            let obs = data[0].obs.clone();
            assert_eq!(
                values(resumed.actor().forward(obs.clone()).mean),
                values(straight.actor().forward(obs).mean),
                "{algo}"
            );
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }

    /// D4 at 32 px, n 8, with the side view's 5 input channels.
    fn d4_side() -> NetShape {
        NetShape {
            obs_size: 32,
            n_hidden: 8,
            critic_head: 8,
            actor_width: 8,
            group: Group::Dihedral(4),
            ..NetShape::paper()
        }
        .with_in_channels(5)
    }

    /// The grid-exact elements of the D8 check group are exactly D4's: the
    /// quarter turns and the four mirrors (after 0°, 90°, 180°, 270°).
    fn assert_exact_elements_are_d4(report: &equirl_nn::EquivarianceReport) {
        let exact: Vec<GroupElement> = report
            .errors
            .iter()
            .filter(|e| e.exact)
            .map(|e| e.element)
            .collect();
        let d4: Vec<GroupElement> = Group::Dihedral(4)
            .elements()
            .into_iter()
            .map(|g| GroupElement {
                flip: g.flip,
                rotation: 2 * g.rotation,
            })
            .collect();
        assert_eq!(report.group, Group::Dihedral(8));
        assert_eq!(exact, d4);
    }

    /// Each of (p, dx, dy, dz, dθ) times ±1: how a mirror acts on an action.
    fn signs(rows: usize, s: [f32; 5], device: &Device) -> Tensor<2> {
        Tensor::<1>::from_floats(s, device)
            .unsqueeze_dim::<2>(0)
            .repeat_dim(0, rows)
    }

    /// π(g·s) = g·π(s) for every g in D4, to float precision, with 5 input
    /// channels; by hand: a mirrored image (columns reversed) gives the
    /// greedy action (p, −dx, dy, dz, −dθ), a quarter turn (p, −dy, dx, dz,
    /// dθ); the CNN fails the same check.
    #[test]
    fn d4_actors_are_equivariant_under_every_element() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(11);
        let shape = d4_side();
        for std in [ActorStd::StateDependent, ActorStd::Learned { init: -1.0 }] {
            let actor = build_actor(NetKind::Equivariant, shape, std, &mut rng, &device).unwrap();
            for scale in [Output, Spread] {
                let report = check_actor(&actor, shape, scale, &options(), &device).unwrap();
                assert!(report.max_exact_rel() < TOL, "{std:?} {scale:?}\n{report}");
                assert_exact_elements_are_d4(&report);
                let greedy = check_greedy(&actor, shape, scale, &options(), &device).unwrap();
                assert!(greedy.max_exact_rel() < TOL, "{std:?} {scale:?}\n{greedy}");
            }
            let x = rng.uniform([2, 5, 32, 32], -1.0, 1.0, &device);
            let mirrored = x.clone().flip([3]);
            let turned = x.clone().flip([3]).swap_dims(2, 3);
            let a = values(actor.greedy(x));
            let (m, t) = (values(actor.greedy(mirrored)), values(actor.greedy(turned)));
            for s in 0..2 {
                let (a, m, t) = (
                    &a[s * 5..s * 5 + 5],
                    &m[s * 5..s * 5 + 5],
                    &t[s * 5..s * 5 + 5],
                );
                let want_m = [a[0], -a[1], a[2], a[3], -a[4]];
                let want_t = [a[0], -a[2], a[1], a[3], a[4]];
                for (got, want) in [(m, want_m), (t, want_t)] {
                    for (x, y) in got.iter().zip(want) {
                        assert!((x - y).abs() < 1e-5, "{got:?} vs {want:?}");
                    }
                }
                // Not vacuous: dx and dθ are not 0, so their signs were tested.
                assert!(a[1].abs() > 1e-6 && a[4].abs() > 1e-6, "{a:?}");
            }
        }
        let cnn = build_actor(
            NetKind::Cnn,
            shape,
            ActorStd::StateDependent,
            &mut rng,
            &device,
        )
        .unwrap();
        let report = check_actor(&cnn, shape, Output, &options(), &device).unwrap();
        let mirror = crate::nets::check::worst_error(&report, true, true).unwrap();
        assert!(mirror > 1e-2, "CNN\n{report}");
    }

    /// In the side view's frame the image mirror is the world's y ↦ −y
    /// mirror: the D4 actor's world-frame greedy action on the mirrored image
    /// is (p, dx, −dy, dz, −dθ), and the critic scores a mirrored state with
    /// that action as the original; the image-space checks still hold.
    #[test]
    fn side_view_d4_nets_mirror_world_y() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(13);
        let shape = d4_side().with_frame(PlaneFrame::QuarterTurn);
        let actor = build_actor(
            NetKind::Equivariant,
            shape,
            ActorStd::Learned { init: -1.0 },
            &mut rng,
            &device,
        )
        .unwrap();
        let critic = build_critic(NetKind::Equivariant, shape, &mut rng, &device).unwrap();
        let report = check_actor(&actor, shape, Output, &options(), &device).unwrap();
        assert!(report.max_exact_rel() < TOL, "{report}");
        let report = check_critic(&critic, shape, 2, Output, &options(), &device).unwrap();
        assert!(report.max_exact_rel() < TOL, "{report}");

        let x = rng.uniform([2, 5, 32, 32], 0.0, 1.0, &device);
        let mirrored = x.clone().flip([3]);
        let a = values(actor.greedy(x.clone()));
        let m = values(actor.greedy(mirrored.clone()));
        for s in 0..2 {
            let (a, m) = (&a[s * 5..s * 5 + 5], &m[s * 5..s * 5 + 5]);
            let want = [a[0], a[1], -a[2], a[3], -a[4]];
            for (got, want) in m.iter().zip(want) {
                assert!((got - want).abs() < 1e-5, "{m:?} vs {want:?}");
            }
            assert!(a[1].abs() > 1e-6 && a[2].abs() > 1e-6, "{a:?}");
        }

        let actions = rng.uniform([2, 5], -1.0, 1.0, &device);
        let q = values(critic.forward(x, actions.clone()).0);
        let world_mirror = actions * signs(2, [1., 1., -1., 1., -1.], &device);
        let q_m = values(critic.forward(mirrored, world_mirror).0);
        let scale = q.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-3);
        for s in 0..2 {
            assert!((q[s] - q_m[s]).abs() < 1e-5 * scale, "{q:?} vs {q_m:?}");
        }
    }

    /// Q(g·s, g·a) = Q(s, a) and V(g·s) = V(s) for every g in D4, to float
    /// precision, with 5 input channels. Q of a mirrored state with its
    /// action mirrored as the field types say (dx and dθ negated) is Q of
    /// the original; with dθ left as it was (typed trivial, as the authors'
    /// offline-RL code did) it is not. The CNNs fail the same checks.
    #[test]
    fn d4_critic_and_value_are_invariant_under_every_element() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(12);
        let shape = d4_side();
        let critic = build_critic(NetKind::Equivariant, shape, &mut rng, &device).unwrap();
        let value = build_value(NetKind::Equivariant, shape, &mut rng, &device).unwrap();
        for scale in [Output, Spread] {
            for k in [1, 3] {
                let report = check_critic(&critic, shape, k, scale, &options(), &device).unwrap();
                assert!(report.max_exact_rel() < TOL, "K = {k} {scale:?}\n{report}");
                assert_exact_elements_are_d4(&report);
            }
            let report = check_value(&value, shape, scale, &options(), &device).unwrap();
            assert!(report.max_exact_rel() < TOL, "{scale:?}\n{report}");
            assert_exact_elements_are_d4(&report);
        }

        let obs = rng.uniform([3, 5, 32, 32], 0.0, 0.3, &device);
        let actions = rng.uniform([3, 5], -1.0, 1.0, &device);
        let mirrored = obs.clone().flip([3]);
        let q = values(critic.forward(obs.clone(), actions.clone()).0);
        let mirror_action = actions.clone() * signs(3, [1., -1., 1., 1., -1.], &device);
        let q_m = values(critic.forward(mirrored.clone(), mirror_action).0);
        let dtheta_kept = actions * signs(3, [1., -1., 1., 1., 1.], &device);
        let q_kept = values(critic.forward(mirrored.clone(), dtheta_kept).0);
        let scale = q.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-3);
        for s in 0..3 {
            assert!((q[s] - q_m[s]).abs() < 1e-5 * scale, "{q:?} vs {q_m:?}");
        }
        let moved = (0..3)
            .map(|s| (q[s] - q_kept[s]).abs())
            .fold(0f32, f32::max);
        assert!(moved > 1e-6, "dθ's sign does not reach Q: {q:?} {q_kept:?}");
        let (v, v_m) = (values(value.forward(obs)), values(value.forward(mirrored)));
        for (a, b) in v.iter().zip(&v_m) {
            assert!((a - b).abs() < 1e-5 * a.abs().max(1e-3), "{v:?} vs {v_m:?}");
        }

        let cnn = build_critic(NetKind::Cnn, shape, &mut rng, &device).unwrap();
        let report = check_critic(&cnn, shape, 2, Spread, &options(), &device).unwrap();
        let mirror = crate::nets::check::worst_error(&report, true, true).unwrap();
        assert!(mirror > 1e-2, "CNN\n{report}");
        let cnn = build_value(NetKind::Cnn, shape, &mut rng, &device).unwrap();
        let report = check_value(&cnn, shape, Spread, &options(), &device).unwrap();
        let mirror = crate::nets::check::worst_error(&report, true, true).unwrap();
        assert!(mirror > 1e-2, "CNN\n{report}");
    }

    /// D4 nets with 5 input channels save to SafeTensors (as checkpoints
    /// do) and load into a differently initialised net of the same shape,
    /// which then computes exactly what the saved one did.
    #[test]
    fn d4_nets_round_trip_through_their_weights_file() {
        use burn::store::{ModuleSnapshot, SafetensorsStore};
        let device = Device::flex();
        let shape = d4_side();
        let dir = crate::testutil::empty_temp_dir("equi-d4-weights");
        let obs = AgentRng::seed_from_u64(0).uniform([2, 5, 32, 32], 0.0, 0.3, &device);
        let actions = AgentRng::seed_from_u64(1).uniform([2, 5], -1.0, 1.0, &device);
        fn round_trip<M: Module>(saved: &M, fresh: M, path: &std::path::Path) -> M {
            let mut store = SafetensorsStore::from_file(path).overwrite(true);
            saved.save_into(&mut store).unwrap();
            let mut loaded = fresh;
            let result = loaded
                .load_from(&mut SafetensorsStore::from_file(path))
                .unwrap();
            assert!(result.unused.is_empty(), "{:?}", result.unused);
            loaded
        }
        let kind = NetKind::Equivariant;
        let std = ActorStd::Learned { init: -1.0 };
        let net = |seed| AgentRng::seed_from_u64(seed);
        let a = build_actor(kind, shape, std, &mut net(2), &device).unwrap();
        let b = build_actor(kind, shape, std, &mut net(3), &device).unwrap();
        let before = values(b.forward(obs.clone()).mean);
        let b = round_trip(&a, b, &dir.join("actor.safetensors"));
        let want = values(a.forward(obs.clone()).mean);
        assert_eq!(values(b.forward(obs.clone()).mean), want);
        assert_ne!(before, want);
        let a = build_critic(kind, shape, &mut net(2), &device).unwrap();
        let b = build_critic(kind, shape, &mut net(3), &device).unwrap();
        let b = round_trip(&a, b, &dir.join("critic.safetensors"));
        let (qa, qb) = (
            a.forward(obs.clone(), actions.clone()),
            b.forward(obs.clone(), actions),
        );
        assert_eq!(values(qa.0), values(qb.0));
        assert_eq!(values(qa.1), values(qb.1));
        let a = build_value(kind, shape, &mut net(2), &device).unwrap();
        let b = build_value(kind, shape, &mut net(3), &device).unwrap();
        let b = round_trip(&a, b, &dir.join("value.safetensors"));
        assert_eq!(values(a.forward(obs.clone())), values(b.forward(obs)));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The latent-symmetry paper's side-view nets at the paper preset's
    /// sizes: D4, H 128, n 64, 5 input channels. e2cnn 0.2.3 gives the same
    /// counts for the same field types (`tools/e2cnn_param_counts.py`). Next
    /// to C8's with 2 channels, the first layer has 144 more (a D4 and a C8
    /// regular field both have 8 channels, and their bases between regular
    /// fields have the same dimensions at every kernel size used), and the
    /// actors' heads one less: dθ, a pseudo-scalar, gets no bias.
    #[test]
    fn d4_side_view_parameter_counts_match_e2cnn() {
        let device = Device::flex();
        let shape = NetShape {
            group: Group::Dihedral(4),
            ..NetShape::paper()
        }
        .with_in_channels(5);
        let mut rng = AgentRng::seed_from_u64(0);
        let kind = NetKind::Equivariant;
        let encoder = EquiEncoder::new(shape, &mut rng, &device).unwrap();
        assert_eq!(encoder.num_params(), 1_112_680);
        let learned = ActorStd::Learned { init: -1.0 };
        let iql_actor = build_actor(kind, shape, learned, &mut rng, &device).unwrap();
        let sac_actor =
            build_actor(kind, shape, ActorStd::StateDependent, &mut rng, &device).unwrap();
        let critic = build_critic(kind, shape, &mut rng, &device).unwrap();
        let value = build_value(kind, shape, &mut rng, &device).unwrap();
        assert_eq!(iql_actor.num_params(), 1_113_007);
        assert_eq!(sac_actor.num_params(), 1_113_327);
        assert_eq!(critic.num_params(), 1_179_114);
        assert_eq!(value.num_params(), 1_145_577);
        // The action head's types: dθ is the pseudo-scalar, the only field
        // without a bias besides (dx, dy).
        let Actor::Equivariant(a) = &iql_actor else {
            unreachable!()
        };
        assert_eq!(
            a.head().out_type().to_string(),
            "1xtrivial+1xirrep1,1+1xtrivial+1xirrep1,0"
        );
    }

    #[test]
    fn same_seed_same_network() {
        let device = Device::flex();
        let build = |seed| {
            let mut rng = AgentRng::seed_from_u64(seed);
            build_value(NetKind::Equivariant, small(), &mut rng, &device).unwrap()
        };
        let obs = Tensor::<4>::ones([2, 2, 32, 32], &device);
        let v = |net: Value| values(net.forward(obs.clone()));
        assert_eq!(v(build(7)), v(build(7)));
        assert_ne!(v(build(7)), v(build(8)));
    }

    #[test]
    fn kinds_are_reported_and_bad_shapes_refused() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(6);
        let shape = small();
        let actor = build_actor(
            NetKind::Equivariant,
            shape,
            ActorStd::StateDependent,
            &mut rng,
            &device,
        )
        .unwrap();
        assert!(matches!(actor, Actor::Equivariant(_)));
        assert_eq!(actor.kind(), NetKind::Equivariant);
        let critic = build_critic(NetKind::Cnn, shape, &mut rng, &device).unwrap();
        assert!(matches!(critic, Critic::Cnn(_)));
        // C2 has no 2-dimensional irrep for (dx, dy).
        let c2 = NetShape {
            group: Group::Cyclic(2),
            ..shape
        };
        let e = build_critic(NetKind::Equivariant, c2, &mut rng, &device)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("(dx, dy)"), "{e}");
        let e = build_value(
            NetKind::Equivariant,
            NetShape {
                obs_size: 48,
                ..shape
            },
            &mut rng,
            &device,
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("48"), "{e}");
    }
}
