//! Soft actor-critic (Haarnoja et al. 2018) and SAC from demonstrations, the
//! online agents that record the sub-optimal datasets (SPEC §4–5).
//!
//! Per update, from the pre-update networks — the SAC losses, which CQL
//! builds on ([`alpha_loss`], [`actor_loss`], [`td_target`] are defined here
//! and `cql` adds its conservative term to them):
//! - α: L_α = −log α · E[log π(ã|s) + H̄] (auto-tuned, α₀ = 0.01, lr 1e-3, H̄ = −5).
//! - π: L_π = E[α log π(ã|s) − min(Q₁, Q₂)(s, ã)], ã ~ π(·|s) reparameterised;
//!   the critic's encoder features enter detached, so only its heads are
//!   differentiated w.r.t. the action. SACfD adds `bc_weight ·`
//!   [`bc_loss`]: the mean squared error between ã and the data action over
//!   the batch's *expert* transitions (the authors' `demon_l = "pi"` form).
//! - Q: [`critic_loss`], both heads' MSE to
//!   y = r + γ (1 − terminated)(min Q̂(s', a') − α log π(a'|s')): a truncated
//!   transition bootstraps (docs/conventions.md).
//!
//! Cost: the actor runs on s (tracked) and on s' (untracked), the critic
//! encodes s once (tracked) for both the TD loss and the actor loss, and the
//! target critic scores (s', a') without autodiff: 4 encoder forward passes
//! and 2 backward passes per update.
//!
//! SAC and SACfD are one agent; [`AlgoKind::Sacfd`](crate::config::AlgoKind)
//! switches the behaviour-cloning term on, which then needs the batch's
//! expert flags ([`TensorBatch::expert`]).

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::{
    CriticPair, LazyMetrics, LogScalar, PendingScalars, Readback, Trained, Update, checked_losses,
    constant, mean_of, min_q, update_scalars,
};
use crate::batch::TensorBatch;
use crate::checkpoint::{PartReader, PartWriter};
use crate::config::{AlgoKind, RunConfig};
use crate::dist::TanhGaussian;
use crate::error::{AgentError, ConfigError};
use crate::nets::{
    ACTION_DIM, Actor, ActorStd, CriticFeatures, NetShape, build_actor, build_critic,
};
use crate::rng::AgentRng;

/// SAC / SACfD hyper-parameters (`[sac]` in the presets).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SacConfig {
    /// Initial entropy temperature α (paper, as CQL's SAC part: 0.01).
    pub alpha_init: f64,
    /// Adam learning rate of log α (paper: 1e-3).
    pub alpha_lr: f64,
    /// Target entropy H̄ (paper: −5 = −|A|).
    pub target_entropy: f64,
    /// Subtract α log π(a'|s') in the TD target (SAC's soft backup; default: true).
    pub backup_entropy: bool,
    /// Weight of SACfD's behaviour-cloning term (paper: 1; `algo = "sac"` ignores it).
    pub bc_weight: f64,
}

impl SacConfig {
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key, value: f64, expected: &str| ConfigError::Invalid {
            key,
            value: value.to_string(),
            expected: expected.into(),
        };
        for (key, v) in [
            ("sac.alpha_init", self.alpha_init),
            ("sac.alpha_lr", self.alpha_lr),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(bad(key, v, "a finite number > 0"));
            }
        }
        if !self.target_entropy.is_finite() {
            return Err(bad(
                "sac.target_entropy",
                self.target_entropy,
                "a finite number",
            ));
        }
        if !(self.bc_weight >= 0.0 && self.bc_weight.is_finite()) {
            return Err(bad("sac.bc_weight", self.bc_weight, "a finite number ≥ 0"));
        }
        Ok(())
    }
}

/// Scalars a SACfD update reports, in order.
pub const METRICS_FD: &[&str] = &[
    "losses/critic",
    "losses/actor",
    "losses/alpha",
    "q/mean",
    "q/target_mean",
    "alpha",
    "policy/log_prob_mean",
    "losses/bc",
    "bc/expert_fraction",
];

