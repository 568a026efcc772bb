//! Measured equivariance of the networks, for tests and `equirl nets`.
//!
//! Each check wraps a network (of either kind) as a function of geometric
//! tensors and hands it to `equirl_nn::check_equivariance_multi`, which
//! compares f(g·x) with g·f(x) for every element of the check group:
//!
//! - actor: observation (C trivial fields) → mean (the action's fields in
//!   network order: trivial + ρ1 + trivial + pseudo-scalar, see
//!   [`action_type`]) and log-std (5 trivial): π(gs) = gπ(s);
//! - greedy action tanh(mean), typed like the mean;
//! - critic: (observation, K actions per state, each typed like the mean)
//!   → both heads' Q values (2K trivial), through `encode` and
//!   `q_from_features`: Q(gs, ga) = Q(s, a);
//! - value: observation → V (1 trivial): V(gs) = V(s).
//!
//! A group element moves the observation's pixels (a quarter turn is
//! `numpy.rot90`, the mirror reverses the columns) and acts on an action by
//! its field types: (dx, dy) by the 2 × 2 matrix of the plane, dθ by the
//! sign of the element (−1 for the mirrors), p and dz not at all. The
//! networks' actions are in the world frame, so the checks turn them into
//! the image's frame first ([`NetShape::frame`], [`super::PlaneFrame`]):
//! the symmetry checked is the image's.
//!
//! The check group depends only on the family of the network's group
//! ([`check_group`]): C8 for C_N networks, whatever N, and D8 for D_N ones,
//! so the 90° rotations and the grid-aligned mirrors (exact pixel
//! permutations) and the 45° elements (interpolated) are reported for every
//! network; a CNN is measured the same way and shows how far from
//! equivariant it is. Networks must live on `device` without autodiff.
//!
//! Errors are relative to the outputs ([`ErrorScale::Output`], nn's
//! definition) or to their spread over the batch ([`ErrorScale::Spread`]):
//! a freshly initialised network's scalar output can be mostly a constant
//! (a CNN value net's bias), which makes any error look small next to it;
//! centring the outputs over the batch (a linear map that commutes with every
//! g, so the check stays valid) measures the error against how much the
//! output actually depends on the input.

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use equirl_nn::check::ElementError;
use equirl_nn::{
    CheckOptions, EquivarianceReport, FieldType, GSpace, GeometricTensor, Group, GroupElement,
    InputSpec, check_equivariance_multi,
};

use super::equi::action_type;
use super::{
    ACTION_DIM, Actor, ActorStd, Critic, CriticFeatures, NetShape, Value, build_actor,
    build_critic, build_value,
};
use crate::config::{AlgoKind, NetKind, RunConfig};
use crate::error::AgentError;
use crate::rng::AgentRng;

/// Rotation order of the group every check uses (45° steps).
pub const CHECK_GROUP_ORDER: usize = 8;

/// The group the networks of group `group` are checked over: C8 for C_N,
/// D8 for D_N. Both contain every element of C4, C8 and D4, and their 45°
/// rotations show what an interpolated rotation does to a network (a C8
/// network is equivariant to them up to interpolation, a C4 or D4 one is
/// not designed to be).
pub fn check_group(group: Group) -> Group {
    if group.has_flips() {
        Group::Dihedral(CHECK_GROUP_ORDER)
    } else {
        Group::Cyclic(CHECK_GROUP_ORDER)
    }
}

fn check_gspace(shape: NetShape) -> GSpace {
    GSpace::new(check_group(shape.group))
}

fn nn_error(what: &'static str) -> impl Fn(equirl_nn::NnError) -> AgentError {
    move |source| AgentError::Network {
        what: format!("checking {what}"),
        source: Box::new(source),
    }
}

fn obs_input(shape: NetShape) -> InputSpec {
    InputSpec {
        ty: FieldType::trivial(check_gspace(shape), shape.in_channels),
        size: shape.obs_size,
    }
}

