//! Implicit Q-Learning (Kostrikov et al. 2022), as in the paper (SPEC §4).
//!
//! - V: expectile regression, L_V = E[|τ − 1(u < 0)| u²] with
//!   u = min(Q̂₁, Q̂₂)(s, a) − V(s) on the target critic (τ = 0.8).
//! - Q: both heads regressed to y = r + γ (1 − terminated) V(s'), summed
//!   (the authors' SAC code sums the heads' MSEs). Truncated transitions
//!   bootstrap.
//! - π: advantage-weighted log-likelihood of the dataset action,
//!   L_π = −E[w log π(a|s)], w = exp(β A), A = min Q̂(s, a) − V(s); optionally
//!   w ≤ 100. log π(a|s) = Σ log N(a_i; tanh μ_i(s), σ_i) with a
//!   state-independent σ (Kostrikov's IQL, CORL; never atanh of the action,
//!   see [`crate::dist`]).
//!
//! Where we follow the paper rather than the authors' code:
//! - β is an inverse temperature, w = exp(β A) with β = 0.5; their code
//!   computed exp(A / 0.5) — set `iql.beta = 2` to reproduce it.
//! - y uses the current V; their code used a soft-updated copy of V, which
//!   `iql.soft_update_value = true` enables (updated with τ like the critic).
//! - Each sample's log-likelihood is weighted by its own w; their code
//!   multiplied a `(B, 1)` log-prob by `(B,)` weights, which broadcasts to
//!   `(B, B)`, so their loss was −mean(w) · mean(log π): behaviour cloning
//!   scaled by the batch's mean weight. `iql.weighting = "batch_mean"`
//!   reproduces it for side-by-side runs.
//!
//! All three losses are built from the pre-update networks (as CORL does):
//! the advantage for the actor comes from the same V(s) the value loss uses.

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::{
    CriticPair, LazyMetrics, PendingScalars, Readback, Trained, Update, checked_losses, constant,
    greedy_data_mse, mean_of, min_q, update_scalars,
};
use crate::batch::TensorBatch;
use crate::checkpoint::{PartReader, PartWriter};
use crate::config::RunConfig;
use crate::dist::TanhGaussian;
use crate::error::{AgentError, ConfigError};
use crate::nets::{Actor, ActorStd, NetShape, Value, build_actor, build_critic, build_value};
use crate::rng::AgentRng;
use crate::target::soft_update;

/// How the actor's loss weights the samples' log-likelihoods.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActorWeighting {
    /// −E[w log π], each sample by its own weight (the paper, IQL; default).
    #[default]
    PerSample,
    /// −E\[w\] · E[log π], the authors' broadcast (B, 1) × (B,) → (B, B).
    BatchMean,
}

/// IQL hyper-parameters (`[iql]` in the presets).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IqlConfig {
    /// Expectile τ of the value regression (paper: 0.8).
    pub expectile: f64,
    /// Inverse temperature β of the advantage weights exp(β A) (paper: 0.5).
    pub beta: f64,
    /// Whether the advantage weights are clipped at `weight_clip` (default: true).
    pub clip_weights: bool,
    /// Upper bound of the advantage weights when clipping (default: 100).
    pub weight_clip: f64,
    /// Initial value of the actor's state-independent log-std (paper: −1).
    pub log_std_init: f64,
    /// Bootstrap Q from a soft-updated copy of V, as the authors' code did (default: false).
    pub soft_update_value: bool,
    /// Per-sample advantage weights (default; also for configs written
    /// before the switch existed) or the authors' batch-mean form.
    #[serde(default)]
    pub weighting: ActorWeighting,
}

impl IqlConfig {
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key, value: f64, expected: &str| ConfigError::Invalid {
            key,
            value: value.to_string(),
            expected: expected.into(),
        };
        if !(self.expectile > 0.0 && self.expectile < 1.0) {
            return Err(bad("iql.expectile", self.expectile, "0 < τ < 1"));
        }
        if !(self.beta >= 0.0 && self.beta.is_finite()) {
            return Err(bad("iql.beta", self.beta, "a finite β ≥ 0"));
        }
        if !(self.weight_clip > 0.0 && self.weight_clip.is_finite()) {
            return Err(bad(
                "iql.weight_clip",
                self.weight_clip,
                "a finite bound > 0",
            ));
        }
        if !self.log_std_init.is_finite() {
            return Err(bad(
                "iql.log_std_init",
                self.log_std_init,
                "a finite number",
            ));
        }
        Ok(())
    }
}