/// Scalars a SAC update reports, in order: [`METRICS_FD`] less its last two.
pub const METRICS: &[&str] = METRICS_FD.split_at(METRICS_FD.len() - 2).0;

/// L_α = −log α · E[log π + H̄].
///
/// # Shapes
/// - log_alpha: `[1]` (tracked), log_pi: `[B]` (no gradient)
/// - output: loss `[1]`
pub fn alpha_loss(
    log_alpha: Tensor<1>,
    log_pi: Tensor<1>,
    target_entropy: f64,
) -> (Tensor<1>, LazyMetrics) {
    let metrics = vec![("policy/log_prob_mean", mean_of(&log_pi))];
    let loss = (log_alpha * log_pi.add_scalar(target_entropy).mean()).neg();
    (loss, metrics)
}

/// L_π = E[α log π(ã|s) − min Q(s, ã)]; in the warm start `q_pi` is the
/// dataset actions' log-likelihood instead.
///
/// # Shapes
/// - alpha: `[1]` (no gradient; broadcast), log_pi, q_pi: `[B]`
/// - output: loss `[1]`
pub fn actor_loss(alpha: Tensor<1>, log_pi: Tensor<1>, q_pi: Tensor<1>) -> Tensor<1> {
    (log_pi * alpha - q_pi).mean()
}

/// y = r + γ (1 − terminated)(min Q̂(s', a') − α log π(a'|s')), the entropy
/// term only with `backup_entropy`.
///
/// # Shapes
/// - alpha: `[1]` (broadcast); the other inputs and the output: `[B]`
pub fn td_target(
    rewards: Tensor<1>,
    terminated: Tensor<1>,
    next_q: Tensor<1>,
    next_log_pi: Tensor<1>,
    alpha: Tensor<1>,
    gamma: f64,
    backup_entropy: bool,
) -> Tensor<1> {
    let soft_q = if backup_entropy {
        next_q - next_log_pi * alpha
    } else {
        next_q
    };
    rewards + terminated.neg().add_scalar(1.0) * soft_q.mul_scalar(gamma)
}

/// L_Q = Σ_heads E[(Q_i(s, a) − y)²], the TD regression of both heads.
///
/// # Shapes
/// - q1, q2, target: `[B]`
/// - output: `[1]`
pub fn critic_loss(q1: Tensor<1>, q2: Tensor<1>, target: Tensor<1>) -> Tensor<1> {
    (q1 - target.clone()).powi_scalar(2).mean() + (q2 - target).powi_scalar(2).mean()
}

/// SACfD's behaviour-cloning term: the mean squared error between the
/// policy's sampled actions and the data actions, over the rows flagged
/// expert and the 5 action components; 0 when the batch holds no expert
/// transition.
///
/// # Shapes
/// - sampled, actions: `[B, 5]`; expert: `[B]` (1.0 expert, 0.0 not)
/// - output: `[1]`
pub fn bc_loss(sampled: Tensor<2>, actions: Tensor<2>, expert: Tensor<1>) -> Tensor<1> {
    let per_row = (sampled - actions)
        .powi_scalar(2)
        .mean_dim(1)
        .squeeze_dim::<1>(1);
    let count = expert.clone().sum().clamp_min(1.0);
    (per_row * expert).sum() / count
}

/// The networks every soft actor-critic here trains (SAC, SACfD, CQL) — an
/// actor with state-dependent σ, the twin critic with its target, and log α,
/// each with its optimizer — and the parts of an update they share.
#[derive(Clone)]
pub(crate) struct SoftActorCritic {
    pub(crate) actor: Trained<Actor>,
    pub(crate) critic: CriticPair,
    pub(crate) log_alpha: Trained<LogScalar>,
    /// The plain device the untracked passes run on.
    pub(crate) inner_device: Device,
    gamma: f64,
    tau: f64,
}