/// What a check's errors are relative to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorScale {
    /// The outputs as they are: max |g·f(x)| (and their ℓ2 norm).
    Output,
    /// The outputs minus their mean over the batch (needs a batch ≥ 2).
    Spread,
}

/// A `[B, C]` tensor as a 1 × 1 geometric tensor of type `ty`, centred over
/// the batch for [`ErrorScale::Spread`].
fn pixel(x: Tensor<2>, ty: &FieldType, scale: ErrorScale) -> equirl_nn::Result<GeometricTensor> {
    let [b, c] = x.dims();
    let x = match scale {
        ErrorScale::Output => x,
        ErrorScale::Spread => x.clone() - x.mean_dim(0),
    };
    GeometricTensor::new(x.reshape([b, c, 1, 1]), ty.clone())
}

/// π(gs) = gπ(s) for mean and log-std together, on observations of
/// `shape` (its side, channels and group).
pub fn check_actor(
    actor: &Actor,
    shape: NetShape,
    scale: ErrorScale,
    options: &CheckOptions,
    device: &Device,
) -> Result<EquivarianceReport, AgentError> {
    let gs = check_gspace(shape);
    let out_type = action_type(gs)? + FieldType::trivial(gs, ACTION_DIM);
    check_equivariance_multi(
        |mut xs| {
            let out = actor.forward(xs.remove(0).into_tensor());
            pixel(
                Tensor::cat(vec![shape.frame.to_image(out.mean), out.log_std], 1),
                &out_type,
                scale,
            )
        },
        &[obs_input(shape)],
        options,
        device,
    )
    .map_err(nn_error("the actor"))
}

/// The greedy action tanh(mean) transforms like the action. Exact at 90°
/// and under the grid-aligned mirrors (their action on the fields permutes
/// and negates components, which commutes with tanh); at 45° the squashing
/// itself breaks it.
pub fn check_greedy(
    actor: &Actor,
    shape: NetShape,
    scale: ErrorScale,
    options: &CheckOptions,
    device: &Device,
) -> Result<EquivarianceReport, AgentError> {
    let out_type = action_type(check_gspace(shape))?;
    check_equivariance_multi(
        |mut xs| {
            let greedy = actor.greedy(xs.remove(0).into_tensor());
            pixel(shape.frame.to_image(greedy), &out_type, scale)
        },
        &[obs_input(shape)],
        options,
        device,
    )
    .map_err(nn_error("the greedy policy"))
}

/// Q(gs, ga) = Q(s, a) for both heads, scoring `actions_per_state` actions
/// per state on one encoding (the `q_from_features` path CQL uses).
pub fn check_critic(
    critic: &Critic,
    shape: NetShape,
    actions_per_state: usize,
    scale: ErrorScale,
    options: &CheckOptions,
    device: &Device,
) -> Result<EquivarianceReport, AgentError> {
    let gs = check_gspace(shape);
    let k = actions_per_state.max(1);
    let one = action_type(gs)?;
    let reprs = (0..k).flat_map(|_| one.reprs().iter().cloned()).collect();
    let actions_type = FieldType::new(gs, reprs).map_err(nn_error("actions"))?;
    let out_type = FieldType::trivial(gs, 2 * k);
    let inputs = [
        obs_input(shape),
        InputSpec {
            ty: actions_type,
            size: 1,
        },
    ];
    check_equivariance_multi(
        |mut xs| {
            let actions = xs.remove(1).into_tensor();
            let b = actions.dims()[0];
            let actions = shape.frame.to_world(actions.reshape([b * k, ACTION_DIM]));
            let features: CriticFeatures = critic.encode(xs.remove(0).into_tensor());
            let (q1, q2) = critic.q_from_features(&features, actions);
            pixel(
                Tensor::cat(vec![q1.reshape([b, k]), q2.reshape([b, k])], 1),
                &out_type,
                scale,
            )
        },
        &inputs,
        options,
        device,
    )
    .map_err(nn_error("the critic"))
}