/// Scalars an IQL update reports, in order.
pub const METRICS: &[&str] = &[
    "losses/value",
    "losses/critic",
    "losses/actor",
    "q/mean",
    "q/target_mean",
    "v/mean",
    "v/next_mean",
    "adv/mean",
    "adv/weight_mean",
    "policy/log_prob_mean",
    "policy/log_std_mean",
    "policy/data_mse",
];

/// Expectile regression loss E[|τ − 1(u < 0)| u²] of `diff` = u.
///
/// # Shapes
/// - diff: `[B]`
/// - output: `[1]`
pub fn expectile_loss(diff: Tensor<1>, expectile: f64) -> Tensor<1> {
    // weight = τ where u ≥ 0, 1 − τ where u < 0.
    let negative = diff.clone().lower_elem(0.0).float();
    let weight = negative
        .mul_scalar(1.0 - 2.0 * expectile)
        .add_scalar(expectile);
    (weight * diff.powi_scalar(2)).mean()
}

/// L_V: expectile regression of V(s) towards the target critic's min Q(s, a).
///
/// # Shapes
/// - target_q: `[B]` (no gradient), v: `[B]`
/// - output: loss `[1]`
pub fn value_loss(target_q: Tensor<1>, v: Tensor<1>, expectile: f64) -> (Tensor<1>, LazyMetrics) {
    let metrics = vec![
        ("v/mean", mean_of(&v)),
        ("q/target_mean", mean_of(&target_q)),
    ];
    (expectile_loss(target_q - v, expectile), metrics)
}

/// The Q regression target y = r + γ (1 − terminated) V(s').
///
/// # Shapes
/// - all inputs and the output: `[B]`
pub fn q_target(
    rewards: Tensor<1>,
    terminated: Tensor<1>,
    next_v: Tensor<1>,
    gamma: f64,
) -> Tensor<1> {
    rewards + terminated.neg().add_scalar(1.0) * next_v.mul_scalar(gamma)
}

/// L_Q: both heads' mean squared error to `target`, summed.
///
/// # Shapes
/// - q1, q2, target: `[B]`
/// - output: loss `[1]`
pub fn critic_loss(q1: Tensor<1>, q2: Tensor<1>, target: Tensor<1>) -> (Tensor<1>, LazyMetrics) {
    let metrics = vec![("q/mean", mean_of(&q1))];
    let loss = (q1 - target.clone()).powi_scalar(2).mean() + (q2 - target).powi_scalar(2).mean();
    (loss, metrics)
}

/// Advantage weights exp(β A), optionally clipped above at `clip`.
///
/// # Shapes
/// - advantage: `[B]` (no gradient)
/// - output: `[B]`
pub fn advantage_weights(advantage: Tensor<1>, beta: f64, clip: Option<f64>) -> Tensor<1> {
    let w = advantage.mul_scalar(beta).exp();
    match clip {
        Some(c) => w.clamp_max(c),
        None => w,
    }
}

/// L_π = −E[w log π(a|s)]: advantage-weighted log-likelihood of the dataset
/// actions (or −E\[w\] · E[log π] with [`ActorWeighting::BatchMean`]).
///
/// # Shapes
/// - log_prob: `[B]`, weights: `[B]` (no gradient)
/// - output: loss `[1]`
pub fn actor_loss(
    log_prob: Tensor<1>,
    weights: Tensor<1>,
    weighting: ActorWeighting,
) -> (Tensor<1>, LazyMetrics) {
    let metrics = vec![
        ("adv/weight_mean", mean_of(&weights)),
        ("policy/log_prob_mean", mean_of(&log_prob)),
    ];
    let loss = match weighting {
        ActorWeighting::PerSample => (weights * log_prob).mean(),
        ActorWeighting::BatchMean => weights.mean() * log_prob.mean(),
    };
    (loss.neg(), metrics)
}