impl SoftActorCritic {
    /// Builds the networks on the autodiff `device`, drawing from `rng` in
    /// this order: the actor's weights, then the critic's.
    pub(crate) fn new(
        config: &RunConfig,
        shape: NetShape,
        rng: &mut AgentRng,
        device: &Device,
        (alpha_init, alpha_lr): (f64, f64),
    ) -> Result<Self, AgentError> {
        let actor = build_actor(
            config.nets.actor,
            shape,
            ActorStd::StateDependent,
            rng,
            device,
        )?;
        let critic = build_critic(config.nets.critic, shape, rng, device)?;
        Ok(Self {
            actor: Trained::new(actor, config.train.actor_lr()),
            critic: CriticPair::new(critic, config.train.lr),
            log_alpha: Trained::new(LogScalar::new(alpha_init, device), alpha_lr),
            inner_device: device.clone().inner(),
            gamma: config.train.gamma,
            tau: config.train.tau,
        })
    }

    /// The current entropy temperature α.
    pub(crate) fn alpha(&self) -> f64 {
        self.log_alpha.net.value()
    }

    /// α as a `[1]` tensor on the device, without gradient, for an update.
    pub(crate) fn alpha_tensor(&self) -> Tensor<1> {
        self.log_alpha.net.value_tensor()
    }

    /// π at s', untracked, and the TD target through the target critic
    /// ([`td_target`], a constant), a' from `noise` (`[B, 5]` standard normal
    /// on the inner device). π(·|s') comes back for CQL's sampled actions.
    pub(crate) fn next_state_target(
        &self,
        batch: &TensorBatch,
        noise: Tensor<2>,
        alpha: Tensor<1>,
        backup_entropy: bool,
    ) -> (TanhGaussian, Tensor<1>) {
        let next_obs = batch.next_obs.clone().inner();
        let dist_next = TanhGaussian::new(self.actor.net.valid().forward(next_obs.clone()));
        let (a_next, log_pi_next) = dist_next.rsample(noise);
        let (tq1, tq2) = self.critic.target.forward(next_obs, a_next);
        let y = constant(td_target(
            batch.rewards.clone().inner(),
            batch.terminated.clone().inner(),
            min_q(tq1, tq2),
            log_pi_next,
            alpha.inner(),
            self.gamma,
            backup_entropy,
        ));
        (dist_next, y)
    }

    /// Q of the policy's actions `a_pi` at the critic's (detached) features,
    /// through a copy of the online critic whose parameters are frozen: the
    /// gradient reaches `a_pi` as through the critic itself, but the actor's
    /// graph shares no node with the critic's, so [`step`](Self::step) can
    /// run the two backward passes side by side.
    pub(crate) fn actor_q(
        &self,
        features: &CriticFeatures,
        a_pi: Tensor<2>,
    ) -> (Tensor<1>, Tensor<1>) {
        let frozen = self.critic.online.net.clone().no_grad();
        frozen.q_from_features(&features.detach(), a_pi)
    }

    /// The optimizer steps of an update — α, then the actor beside the critic
    /// (their graphs are disjoint: the actor's loss reads the critic through
    /// [`actor_q`](Self::actor_q)) — then the target critic's soft update.
    pub(crate) fn step(
        &mut self,
        alpha_loss: Tensor<1>,
        actor_loss: Tensor<1>,
        critic_loss: Tensor<1>,
    ) {
        self.log_alpha.step(alpha_loss.backward());
        let (actor, critic) = (&mut self.actor, &mut self.critic.online);
        rayon::join(
            || actor.step(actor_loss.backward()),
            || critic.step(critic_loss.backward()),
        );
        self.critic.update_target(self.tau);
    }

    pub(crate) fn save_parts(&self, w: &mut PartWriter) -> Result<(), AgentError> {
        self.actor.save(w, "actor")?;
        self.critic.save(w)?;
        self.log_alpha.save(w, "log_alpha")
    }

    pub(crate) fn load_parts(mut self, r: &PartReader) -> Result<Self, AgentError> {
        self.actor = self.actor.load(r, "actor")?;
        self.critic = self.critic.load(r)?;
        self.log_alpha = self.log_alpha.load(r, "log_alpha")?;
        Ok(self)
    }
}