/// V(gs) = V(s).
pub fn check_value(
    value: &Value,
    shape: NetShape,
    scale: ErrorScale,
    options: &CheckOptions,
    device: &Device,
) -> Result<EquivarianceReport, AgentError> {
    let out_type = FieldType::trivial(check_gspace(shape), 1);
    check_equivariance_multi(
        |mut xs| {
            let v = value.forward(xs.remove(0).into_tensor());
            let b = v.dims()[0];
            pixel(v.reshape([b, 1]), &out_type, scale)
        },
        &[obs_input(shape)],
        options,
        device,
    )
    .map_err(nn_error("the value network"))
}

/// The measured error of the rotation by `degrees` (a multiple of 45°).
///
/// # Panics
/// If the report has no element at that angle.
pub fn error_at(report: &EquivarianceReport, degrees: usize) -> &ElementError {
    error_of(report, element_at(degrees, false))
}

/// The measured error of the mirror composed after the rotation by
/// `degrees` (a multiple of 45°): `flip·rot`, i.e. rotate, then x ↦ −x.
///
/// # Panics
/// If the report has no such element (a cyclic check group has none).
pub fn mirror_error_at(report: &EquivarianceReport, degrees: usize) -> &ElementError {
    error_of(report, element_at(degrees, true))
}

fn element_at(degrees: usize, flip: bool) -> GroupElement {
    let step = 360 / CHECK_GROUP_ORDER;
    assert!(
        degrees.is_multiple_of(step),
        "error_at: {degrees}° is not a multiple of {step}°"
    );
    GroupElement {
        flip,
        rotation: degrees / step % CHECK_GROUP_ORDER,
    }
}

/// The measured error of element `g`.
///
/// # Panics
/// If the report has no entry for `g`.
pub fn error_of(report: &EquivarianceReport, g: GroupElement) -> &ElementError {
    report
        .errors
        .iter()
        .find(|e| e.element == g)
        .unwrap_or_else(|| panic!("error_of: no element {g} in the {} report", report.group))
}

/// The largest `max_rel` over the report's elements that are mirrors
/// (`mirrors`) or rotations (`!mirrors`) and grid-exact (`exact`) or
/// interpolated (`!exact`); `None` when there are none (the mirrors of a
/// cyclic check group).
pub fn worst_error(report: &EquivarianceReport, mirrors: bool, exact: bool) -> Option<f64> {
    report
        .errors
        .iter()
        .filter(|e| e.element.flip == mirrors && e.exact == exact)
        .map(|e| e.max_rel)
        .reduce(f64::max)
}

/// One network of an algorithm with its size and measured equivariance.
#[derive(Debug, Clone)]
pub struct NetworkReport {
    /// `actor`, `actor greedy` (the tanh-squashed mean), `critic` or `value`.
    pub role: &'static str,
    /// Equivariant or CNN.
    pub kind: NetKind,
    /// Learnable parameters (for `actor greedy`, the actor's).
    pub params: usize,
    /// What the check compares (output types, actions per state).
    pub checked: String,
    /// Errors per element of the check group ([`check_group`]: C8 or D8),
    /// relative to the outputs.
    pub report: EquivarianceReport,
    /// The same, relative to the outputs' spread over the batch.
    pub spread: EquivarianceReport,
}

impl NetworkReport {
    fn new(
        role: &'static str,
        kind: NetKind,
        params: usize,
        checked: String,
        check: impl Fn(ErrorScale) -> Result<EquivarianceReport, AgentError>,
    ) -> Result<Self, AgentError> {
        Ok(Self {
            role,
            kind,
            params,
            checked,
            report: check(ErrorScale::Output)?,
            spread: check(ErrorScale::Spread)?,
        })
    }