/// An IQL agent: actor, twin critic + target, value (+ optional target).
#[derive(Clone)]
pub struct Iql {
    cfg: IqlConfig,
    gamma: f64,
    tau: f64,
    pub(crate) actor: Trained<Actor>,
    pub(crate) critic: CriticPair,
    value: Trained<Value>,
    value_target: Option<Value>,
    pub(crate) rng: AgentRng,
    pub(crate) step: u64,
}

impl Iql {
    /// Builds the networks for `config` on the autodiff `device`.
    pub fn new(
        config: &RunConfig,
        shape: NetShape,
        mut rng: AgentRng,
        device: &Device,
    ) -> Result<Self, AgentError> {
        let cfg = config.iql.clone();
        let lr = config.train.lr;
        let std = ActorStd::Learned {
            init: cfg.log_std_init,
        };
        let actor = build_actor(config.nets.actor, shape, std, &mut rng, device)?;
        let critic = build_critic(config.nets.critic, shape, &mut rng, device)?;
        let value = build_value(config.nets.value, shape, &mut rng, device)?;
        let value_target = cfg.soft_update_value.then(|| value.valid());
        Ok(Self {
            gamma: config.train.gamma,
            tau: config.train.tau,
            actor: Trained::new(actor, config.train.actor_lr()),
            critic: CriticPair::new(critic, lr),
            value: Trained::new(value, lr),
            value_target,
            rng,
            step: 0,
            cfg,
        })
    }
}

impl Update for Iql {
    /// One IQL update (see the module docs); nothing changes on a non-finite loss.
    fn update_with(
        &mut self,
        batch: &TensorBatch,
        readback: Readback,
    ) -> Result<PendingScalars, AgentError> {
        let step = self.step + 1;
        let obs = batch.obs.clone();
        let actions = batch.actions.clone();
        let cfg = &self.cfg;

        // Targets, without autodiff: the target critic at (s, a) and V(s'),
        // independent passes, run side by side.
        let (target_q, next_v) = rayon::join(
            || {
                let (tq1, tq2) = self
                    .critic
                    .target
                    .forward(obs.clone().inner(), actions.clone().inner());
                constant(min_q(tq1, tq2))
            },
            || {
                let next_obs = batch.next_obs.clone().inner();
                constant(match &self.value_target {
                    Some(v) => v.forward(next_obs),
                    None => self.value.net.valid().forward(next_obs),
                })
            },
        );

        // The tracked passes: V then π (π's weights need V's advantage) on
        // one side, Q on the other; their graphs share nothing.
        let ((value_loss, actor_loss, advantage, dist, mut metrics), (critic_loss, m_critic)) =
            rayon::join(
                || {
                    // L_V.
                    let v = self.value.net.forward(obs.clone());
                    let advantage = target_q.clone() - v.clone().detach();
                    let (value_loss, mut metrics) = value_loss(target_q.clone(), v, cfg.expectile);
                    // L_π.
                    let weights = advantage_weights(
                        advantage.clone(),
                        cfg.beta,
                        cfg.clip_weights.then_some(cfg.weight_clip),
                    );
                    let dist = TanhGaussian::new(self.actor.net.forward(obs.clone()));
                    let log_prob = dist.action_log_likelihood(actions.clone());
                    let (actor_loss, m) = actor_loss(log_prob, weights, cfg.weighting);
                    metrics.extend(m);
                    (value_loss, actor_loss, advantage, dist, metrics)
                },
                || {
                    // L_Q.
                    let y = q_target(
                        batch.rewards.clone(),
                        batch.terminated.clone(),
                        next_v.clone(),
                        self.gamma,
                    );
                    let (q1, q2) = self.critic.online.net.forward(obs.clone(), actions.clone());
                    critic_loss(q1, q2, y)
                },
            );
        metrics.extend(m_critic);
        metrics.push(("v/next_mean", mean_of(&next_v)));
        metrics.push(("adv/mean", mean_of(&advantage)));
        metrics.push(("policy/log_std_mean", mean_of(dist.log_std())));
        metrics.push(("policy/data_mse", greedy_data_mse(&dist, &batch.actions)));

        let losses = checked_losses(
            vec![
                ("losses/value", value_loss.clone()),
                ("losses/critic", critic_loss.clone()),
                ("losses/actor", actor_loss.clone()),
            ],
            step,
            readback,
        )?;

        // The three backward passes and optimizer steps, side by side.
        let (value, actor, critic) = (&mut self.value, &mut self.actor, &mut self.critic);
        rayon::join(
            || {
                rayon::join(
                    || value.step(value_loss.backward()),
                    || actor.step(actor_loss.backward()),
                )
            },
            || critic.online.step(critic_loss.backward()),
        );
        self.critic.update_target(self.tau);
        if let Some(target) = self.value_target.take() {
            self.value_target = Some(soft_update(&self.value.net, target, self.tau));
        }
        self.step = step;
        Ok(update_scalars(step, losses, metrics, &[], METRICS))
    }
}

