//! Batched greedy inference for evaluation and data collection.

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};

use crate::error::AgentError;
use crate::nets::{ACTION_DIM, Actor, OBS_CHANNELS};
use equirl_sim::ObsView;

/// A frozen copy of an actor, without autodiff, acting greedily: a = tanh(μ(s)).
///
/// Taken from an [`Agent`](crate::algos::Agent) with `agent.policy()` once per
/// evaluation, then queried with the observations of all parallel
/// environments at each step.
#[derive(Debug, Clone)]
pub struct GreedyPolicy {
    actor: Actor,
    device: Device,
}

impl GreedyPolicy {
    /// Wraps an actor (call `.valid()` on a training actor first); inputs are
    /// uploaded to the device its parameters live on.
    pub fn new(actor: Actor) -> Self {
        let device = actor.devices().into_iter().next().unwrap_or_default();
        Self { actor, device }
    }

    /// The wrapped actor.
    pub fn actor(&self) -> &Actor {
        &self.actor
    }

    /// Greedy actions for a batch of observations.
    ///
    /// # Shapes
    /// - obs: `[B, 2, H, H]`
    /// - output: `[B, 5]` in [−1, 1]
    pub fn act(&self, obs: Tensor<4>) -> Tensor<2> {
        self.actor.greedy(obs)
    }

    /// Greedy actions for `batch` row-major observations of side `h`, as a
    /// row-major `[batch, 5]` vector: [`OBS_CHANNELS`] channels (top-down) or
    /// the side view's 5, told apart by the length.
    pub fn act_slices(&self, obs: &[f32], batch: usize, h: usize) -> Result<Vec<f32>, AgentError> {
        let frame = batch * h * h;
        let channels = [OBS_CHANNELS, ObsView::Side.channels()]
            .into_iter()
            .find(|c| obs.len() == c * frame);
        let Some(channels) = channels.filter(|_| batch > 0) else {
            return Err(AgentError::Shape {
                what: "policy observations".into(),
                expected: format!(
                    "{} (top-down) or {} (side view) values ({batch} observations, H = {h}), \
                     batch ≥ 1",
                    OBS_CHANNELS * frame,
                    ObsView::Side.channels() * frame
                ),
                got: format!("{} values", obs.len()),
            });
        };
        let obs = Tensor::from_data(
            TensorData::new(obs.to_vec(), [batch, channels, h, h]),
            &self.device,
        );
        let actions = self.act(obs).into_data();
        let actions = actions.try_to_vec::<f32>().map_err(|e| AgentError::Shape {
            what: "policy output".into(),
            expected: format!("[{batch}, {ACTION_DIM}] f32"),
            got: format!("{e:?}"),
        })?;
        Ok(actions)
    }
}