    /// The error of the rotation by `degrees` (a multiple of 45°), relative to the outputs.
    pub fn error_at(&self, degrees: usize) -> &ElementError {
        error_at(&self.report, degrees)
    }

    /// The error of the rotation by `degrees`, relative to the outputs' spread.
    pub fn spread_error_at(&self, degrees: usize) -> &ElementError {
        error_at(&self.spread, degrees)
    }

    /// The error of the mirror after the rotation by `degrees`, relative to
    /// the outputs (the check group must be dihedral).
    pub fn mirror_error_at(&self, degrees: usize) -> &ElementError {
        mirror_error_at(&self.report, degrees)
    }

    /// The check group.
    pub fn group(&self) -> Group {
        self.report.group
    }
}

/// The actor `config`'s algorithm starts from, for observations of `shape`:
/// the first network drawn from `config.seed`, as in `Agent::new`.
pub fn initial_actor(
    config: &RunConfig,
    shape: NetShape,
    device: &Device,
) -> Result<Actor, AgentError> {
    draw_actor(
        config,
        shape,
        &mut AgentRng::seed_from_u64(config.seed),
        device,
    )
}

fn draw_actor(
    config: &RunConfig,
    shape: NetShape,
    rng: &mut AgentRng,
    device: &Device,
) -> Result<Actor, AgentError> {
    // IQL and BC learn a state-independent std; the SAC-based algorithms
    // (CQL, and any other) predict it.
    let std = match config.algo {
        AlgoKind::Iql => ActorStd::Learned {
            init: config.iql.log_std_init,
        },
        AlgoKind::Bc => ActorStd::Learned {
            init: config.bc.log_std_init,
        },
        _ => ActorStd::StateDependent,
    };
    build_actor(config.nets.actor, shape, std, rng, device)
}

/// Builds every network `config`'s algorithm trains — the same networks,
/// with the same initial weights, as `Agent::new` (drawn from `config.seed`
/// in the same order) — on `device` (no autodiff) and measures each one's
/// equivariance. The critic is checked on the actions per state its
/// algorithm scores in one encoding (CQL: 1 + n_random + 2·n_policy). The
/// spread-relative errors need `options.batch` ≥ 2.
pub fn network_reports(
    config: &RunConfig,
    options: &CheckOptions,
    device: &Device,
) -> Result<Vec<NetworkReport>, AgentError> {
    network_reports_for(config, NetShape::of_run(config), options, device)
}