impl Iql {
    pub(crate) fn save_parts(&self, w: &mut PartWriter) -> Result<(), AgentError> {
        self.actor.save(w, "actor")?;
        self.critic.save(w)?;
        self.value.save(w, "value")?;
        if let Some(t) = &self.value_target {
            w.module("value_target", t)?;
        }
        Ok(())
    }

    pub(crate) fn load_parts(mut self, r: &PartReader) -> Result<Self, AgentError> {
        self.actor = self.actor.load(r, "actor")?;
        self.critic = self.critic.load(r)?;
        self.value = self.value.load(r, "value")?;
        if let Some(t) = self.value_target.take() {
            self.value_target = Some(r.module("value_target", t)?);
        }
        Ok(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::AlgoKind;
    use crate::testutil::*;
    use burn::tensor::TensorData;

    fn t1(v: &[f32], device: &Device) -> Tensor<1> {
        Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), device)
    }

    #[test]
    fn loss_functions_match_hand_computed_values() {
        let d = Device::flex();
        // weights τ = 0.8 for u ≥ 0, 0.2 for u < 0: (0.8·1 + 0.2·4 + 0.8·0.25 + 0.2·0.01) / 4.
        let l = values(expectile_loss(t1(&[1.0, -2.0, 0.5, -0.1], &d), 0.8))[0];
        assert_close(l, 0.4505, 1e-6, "expectile");
        let (l, _) = value_loss(t1(&[2.0, 0.0], &d), t1(&[1.0, 1.0], &d), 0.8);
        assert_close(values(l)[0], (0.8 + 0.2) / 2.0, 1e-6, "value loss");
        // mse([1, 2], 1.5) = 0.25, mse([0, 1], 1.5) = 1.25.
        let (l, _) = critic_loss(
            t1(&[1.0, 2.0], &d),
            t1(&[0.0, 1.0], &d),
            t1(&[1.5, 1.5], &d),
        );
        assert_close(values(l)[0], 1.5, 1e-6, "critic loss");
        let w = values(advantage_weights(
            t1(&[0.0, 2.0, 20.0], &d),
            0.5,
            Some(100.0),
        ));
        assert_close(w[0], 1.0, 1e-6, "w0");
        assert_close(w[1], std::f64::consts::E, 1e-6, "w1");
        assert_close(w[2], 100.0, 1e-6, "w2 clipped");
        let w = values(advantage_weights(t1(&[20.0], &d), 0.5, None));
        assert_close(w[0], 10f64.exp(), 1e-5, "unclipped");
        let (l, _) = actor_loss(
            t1(&[-1.0, 2.0], &d),
            t1(&[3.0, 0.5], &d),
            ActorWeighting::PerSample,
        );
        assert_close(values(l)[0], -(-3.0 + 0.5 * 2.0) / 2.0, 1e-6, "actor loss");
        // The authors' broadcast: −mean(w) · mean(log π) = −1.75 · 0.5.
        let (l, _) = actor_loss(
            t1(&[-1.0, 2.0], &d),
            t1(&[3.0, 0.5], &d),
            ActorWeighting::BatchMean,
        );
        assert_close(values(l)[0], -1.75 * 0.5, 1e-6, "batch-mean actor loss");
        // y = r + γ (1 − d) V(s'): the terminated transition does not bootstrap.
        let y = values(q_target(
            t1(&[0.0, 1.0], &d),
            t1(&[0.0, 1.0], &d),
            t1(&[2.0, 5.0], &d),
            0.9,
        ));
        assert_close(y[0], 1.8, 1e-6, "y0");
        assert_close(y[1], 1.0, 1e-6, "y1");
    }