/// A SAC / SACfD agent: SAC actor, twin critic + target, α.
#[derive(Clone)]
pub struct Sac {
    cfg: SacConfig,
    /// The behaviour-cloning weight: `sac.bc_weight` for SACfD, `None` for SAC.
    bc_weight: Option<f64>,
    pub(crate) nets: SoftActorCritic,
    pub(crate) rng: AgentRng,
    pub(crate) step: u64,
}

impl Sac {
    /// Builds the networks for `config` on the autodiff `device`; `config.algo`
    /// (`sac` or `sacfd`) decides whether the behaviour-cloning term is used.
    pub fn new(
        config: &RunConfig,
        shape: NetShape,
        mut rng: AgentRng,
        device: &Device,
    ) -> Result<Self, AgentError> {
        let cfg = config.sac.clone();
        let nets = SoftActorCritic::new(
            config,
            shape,
            &mut rng,
            device,
            (cfg.alpha_init, cfg.alpha_lr),
        )?;
        Ok(Self {
            bc_weight: (config.algo == AlgoKind::Sacfd).then_some(cfg.bc_weight),
            nets,
            rng,
            step: 0,
            cfg,
        })
    }

    /// `Sacfd` with the behaviour-cloning term, else `Sac`.
    pub fn algo(&self) -> AlgoKind {
        if self.bc_weight.is_some() {
            AlgoKind::Sacfd
        } else {
            AlgoKind::Sac
        }
    }

    /// The scalars [`update`](Self::update) returns.
    pub fn metric_names(&self) -> &'static [&'static str] {
        if self.bc_weight.is_some() {
            METRICS_FD
        } else {
            METRICS
        }
    }

    /// The current entropy temperature α.
    pub fn alpha(&self) -> f64 {
        self.nets.alpha()
    }
}

impl Update for Sac {
    /// One SAC(fD) update (see the module docs); nothing changes on a
    /// non-finite loss. SACfD needs the batch's expert flags.
    fn update_with(
        &mut self,
        batch: &TensorBatch,
        readback: Readback,
    ) -> Result<PendingScalars, AgentError> {
        let step = self.step + 1;
        let expert = match (self.bc_weight, &batch.expert) {
            (Some(w), Some(mask)) => Some((w, mask.clone())),
            (Some(_), None) => {
                return Err(AgentError::Shape {
                    what: "SACfD batch".into(),
                    expected: "an expert flag per transition (TensorBatch::with_expert)".into(),
                    got: "a batch without expert flags".into(),
                });
            }
            (None, _) => None,
        };
        let rng_before = self.rng.clone();
        let cfg = self.cfg.clone();
        let b = batch.len();
        let device = batch.obs.device();
        let alpha = self.nets.alpha_tensor();
        let obs = batch.obs.clone();
        let nets = &self.nets;

        // π at s, tracked: the actor, BC and α losses.
        let dist_s = TanhGaussian::new(nets.actor.net.forward(obs.clone()));
        let (a_pi, log_pi) = dist_s.rsample(self.rng.normal([b, ACTION_DIM], &device));
        let (alpha_loss, mut metrics) = alpha_loss(
            nets.log_alpha.net.log_value.val(),
            log_pi.clone().detach(),
            cfg.target_entropy,
        );
        let features = nets.critic.online.net.encode(obs);
        let (qp1, qp2) = nets.actor_q(&features, a_pi.clone());
        let mut actor_loss = actor_loss(alpha.clone(), log_pi, min_q(qp1, qp2));
        if let Some((weight, mask)) = expert {
            let bc = bc_loss(a_pi, batch.actions.clone(), mask.clone());
            metrics.push(("losses/bc", bc.clone().detach()));
            metrics.push(("bc/expert_fraction", mean_of(&mask)));
            actor_loss = actor_loss + bc.mul_scalar(weight);
        }

        // π at s', untracked: the TD target.
        let noise_next = self.rng.normal([b, ACTION_DIM], &nets.inner_device);
        let (_, y) = nets.next_state_target(batch, noise_next, alpha.clone(), cfg.backup_entropy);
        let (q1, q2) = nets
            .critic
            .online
            .net
            .q_from_features(&features, batch.actions.clone());
        metrics.push(("q/mean", mean_of(&q1)));
        metrics.push(("q/target_mean", mean_of(&y)));
        let critic_loss = critic_loss(q1, q2, y);

        let losses = vec![
            ("losses/critic", critic_loss.clone()),
            ("losses/actor", actor_loss.clone()),
            ("losses/alpha", alpha_loss.clone()),
        ];
        // A refused update leaves the agent as it was, its random stream included.
        let losses = self
            .rng
            .rewind_on_err(rng_before, checked_losses(losses, step, readback))?;
        self.nets.step(alpha_loss, actor_loss, critic_loss);
        self.step = step;
        metrics.push(("alpha", alpha));
        let names = self.metric_names();
        Ok(update_scalars(step, losses, metrics, &[], names))
    }
}