/// [`network_reports`] for networks of another `shape` than the run's own
/// (e.g. [`NetShape::with_in_channels`] for the side view's 5 channels);
/// the algorithm, its std parameterisation and the seed come from `config`.
pub fn network_reports_for(
    config: &RunConfig,
    shape: NetShape,
    options: &CheckOptions,
    device: &Device,
) -> Result<Vec<NetworkReport>, AgentError> {
    let mut rng = AgentRng::seed_from_u64(config.seed);
    let actor = draw_actor(config, shape, &mut rng, device)?;
    let (kind, params) = (actor.kind(), actor.num_params());
    let mut out = vec![
        NetworkReport::new("actor", kind, params, "mean + log-std".into(), |scale| {
            check_actor(&actor, shape, scale, options, device)
        })?,
        NetworkReport::new("actor greedy", kind, params, "tanh(mean)".into(), |scale| {
            check_greedy(&actor, shape, scale, options, device)
        })?,
    ];
    drop(actor);
    if config.algo == AlgoKind::Bc {
        return Ok(out);
    }
    let critic = build_critic(config.nets.critic, shape, &mut rng, device)?;
    let k = match config.algo {
        AlgoKind::Cql => 1 + config.cql.n_random + 2 * config.cql.n_policy,
        _ => 1,
    };
    out.push(NetworkReport::new(
        "critic",
        critic.kind(),
        critic.num_params(),
        format!("Q1, Q2 of {k} action(s) per state"),
        |scale| check_critic(&critic, shape, k, scale, options, device),
    )?);
    drop(critic);
    if config.algo == AlgoKind::Iql {
        let value = build_value(config.nets.value, shape, &mut rng, device)?;
        out.push(NetworkReport::new(
            "value",
            value.kind(),
            value.num_params(),
            "V".into(),
            |scale| check_value(&value, shape, scale, options, device),
        )?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algos::Agent;
    use crate::config::load_config;

    #[test]
    fn reports_cover_each_algorithms_networks() {
        let device = Device::flex();
        let options = CheckOptions::default();
        let cases: [(&str, &[&str]); 3] = [
            ("cql", &["actor", "actor greedy", "critic"]),
            ("iql", &["actor", "actor greedy", "critic", "value"]),
            ("bc", &["actor", "actor greedy"]),
        ];
        for (algo, roles) in cases {
            let cfg = load_config("tiny", &[format!("algo={algo}")]).unwrap();
            let reports = network_reports(&cfg, &options, &device).unwrap();
            let got: Vec<&str> = reports.iter().map(|r| r.role).collect();
            assert_eq!(got, roles);
            let agent = Agent::new(&cfg, &device).unwrap();
            assert_eq!(reports[0].params, agent.actor().num_params());
            if let Some(c) = agent.critic() {
                assert_eq!(reports[2].params, c.num_params());
            }
            for r in &reports {
                assert_eq!(r.kind, NetKind::Equivariant);
                assert!(
                    r.error_at(90).max_rel < 1e-4,
                    "{algo} {}\n{}",
                    r.role,
                    r.report
                );
                let s = r.spread_error_at(90).max_rel;
                assert!(s < 1e-4, "{algo} {}\n{}", r.role, r.spread);
                assert!(!r.error_at(45).exact && r.error_at(45).max_rel.is_finite());
            }
        }
        // An ablation: the CNN critic is measured, and is not invariant.
        let cfg = load_config("tiny", &["algo=cql".into(), "nets.critic=cnn".into()]).unwrap();
        let reports = network_reports(&cfg, &options, &device).unwrap();
        assert_eq!(reports[0].kind, NetKind::Equivariant);
        assert_eq!(reports[2].kind, NetKind::Cnn);
        assert!(
            reports[2].error_at(90).max_rel > 1e-2,
            "{}",
            reports[2].report
        );
        let s = reports[2].spread_error_at(90).max_rel;
        assert!(s > 1e-1, "{}", reports[2].spread);
    }

    /// D4 networks with the side view's 5 channels are checked over D8:
    /// exact (to float precision) at the quarter turns and the four
    /// grid-aligned mirrors, i.e. every element of D4.
    #[test]
    fn dihedral_reports_cover_the_mirrors() {
        let device = Device::flex();
        let overrides = [
            "algo=iql".to_string(),
            "nets.group=dihedral".into(),
            "nets.group_order=4".into(),
        ];
        let cfg = load_config("tiny", &overrides).unwrap();
        let shape = NetShape::of_run(&cfg).with_in_channels(5);
        let options = CheckOptions {
            batch: 2,
            ..CheckOptions::default()
        };
        let reports = network_reports_for(&cfg, shape, &options, &device).unwrap();
        assert_eq!(reports.len(), 4);
        for r in &reports {
            assert_eq!(r.group(), Group::Dihedral(8));
            assert_eq!(r.report.errors.len(), 16);
            for report in [&r.report, &r.spread] {
                for mirrors in [false, true] {
                    let worst = worst_error(report, mirrors, true).unwrap();
                    assert!(worst < 1e-4, "{} {mirrors}\n{report}", r.role);
                }
            }
            assert!(r.mirror_error_at(90).exact && !r.mirror_error_at(45).exact);
        }
        assert_eq!(check_group(Group::Cyclic(4)), Group::Cyclic(8));
        assert!(worst_error(&reports[0].report, true, false).is_some());
    }
}
