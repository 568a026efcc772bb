//! Behaviour cloning, the reference floor (SPEC §4).
//!
//! The paper does not spell its BC baseline out. The default, `mse`, is the
//! mean squared error between the greedy action tanh(μ(s)) and the dataset
//! action — the same objective as the behaviour-cloning term of SACfD
//! (SPEC §4), and the usual continuous-action BC. `nll` maximises the
//! Gaussian log-likelihood of the dataset action around tanh μ(s) instead (IQL's actor
//! loss with all weights 1). The actor is IQL's: means plus a learnable
//! state-independent log-std (only trained by `nll`).

use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::{
    LazyMetrics, PendingScalars, Readback, Trained, Update, checked_losses, mean_of, update_scalars,
};
use crate::batch::TensorBatch;
use crate::checkpoint::{PartReader, PartWriter};
use crate::config::RunConfig;
use crate::dist::TanhGaussian;
use crate::error::AgentError;
use crate::nets::{Actor, ActorStd, NetShape, build_actor};
use crate::rng::AgentRng;

/// Which behaviour-cloning objective.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BcLoss {
    /// E‖tanh(μ(s)) − a‖² averaged over components (default).
    Mse,
    /// −E log N(a; tanh μ(s), σ), the likelihood IQL's actor uses.
    Nll,
}

/// BC hyper-parameters (`[bc]` in the presets).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BcConfig {
    /// Objective (default: `mse`).
    pub loss: BcLoss,
    /// Initial state-independent log-std (default: −1, as IQL).
    pub log_std_init: f64,
}

/// Scalars a BC update reports, in order.
pub const METRICS: &[&str] = &["losses/actor", "bc/mse", "policy/log_prob_mean"];

/// Mean squared error between the greedy actions and the dataset actions.
///
/// # Shapes
/// - greedy, actions: `[B, 5]`
/// - output: `[1]`
pub fn mse_loss(greedy: Tensor<2>, actions: Tensor<2>) -> Tensor<1> {
    (greedy - actions).powi_scalar(2).mean()
}

/// Negative log-likelihood −E log π(a|s).
///
/// # Shapes
/// - log_prob: `[B]`
/// - output: `[1]`
pub fn nll_loss(log_prob: Tensor<1>) -> Tensor<1> {
    log_prob.mean().neg()
}

/// The BC objective and its scalars (MSE and log-likelihood are always reported).
pub fn actor_loss(
    dist: &TanhGaussian,
    actions: Tensor<2>,
    loss: BcLoss,
) -> (Tensor<1>, LazyMetrics) {
    let mse = mse_loss(dist.greedy(), actions.clone());
    let log_prob = dist.action_log_likelihood(actions);
    let metrics = vec![
        ("bc/mse", mse.clone().detach()),
        ("policy/log_prob_mean", mean_of(&log_prob)),
    ];
    let objective = match loss {
        BcLoss::Mse => mse,
        BcLoss::Nll => nll_loss(log_prob),
    };
    (objective, metrics)
}

/// A BC agent: one actor.
#[derive(Clone)]
pub struct Bc {
    cfg: BcConfig,
    pub(crate) actor: Trained<Actor>,
    pub(crate) rng: AgentRng,
    pub(crate) step: u64,
}

impl Bc {
    /// Builds the actor for `config` on the autodiff `device`.
    pub fn new(
        config: &RunConfig,
        shape: NetShape,
        mut rng: AgentRng,
        device: &Device,
    ) -> Result<Self, AgentError> {
        let cfg = config.bc.clone();
        let std = ActorStd::Learned {
            init: cfg.log_std_init,
        };
        let actor = build_actor(config.nets.actor, shape, std, &mut rng, device)?;
        Ok(Self {
            actor: Trained::new(actor, config.train.actor_lr()),
            rng,
            step: 0,
            cfg,
        })
    }
}

impl Update for Bc {
    /// One BC update; nothing changes on a non-finite loss.
    fn update_with(
        &mut self,
        batch: &TensorBatch,
        readback: Readback,
    ) -> Result<PendingScalars, AgentError> {
        let step = self.step + 1;
        let dist = TanhGaussian::new(self.actor.net.forward(batch.obs.clone()));
        let (loss, metrics) = actor_loss(&dist, batch.actions.clone(), self.cfg.loss);
        let losses = checked_losses(vec![("losses/actor", loss.clone())], step, readback)?;
        self.actor.step(loss.backward());
        self.step = step;
        Ok(update_scalars(step, losses, metrics, &[], METRICS))
    }
}

impl Bc {
    pub(crate) fn save_parts(&self, w: &mut PartWriter) -> Result<(), AgentError> {
        self.actor.save(w, "actor")
    }

    pub(crate) fn load_parts(mut self, r: &PartReader) -> Result<Self, AgentError> {
        self.actor = self.actor.load(r, "actor")?;
        Ok(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::AlgoKind;
    use crate::testutil::*;

    fn agent(extra: &[&str]) -> (Bc, RunConfig, Device) {
        let device = Device::flex().autodiff();
        let cfg = tiny_config(AlgoKind::Bc, extra);
        let shape = NetShape::of_run(&cfg);
        let agent = Bc::new(&cfg, shape, AgentRng::seed_from_u64(cfg.seed), &device).unwrap();
        (agent, cfg, device)
    }

    #[test]
    fn losses_match_a_scalar_recomputation() {
        for loss in ["mse", "nll"] {
            let (mut agent, cfg, device) = agent(&[&format!("bc.loss={loss}")]);
            let b = cfg.train.batch_size;
            let (batch, raw) = fixed_batch(9, b, cfg.env.obs_size, &device);
            let out = agent.actor.net.forward(batch.obs.clone());
            let (mean, log_std) = (values(out.mean), values(out.log_std));
            let (mut mse, mut nll) = (0.0, 0.0);
            for i in 0..b {
                let m = &mean[i * 5..i * 5 + 5];
                let a = &raw.actions[i * 5..i * 5 + 5];
                mse += (0..5)
                    .map(|j| (m[j].tanh() - f64::from(a[j])).powi(2))
                    .sum::<f64>();
                let a: Vec<f64> = a.iter().map(|&x| x.into()).collect();
                nll -= squashed_mean_log_likelihood(m, &log_std[i * 5..i * 5 + 5], &a) / b as f64;
            }
            mse /= (5 * b) as f64;
            let m = agent.update(&batch).unwrap();
            assert_close(metric(&m, "bc/mse"), mse, 1e-5, "mse");
            assert_close(
                metric(&m, "policy/log_prob_mean"),
                -nll,
                1e-3,
                "log-likelihood",
            );
            let expected = if loss == "mse" { mse } else { nll };
            assert_close(metric(&m, "losses/actor"), expected, 1e-3, loss);
        }
    }

    #[test]
    fn fits_a_fixed_batch() {
        let (mut agent, cfg, device) = agent(&["train.lr=1e-3"]);
        let (batch, _) = fixed_batch(8, cfg.train.batch_size, cfg.env.obs_size, &device);
        let first = metric(&agent.update(&batch).unwrap(), "bc/mse");
        let mut last = first;
        for _ in 0..200 {
            last = metric(&agent.update(&batch).unwrap(), "bc/mse");
        }
        assert!(last < 0.15 * first, "mse {first} → {last}");
    }
}