impl Sac {
    pub(crate) fn save_parts(&self, w: &mut PartWriter) -> Result<(), AgentError> {
        self.nets.save_parts(w)
    }

    pub(crate) fn load_parts(mut self, r: &PartReader) -> Result<Self, AgentError> {
        self.nets = self.nets.load_parts(r)?;
        Ok(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::*;
    use burn::tensor::TensorData;

    fn t1(v: &[f32], device: &Device) -> Tensor<1> {
        Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), device)
    }

    fn t2(v: &[f32], rows: usize, device: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v.to_vec(), [rows, v.len() / rows]), device)
    }

    #[test]
    fn sac_loss_functions_match_hand_computed_values() {
        let d = Device::flex();
        // L_α = −ln α · mean(log π + H̄) = −ln 0.5 · ((−3 − 5) + (1 − 5)) / 2.
        let (l, _) = alpha_loss(t1(&[0.5f32.ln()], &d), t1(&[-3.0, 1.0], &d), -5.0);
        assert_close(values(l)[0], -(0.5f64.ln()) * -6.0, 1e-6, "alpha loss");
        let l = actor_loss(t1(&[0.1], &d), t1(&[-2.0, 4.0], &d), t1(&[1.0, 3.0], &d));
        assert_close(
            values(l)[0],
            ((-0.2 - 1.0) + (0.4 - 3.0)) / 2.0,
            1e-6,
            "actor loss",
        );
        let y = td_target(
            t1(&[0.0, 1.0], &d),
            t1(&[0.0, 1.0], &d),
            t1(&[2.0, 7.0], &d),
            t1(&[-1.0, 0.0], &d),
            t1(&[0.5], &d),
            0.9,
            true,
        );
        let y = values(y);
        assert_close(y[0], 0.9 * (2.0 + 0.5), 1e-6, "y0");
        assert_close(y[1], 1.0, 1e-6, "y1 terminated");
        let y = values(td_target(
            t1(&[0.0], &d),
            t1(&[0.0], &d),
            t1(&[2.0], &d),
            t1(&[-1.0], &d),
            t1(&[0.5], &d),
            0.9,
            false,
        ));
        assert_close(y[0], 1.8, 1e-6, "no entropy backup");
    }

    #[test]
    fn loss_functions_match_hand_computed_values() {
        let d = Device::flex();
        // Σ heads mean (q − y)²: head 1 ((1 − 1.5)² + (2 − 1.5)²)/2, head 2 ((0 − 1.5)² + (1 − 1.5)²)/2.
        let l = critic_loss(
            t1(&[1.0, 2.0], &d),
            t1(&[0.0, 1.0], &d),
            t1(&[1.5, 1.5], &d),
        );
        assert_close(values(l)[0], 0.25 + 1.25, 1e-6, "critic loss");
        // Rows 0 and 2 are expert: ((0.5² + 0 + 0 + 0 + 1²)/5 + (2²·5)/5)/2; row 1 is ignored.
        let sampled = [
            0.5f32, 0.0, 0.0, 0.0, 1.0, //
            9.0, 9.0, 9.0, 9.0, 9.0, //
            1.0, 1.0, 1.0, 1.0, 1.0,
        ];
        let data = [
            0.0f32, 0.0, 0.0, 0.0, 0.0, //
            0.0, 0.0, 0.0, 0.0, 0.0, //
            -1.0, -1.0, -1.0, -1.0, -1.0,
        ];
        let l = bc_loss(
            t2(&sampled, 3, &d),
            t2(&data, 3, &d),
            t1(&[1.0, 0.0, 1.0], &d),
        );
        assert_close(values(l)[0], (1.25 / 5.0 + 4.0) / 2.0, 1e-6, "bc loss");
        let l = bc_loss(t2(&sampled, 3, &d), t2(&data, 3, &d), t1(&[0.0; 3], &d));
        assert_eq!(values(l)[0], 0.0, "no expert rows");
    }

    fn agent(algo: AlgoKind, extra: &[&str]) -> (Sac, RunConfig, Device) {
        let device = Device::flex().autodiff();
        let cfg = tiny_config(algo, extra);
        let shape = NetShape::of_run(&cfg);
        let agent = Sac::new(&cfg, shape, AgentRng::seed_from_u64(cfg.seed), &device).unwrap();
        (agent, cfg, device)
    }

    /// A fixed batch whose even rows are flagged expert.
    fn expert_batch(seed: u64, b: usize, h: usize, device: &Device) -> (TensorBatch, RawBatch) {
        let (batch, raw) = fixed_batch(seed, b, h, device);
        let flags: Vec<bool> = (0..b).map(|i| i % 2 == 0).collect();
        (batch.with_expert(&flags).unwrap(), raw)
    }

    /// Every SAC(fD) loss of an update against an independent scalar
    /// recomputation that replays the agent's random draws.
    #[test]
    fn update_losses_match_a_scalar_recomputation() {
        let cases: [(AlgoKind, &[&str]); 3] = [
            (AlgoKind::Sac, &[]),
            (AlgoKind::Sacfd, &[]),
            (
                AlgoKind::Sacfd,
                &["sac.bc_weight=2.5", "sac.backup_entropy=false"],
            ),
        ];
        for (algo, extra) in cases {
            let (mut agent, cfg, device) = agent(algo, extra);
            assert_eq!(agent.algo(), algo);
            let c = cfg.sac.clone();
            let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
            for seed in [1, 2] {
                agent.update(&expert_batch(seed, b, h, &device).0).unwrap();
            }
            let (batch, raw) = expert_batch(12, b, h, &device);
            let alpha = agent.alpha();

            let mut rng = agent.rng.clone();
            let eps_pi = rng.normal_vec(b * 5);
            let eps_next = rng.normal_vec(b * 5);
            let sample = |mean: &[f64], log_std: &[f64], noise: &[f32]| {
                let mut actions = Vec::new();
                let mut log_probs = Vec::new();
                for s in 0..b {
                    let (m, ls) = (&mean[s * 5..s * 5 + 5], &log_std[s * 5..s * 5 + 5]);
                    let u: Vec<f64> = (0..5)
                        .map(|i| m[i] + ls[i].clamp(-20.0, 2.0).exp() * f64::from(noise[s * 5 + i]))
                        .collect();
                    actions.extend(u.iter().map(|x| x.tanh()));
                    log_probs.push(tanh_gaussian_log_prob(m, ls, &u));
                }
                (actions, log_probs)
            };
            let out = agent.nets.actor.net.forward(batch.obs.clone());
            let (a_pi, lp_pi) = sample(&values(out.mean), &values(out.log_std), &eps_pi);
            let out = agent.nets.actor.net.forward(batch.next_obs.clone());
            let (a_next, lp_next) = sample(&values(out.mean), &values(out.log_std), &eps_next);
            let critic = &agent.nets.critic.online.net;
            let q_at = |actions: &[f64]| {
                let (q1, q2) = critic.forward(batch.obs.clone(), tensor2(actions, b, &device));
                (values(q1), values(q2))
            };
            let (qp1, qp2) = q_at(&a_pi);
            let data: Vec<f64> = raw.actions.iter().map(|&x| f64::from(x)).collect();
            let (qd1, qd2) = q_at(&data);
            let (tq1, tq2) = agent.nets.critic.target.forward(
                batch.next_obs.clone().inner(),
                tensor2(&a_next, b, &device).inner(),
            );
            let (tq1, tq2) = (values(tq1), values(tq2));

            let (mut l_alpha, mut l_actor, mut td, mut bc) = (0.0, 0.0, 0.0, 0.0);
            let experts = (0..b).filter(|s| s % 2 == 0).count() as f64;
            for s in 0..b {
                l_alpha -= alpha.ln() * (lp_pi[s] + c.target_entropy) / b as f64;
                l_actor += (alpha * lp_pi[s] - qp1[s].min(qp2[s])) / b as f64;
                let mut next_q = tq1[s].min(tq2[s]);
                if c.backup_entropy {
                    next_q -= alpha * lp_next[s];
                }
                let y = f64::from(raw.rewards[s])
                    + cfg.train.gamma * (1.0 - f64::from(raw.terminated[s])) * next_q;
                td += ((qd1[s] - y).powi(2) + (qd2[s] - y).powi(2)) / b as f64;
                if s % 2 == 0 {
                    bc += (0..5)
                        .map(|i| (a_pi[s * 5 + i] - data[s * 5 + i]).powi(2))
                        .sum::<f64>()
                        / (5.0 * experts);
                }
            }
            let m = agent.update(&batch).unwrap();
            let names: Vec<&str> = m.iter().map(|(n, _)| *n).collect();
            assert_eq!(names, agent.metric_names(), "{algo:?}");
            assert_close(metric(&m, "losses/alpha"), l_alpha, 1e-4, "alpha loss");
            assert_close(metric(&m, "losses/critic"), td, 1e-4, "critic loss");
            assert_close(metric(&m, "alpha"), alpha, 1e-9, "alpha");
            let actor_total = if algo == AlgoKind::Sacfd {
                assert_close(metric(&m, "losses/bc"), bc, 1e-4, "bc loss");
                assert_close(
                    metric(&m, "bc/expert_fraction"),
                    experts / b as f64,
                    1e-9,
                    "experts",
                );
                l_actor + c.bc_weight * bc
            } else {
                l_actor
            };
            assert_close(metric(&m, "losses/actor"), actor_total, 1e-3, "actor loss");
        }
    }

    #[test]
    fn sacfd_needs_expert_flags_and_sac_ignores_them() {
        let (mut fd, cfg, device) = agent(AlgoKind::Sacfd, &[]);
        let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
        let (plain, _) = fixed_batch(3, b, h, &device);
        let e = fd.update(&plain).unwrap_err().to_string();
        assert!(e.contains("expert flag"), "{e}");
        assert_eq!(fd.step, 0);
        let (mut sac, _, _) = agent(AlgoKind::Sac, &[]);
        sac.update(&plain).unwrap();
        sac.update(&expert_batch(3, b, h, &device).0).unwrap();
        assert_eq!(sac.step, 2);
    }

    /// On a batch that is all expert transitions the BC term pulls the
    /// policy's samples onto the data actions, as it should and plain SAC
    /// does not.
    #[test]
    fn the_bc_term_fits_expert_actions() {
        let bc_after = |algo| {
            let (mut agent, cfg, device) = agent(algo, &["train.lr=1e-3"]);
            let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
            let (batch, raw) = fixed_batch(8, b, h, &device);
            let batch = batch.with_expert(&vec![true; b]).unwrap();
            for _ in 0..150 {
                agent.update(&batch).unwrap();
            }
            let greedy = values(agent.nets.actor.net.greedy(batch.obs.clone()));
            greedy
                .iter()
                .zip(&raw.actions)
                .map(|(g, &a)| (g - f64::from(a)).powi(2))
                .sum::<f64>()
                / greedy.len() as f64
        };
        let (fd, sac) = (bc_after(AlgoKind::Sacfd), bc_after(AlgoKind::Sac));
        // Deterministic (fixed seeds): 0.32 vs 0.79 when written; the tiny
        // networks cannot fit 8 arbitrary actions exactly, so only the
        // comparison is asserted.
        assert!(fd < 0.5 * sac, "SACfD mse {fd}, SAC mse {sac}");
    }
}