    fn agent(extra: &[&str]) -> (Iql, RunConfig, Device) {
        let device = Device::flex().autodiff();
        let cfg = tiny_config(AlgoKind::Iql, extra);
        let shape = NetShape::of_run(&cfg);
        let agent = Iql::new(&cfg, shape, AgentRng::seed_from_u64(cfg.seed), &device).unwrap();
        (agent, cfg, device)
    }

    /// The update's three losses against an independent scalar computation
    /// from the networks' raw outputs.
    #[test]
    fn update_losses_match_a_scalar_recomputation() {
        for extra in [
            &["iql.beta=3.0"][..],
            &["iql.soft_update_value=true", "iql.clip_weights=false"],
            &["iql.beta=3.0", "iql.weighting=\"batch_mean\""],
        ] {
            let (mut agent, cfg, device) = agent(extra);
            let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
            let (batch, raw) = fixed_batch(11, b, h, &device);
            // Two updates first, so the targets differ from the online nets.
            for seed in [1, 2] {
                agent.update(&fixed_batch(seed, b, h, &device).0).unwrap();
            }
            let (tq1, tq2) = agent
                .critic
                .target
                .forward(batch.obs.clone().inner(), batch.actions.clone().inner());
            let (tq1, tq2) = (values(tq1), values(tq2));
            let v = values(agent.value.net.forward(batch.obs.clone()));
            let v_next = match &agent.value_target {
                Some(t) => values(t.forward(batch.next_obs.clone().inner())),
                None => values(agent.value.net.forward(batch.next_obs.clone())),
            };
            let out = agent.actor.net.forward(batch.obs.clone());
            let (mean, log_std) = (values(out.mean), values(out.log_std));
            let (q1, q2) = agent
                .critic
                .online
                .net
                .forward(batch.obs.clone(), batch.actions.clone());
            let (q1, q2) = (values(q1), values(q2));

            let (tau, beta) = (cfg.iql.expectile, cfg.iql.beta);
            let (mut lv, mut la, mut lq) = (0.0, 0.0, 0.0);
            let (mut w_sum, mut logp_sum) = (0.0, 0.0);
            for i in 0..b {
                let target = tq1[i].min(tq2[i]);
                let u = target - v[i];
                lv += if u < 0.0 { 1.0 - tau } else { tau } * u * u / b as f64;
                let mut w = (beta * u).exp();
                if cfg.iql.clip_weights {
                    w = w.min(cfg.iql.weight_clip);
                }
                let a: Vec<f64> = raw.actions[i * 5..i * 5 + 5]
                    .iter()
                    .map(|&a| a.into())
                    .collect();
                let logp = squashed_mean_log_likelihood(
                    &mean[i * 5..i * 5 + 5],
                    &log_std[i * 5..i * 5 + 5],
                    &a,
                );
                la -= w * logp / b as f64;
                w_sum += w;
                logp_sum += logp;
                let y = f64::from(raw.rewards[i])
                    + cfg.train.gamma * (1.0 - f64::from(raw.terminated[i])) * v_next[i];
                lq += ((q1[i] - y).powi(2) + (q2[i] - y).powi(2)) / b as f64;
            }
            if cfg.iql.weighting == ActorWeighting::BatchMean {
                la = -(w_sum / b as f64) * (logp_sum / b as f64);
            }
            let m = agent.update(&batch).unwrap();
            assert_close(metric(&m, "losses/value"), lv, 1e-4, "value loss");
            assert_close(metric(&m, "losses/actor"), la, 1e-3, "actor loss");
            assert_close(metric(&m, "losses/critic"), lq, 1e-4, "critic loss");
            assert_eq!(agent.step, 3);
            let names: Vec<&str> = m.iter().map(|(n, _)| *n).collect();
            assert_eq!(names, METRICS);
        }
    }

