//! Measured equivariance of the networks, for tests and `equirl nets`.
//!
//! Each check wraps a network (of either kind) as a function of geometric
//! tensors and hands it to `equirl_nn::check_equivariance_multi`, which
//! compares f(g·x) with g·f(x) for every element of the check group:
//!
//! - actor: observation (2 trivial fields) → mean (trivial + ρ1 + 2 trivial,
//!   network action order) and log-std (5 trivial): π(gs) = gπ(s);
//! - greedy action tanh(mean), typed like the mean;
//! - critic: (observation, K actions per state, each trivial + ρ1 + 2
//!   trivial) → both heads' Q values (2K trivial), through `encode` and
//!   `q_from_features`: Q(gs, ga) = Q(s, a);
//! - value: observation → V (1 trivial): V(gs) = V(s).
//!
//! The check group is always C8, whatever the network's group order, so the
//! 90° (exact on the pixel grid) and 45° (interpolated) errors are reported
//! for every network; a CNN is measured the same way and shows how far from
//! equivariant it is. Networks must live on `device` without autodiff.

use burn::tensor::{Device, Tensor};
use equirl_nn::check::ElementError;
use equirl_nn::{
    CheckOptions, EquivarianceReport, FieldType, GSpace, GeometricTensor, GroupElement, InputSpec,
    check_equivariance_multi,
};

use super::equi::action_type;
use super::{ACTION_DIM, Actor, Critic, CriticFeatures, OBS_CHANNELS, Value};
use crate::error::AgentError;

/// Order of the rotation group every check uses (45° steps).
pub const CHECK_GROUP_ORDER: usize = 8;

fn check_gspace() -> GSpace {
    GSpace::rot2d_on_r2(CHECK_GROUP_ORDER).expect("C8 exists")
}

fn nn_error(what: &'static str) -> impl Fn(equirl_nn::NnError) -> AgentError {
    move |source| AgentError::Network {
        what: format!("checking {what}"),
        source,
    }
}

fn obs_input(obs_size: usize) -> InputSpec {
    InputSpec {
        ty: FieldType::trivial(check_gspace(), OBS_CHANNELS),
        size: obs_size,
    }
}

/// A `[B, C]` tensor as a 1 × 1 geometric tensor of type `ty`.
fn pixel(x: Tensor<2>, ty: &FieldType) -> equirl_nn::Result<GeometricTensor> {
    let [b, c] = x.dims();
    GeometricTensor::new(x.reshape([b, c, 1, 1]), ty.clone())
}

/// π(gs) = gπ(s) for mean and log-std together.
pub fn check_actor(
    actor: &Actor,
    obs_size: usize,
    options: &CheckOptions,
    device: &Device,
) -> Result<EquivarianceReport, AgentError> {
    let gs = check_gspace();
    let out_type = action_type(gs)? + FieldType::trivial(gs, ACTION_DIM);
    check_equivariance_multi(
        |mut xs| {
            let out = actor.forward(xs.remove(0).into_tensor());
            pixel(Tensor::cat(vec![out.mean, out.log_std], 1), &out_type)
        },
        &[obs_input(obs_size)],
        options,
        device,
    )
    .map_err(nn_error("the actor"))
}

/// The greedy action tanh(mean) transforms like the action. Exact at 90°
/// (ρ1 of a quarter turn permutes and negates components, which commutes
/// with tanh); at 45° the squashing itself breaks it.
pub fn check_greedy(
    actor: &Actor,
    obs_size: usize,
    options: &CheckOptions,
    device: &Device,
) -> Result<EquivarianceReport, AgentError> {
    let out_type = action_type(check_gspace())?;
    check_equivariance_multi(
        |mut xs| pixel(actor.greedy(xs.remove(0).into_tensor()), &out_type),
        &[obs_input(obs_size)],
        options,
        device,
    )
    .map_err(nn_error("the greedy policy"))
}

/// Q(gs, ga) = Q(s, a) for both heads, scoring `actions_per_state` actions
/// per state on one encoding (the `q_from_features` path CQL uses).
pub fn check_critic(
    critic: &Critic,
    obs_size: usize,
    actions_per_state: usize,
    options: &CheckOptions,
    device: &Device,
) -> Result<EquivarianceReport, AgentError> {
    let gs = check_gspace();
    let k = actions_per_state.max(1);
    let one = action_type(gs)?;
    let reprs = (0..k).flat_map(|_| one.reprs().iter().cloned()).collect();
    let actions_type = FieldType::new(gs, reprs).map_err(nn_error("actions"))?;
    let out_type = FieldType::trivial(gs, 2 * k);
    let inputs = [
        obs_input(obs_size),
        InputSpec {
            ty: actions_type,
            size: 1,
        },
    ];
    check_equivariance_multi(
        |mut xs| {
            let actions = xs.remove(1).into_tensor();
            let b = actions.dims()[0];
            let actions = actions.reshape([b * k, ACTION_DIM]);
            let features: CriticFeatures = critic.encode(xs.remove(0).into_tensor());
            let (q1, q2) = critic.q_from_features(&features, actions);
            pixel(
                Tensor::cat(vec![q1.reshape([b, k]), q2.reshape([b, k])], 1),
                &out_type,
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
    obs_size: usize,
    options: &CheckOptions,
    device: &Device,
) -> Result<EquivarianceReport, AgentError> {
    let out_type = FieldType::trivial(check_gspace(), 1);
    check_equivariance_multi(
        |mut xs| {
            let v = value.forward(xs.remove(0).into_tensor());
            let b = v.dims()[0];
            pixel(v.reshape([b, 1]), &out_type)
        },
        &[obs_input(obs_size)],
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
    let step = 360 / CHECK_GROUP_ORDER;
    assert!(
        degrees.is_multiple_of(step),
        "error_at: {degrees}° is not a multiple of {step}°"
    );
    let g = GroupElement::rotation(degrees / step % CHECK_GROUP_ORDER);
    report
        .errors
        .iter()
        .find(|e| e.element == g)
        .unwrap_or_else(|| panic!("error_at: no element at {degrees}° in the report"))
}