    #[test]
    fn losses_decrease_on_a_fixed_batch() {
        let (mut agent, cfg, device) = agent(&["train.lr=1e-3"]);
        let (batch, _) = fixed_batch(3, cfg.train.batch_size, cfg.env.obs_size, &device);
        let first = agent.update(&batch).unwrap();
        let mut last = first.clone();
        for _ in 0..150 {
            last = agent.update(&batch).unwrap();
        }
        for name in ["losses/critic", "losses/value"] {
            let (a, b) = (metric(&first, name), metric(&last, name));
            assert!(b < 0.5 * a, "{name}: {a} → {b}");
        }
        // The policy's likelihood of the dataset actions rises.
        assert!(
            metric(&last, "policy/log_prob_mean") > metric(&first, "policy/log_prob_mean") + 1.0,
            "{first:?} → {last:?}"
        );
    }

    /// IQL's (equivariant, tiny) actor fits real expert demonstrations (3
    /// block-in-bowl episodes, whose gripper command p is always ±1) within
    /// a few hundred updates. Measured over the last 50 of 600 updates: greedy
    /// MSE 0.046 and log-likelihood +0.27 with N(a; tanh μ, σ); scored through
    /// atanh of the clamped actions (the form this replaced) the same run ends
    /// at MSE 0.26 (log-likelihood −22, from −261 at update 100).
    #[test]
    fn the_actor_fits_expert_demonstrations_within_a_few_hundred_updates() {
        let dataset = bowl_expert_dataset(3, 0, "iql learning test");
        let buffer = equirl_data::ReplayBuffer::from_dataset(&dataset, true);
        let (mut agent, _, device) = agent(&["train.lr=1e-3", "nets.actor=\"equivariant\""]);
        let mut sampler = equirl_data::Sampler::new(5);
        let (mut log_prob, mut mse) = (Vec::new(), Vec::new());
        for _ in 0..UPDATES {
            let batch = TensorBatch::from_data(&sampler.sample(&buffer, 8).unwrap(), &device);
            let m = agent.update(&batch.unwrap()).unwrap();
            log_prob.push(metric(&m, "policy/log_prob_mean"));
            mse.push(metric(&m, "policy/data_mse"));
        }
        let tail = |v: &[f64]| v[v.len() - 50..].iter().sum::<f64>() / 50.0;
        let (log_prob, mse) = (tail(&log_prob), tail(&mse));
        eprintln!("after {UPDATES} updates: log-likelihood {log_prob:.3}, greedy MSE {mse:.4}");
        assert!(mse < 0.1, "greedy MSE {mse}");
        assert!(log_prob > -1.0, "log-likelihood {log_prob}");
    }

    const UPDATES: usize = 600;

    #[test]
    fn a_non_finite_loss_leaves_the_agent_untouched() {
        let (mut agent, cfg, device) = agent(&[]);
        let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
        let (_, mut raw) = fixed_batch(4, b, h, &device);
        raw.rewards[0] = f32::NAN;
        let batch = raw.tensors(b, h, &device);
        let before = values(
            agent
                .critic
                .online
                .net
                .forward(batch.obs.clone(), batch.actions.clone())
                .0,
        );
        let err = agent.update(&batch).unwrap_err();
        match &err {
            AgentError::NonFiniteLoss { loss, step, .. } => {
                assert_eq!((*loss, *step), ("losses/critic", 1));
            }
            other => panic!("unexpected error {other}"),
        }
        assert!(err.to_string().contains("losses/critic") && err.to_string().contains("update 1"));
        assert_eq!(agent.step, 0);
        let after = values(
            agent
                .critic
                .online
                .net
                .forward(batch.obs.clone(), batch.actions.clone())
                .0,
        );
        assert_eq!(before, after);
    }
}
