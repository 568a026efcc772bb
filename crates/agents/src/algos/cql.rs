//! Conservative Q-Learning (Kumar et al. 2020) on SAC, as in the paper (SPEC §4).
//!
//! Per update, from the pre-update networks:
//! - α: L_α = −log α · E[log π(ã|s) + H̄] (auto-tuned entropy temperature,
//!   α₀ = 0.01, lr 1e-3, H̄ = −5).
//! - π: L_π = E[α log π(ã|s) − min(Q₁, Q₂)(s, ã)], ã ~ π(·|s) reparameterised;
//!   the critic's encoder features enter detached, so only the heads are
//!   differentiated w.r.t. the action. For the first `bc_steps` updates
//!   (default 0) the Q term is replaced by the log-likelihood of the dataset
//!   action, N(a; tanh μ(s), σ(s)) — the behaviour-cloning warm start of the
//!   CQL reference code (Kumar et al.'s `policy_eval_start`, CORL's
//!   `bc_steps`); the critic trains as usual meanwhile.
//! - Q: per head, MSE to y = r + γ (1 − terminated)(min Q̂(s', a') − α log π(a'|s'))
//!   plus the conservative term `weight · (T · logsumexp(Q(s, a_i)/T) − Q(s, a))`
//!   over 10 uniform, 10 π(·|s) and 10 π(·|s') actions, all scored at s,
//!   importance-corrected by the uniform density 2⁻⁵ and the policy's
//!   log-probs (CQL(H) with importance sampling, as in CORL). Heads summed.
//! - Optional Lagrange form: the conservative term becomes
//!   α' · weight · (penalty − gap) and α' is tuned to keep the penalty at
//!   `target_action_gap`.
//!
//! Cost: each state's critic encoding is computed once and all 31 actions
//! (data + 30 sampled) are scored on it in one head call; the actor runs once
//! on s (tracked) and once on s' (untracked, shared by the TD target and the
//! 10 next-state actions); target passes run without autodiff. That is 4
//! encoder forward passes and 2 backward passes per update.

use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::sac::{SoftActorCritic, actor_loss, alpha_loss};
use super::{
    LazyMetrics, LogScalar, PendingScalars, Readback, Trained, Update, checked_losses, constant,
    greedy_data_mse, mean_of, min_q, update_scalars,
};
use crate::batch::TensorBatch;
use crate::checkpoint::{PartReader, PartWriter};
use crate::config::RunConfig;
use crate::dist::TanhGaussian;
use crate::error::{AgentError, ConfigError};
use crate::nets::{ACTION_DIM, CriticFeatures, NetShape};
use crate::rng::AgentRng;

/// CQL hyper-parameters (`[cql]` in the presets).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CqlConfig {
    /// Initial entropy temperature α (paper: 0.01).
    pub alpha_init: f64,
    /// Adam learning rate of log α (paper: 1e-3).
    pub alpha_lr: f64,
    /// Target entropy H̄ (paper: −5 = −|A|).
    pub target_entropy: f64,
    /// Uniform random actions per state in the conservative term (paper: 10).
    pub n_random: usize,
    /// Policy actions per state, drawn at s and again at s' (paper: 10 + 10).
    pub n_policy: usize,
    /// Weight of the conservative term (paper: 1).
    pub weight: f64,
    /// Temperature T of the logsumexp (paper: 1).
    pub temperature: f64,
    /// Importance-correct the sampled actions by their densities (default: true).
    pub importance_sample: bool,
    /// Subtract α log π(a'|s') in the TD target (SAC's soft backup; default: true).
    pub backup_entropy: bool,
    /// Tune the conservative weight with a Lagrange multiplier (default: false).
    pub lagrange: bool,
    /// Penalty level the Lagrange multiplier keeps (CQL paper: 5–10; default: 10).
    pub target_action_gap: f64,
    /// Initial Lagrange multiplier α' (default: 1).
    pub lagrange_init: f64,
    /// Adam learning rate of log α' (default: 1e-4).
    pub lagrange_lr: f64,
    /// Updates at the start whose actor loss is α log π − log-likelihood of
    /// the dataset action instead of α log π − Q (default: 0, none; absent in
    /// configs written before it existed).
    #[serde(default)]
    pub bc_steps: u64,
}

impl CqlConfig {
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key, value: String, expected: &str| ConfigError::Invalid {
            key,
            value,
            expected: expected.into(),
        };
        let positive = |key, v: f64| {
            if v > 0.0 && v.is_finite() {
                Ok(())
            } else {
                Err(bad(key, v.to_string(), "a finite number > 0"))
            }
        };
        positive("cql.alpha_init", self.alpha_init)?;
        positive("cql.alpha_lr", self.alpha_lr)?;
        positive("cql.temperature", self.temperature)?;
        positive("cql.lagrange_init", self.lagrange_init)?;
        positive("cql.lagrange_lr", self.lagrange_lr)?;
        if !(self.weight >= 0.0 && self.weight.is_finite()) {
            return Err(bad(
                "cql.weight",
                self.weight.to_string(),
                "a finite number ≥ 0",
            ));
        }
        if !self.target_entropy.is_finite() || !self.target_action_gap.is_finite() {
            return Err(bad(
                "cql.target_entropy / cql.target_action_gap",
                format!("{} / {}", self.target_entropy, self.target_action_gap),
                "finite numbers",
            ));
        }
        if self.n_random + 2 * self.n_policy == 0 {
            return Err(bad(
                "cql.n_random",
                "0".into(),
                "at least one sampled action",
            ));
        }
        Ok(())
    }
}

/// Scalars a CQL update with the Lagrange multiplier reports, in order.
pub const METRICS_LAGRANGE: &[&str] = &[
    "losses/critic",
    "losses/actor",
    "losses/alpha",
    "losses/td",
    "losses/cql_penalty",
    "q/mean",
    "q/target_mean",
    "q/random_mean",
    "q/policy_mean",
    "alpha",
    "policy/log_prob_mean",
    "policy/log_std_mean",
    "policy/log_det_mean",
    "policy/data_mse",
    "losses/lagrange",
    "lagrange/alpha_prime",
];

/// Scalars a CQL update without the Lagrange multiplier reports, in order:
/// [`METRICS_LAGRANGE`] less its last two.
pub const METRICS: &[&str] = METRICS_LAGRANGE.split_at(METRICS_LAGRANGE.len() - 2).0;

/// Where the policy's log π comes from and how close it is to the data:
/// the mean log σ, the mean tanh log-det of its samples (see
/// [`crate::dist::tanh_log_det`]) and the MSE of its greedy action to the
/// dataset action. A CQL actor that does not imitate expert data shows here.
pub fn policy_diagnostics(
    dist: &TanhGaussian,
    sampled: &Tensor<2>,
    data_actions: &Tensor<2>,
) -> LazyMetrics {
    vec![
        ("policy/log_std_mean", mean_of(dist.log_std())),
        (
            "policy/log_det_mean",
            mean_of(&crate::dist::tanh_log_det(sampled.clone())),
        ),
        ("policy/data_mse", greedy_data_mse(dist, data_actions)),
    ]
}

/// Row-wise T · logsumexp(x / T), computed stably.
///
/// # Shapes
/// - x: `[B, K]`
/// - output: `[B]`
pub fn soft_max_rows(x: Tensor<2>, temperature: f64) -> Tensor<1> {
    let x = x.div_scalar(temperature);
    let m = x.clone().max_dim(1).detach();
    let lse = (x - m.clone()).exp().sum_dim(1).log() + m;
    lse.squeeze_dim::<1>(1).mul_scalar(temperature)
}

/// Q values and log-densities of the actions the conservative term samples,
/// all scored at s.
#[derive(Debug, Clone)]
pub struct SampledQ {
    /// Q(s, a) for uniform actions, `[B, n_random]`.
    pub random: Tensor<2>,
    /// Q(s, a) for a ~ π(·|s), `[B, n_policy]`.
    pub current: Tensor<2>,
    /// log π(a|s) of those, `[B, n_policy]` (no gradient).
    pub current_log_pi: Tensor<2>,
    /// Q(s, a) for a ~ π(·|s'), `[B, n_policy]`.
    pub next: Tensor<2>,
    /// log π(a|s') of those, `[B, n_policy]` (no gradient).
    pub next_log_pi: Tensor<2>,
}

/// The CQL(H) gap of one head, E_s[T · logsumexp_i(Q(s, a_i)/T) − Q(s, a_data)].
///
/// With `importance_sample` each sampled Q is divided by its proposal
/// density (log-space: minus log 2⁻⁵ for uniform actions, minus log π for
/// policy actions), a Monte-Carlo estimate of log ∫ exp Q(s, a) da. Without,
/// the plain logsumexp over the sampled actions and the data action is used
/// (CQL's original variant).
///
/// # Shapes
/// - q_data: `[B]`
/// - output: `[1]`
pub fn cql_penalty(
    q_data: Tensor<1>,
    sampled: SampledQ,
    temperature: f64,
    importance_sample: bool,
) -> Tensor<1> {
    let cat = if importance_sample {
        let log_uniform_density = -(ACTION_DIM as f64) * std::f64::consts::LN_2;
        Tensor::cat(
            vec![
                sampled.random.sub_scalar(log_uniform_density),
                sampled.next - sampled.next_log_pi,
                sampled.current - sampled.current_log_pi,
            ],
            1,
        )
    } else {
        Tensor::cat(
            vec![
                sampled.random,
                q_data.clone().unsqueeze_dim::<2>(1),
                sampled.next,
                sampled.current,
            ],
            1,
        )
    };
    (soft_max_rows(cat, temperature) - q_data).mean()
}

/// The conservative term added to the critic loss: `multiplier · (penalty − gap)`
/// (without Lagrange: multiplier = weight, gap = 0).
pub fn conservative_term(penalty: Tensor<1>, multiplier: f64, gap: f64) -> Tensor<1> {
    penalty.sub_scalar(gap).mul_scalar(multiplier)
}

/// L_Q: both heads' TD mean squared error plus their conservative terms.
///
/// # Shapes
/// - q1, q2, target: `[B]`; conservative1, conservative2: `[1]`
/// - output: (total loss `[1]`, TD part `[1]`)
pub fn critic_loss(
    q1: Tensor<1>,
    q2: Tensor<1>,
    target: Tensor<1>,
    conservative1: Tensor<1>,
    conservative2: Tensor<1>,
) -> (Tensor<1>, Tensor<1>) {
    let td = super::sac::critic_loss(q1, q2, target);
    (td.clone() + conservative1 + conservative2, td)
}

/// The Lagrange multiplier's loss −½ α' · weight · Σ_heads (penalty − gap);
/// minimising it raises α' while the penalty exceeds the gap.
///
/// # Shapes
/// - log_alpha_prime: `[1]` (tracked); penalties: `[1]` (no gradient)
/// - output: `[1]`
pub fn lagrange_loss(
    log_alpha_prime: Tensor<1>,
    penalty1: Tensor<1>,
    penalty2: Tensor<1>,
    weight: f64,
    gap: f64,
) -> Tensor<1> {
    let alpha_prime = log_alpha_prime.exp().clamp(0.0, 1e6);
    let gaps = penalty1.sub_scalar(gap) + penalty2.sub_scalar(gap);
    (alpha_prime * gaps).mul_scalar(-0.5 * weight)
}

/// The noise of the sampled actions of one update, drawn before its passes.
struct SampleDraws {
    /// `[B, n_random, 5]`, uniform in [−1, 1].
    uniform: Tensor<3>,
    /// `[B·n_policy, 5]` standard normal, for π(·|s) and for π(·|s').
    current: Tensor<2>,
    next: Tensor<2>,
}

/// A CQL agent: SAC actor, twin critic + target, α, optional Lagrange α'.
#[derive(Clone)]
pub struct Cql {
    cfg: CqlConfig,
    pub(crate) nets: SoftActorCritic,
    log_alpha_prime: Option<Trained<LogScalar>>,
    pub(crate) rng: AgentRng,
    pub(crate) step: u64,
}

impl Cql {
    /// Builds the networks for `config` on the autodiff `device`.
    pub fn new(
        config: &RunConfig,
        shape: NetShape,
        mut rng: AgentRng,
        device: &Device,
    ) -> Result<Self, AgentError> {
        let cfg = config.cql.clone();
        let nets = SoftActorCritic::new(
            config,
            shape,
            &mut rng,
            device,
            (cfg.alpha_init, cfg.alpha_lr),
        )?;
        let log_alpha_prime = cfg
            .lagrange
            .then(|| Trained::new(LogScalar::new(cfg.lagrange_init, device), cfg.lagrange_lr));
        Ok(Self {
            nets,
            log_alpha_prime,
            rng,
            step: 0,
            cfg,
        })
    }

    /// The scalars [`update`](Self::update) returns.
    pub fn metric_names(&self) -> &'static [&'static str] {
        if self.cfg.lagrange {
            METRICS_LAGRANGE
        } else {
            METRICS
        }
    }

    /// The current entropy temperature α.
    pub fn alpha(&self) -> f64 {
        self.nets.alpha()
    }
}

impl Update for Cql {
    /// One CQL update (see the module docs); nothing changes on a non-finite loss.
    fn update_with(
        &mut self,
        batch: &TensorBatch,
        readback: Readback,
    ) -> Result<PendingScalars, AgentError> {
        let step = self.step + 1;
        let rng_before = self.rng.clone();
        let cfg = self.cfg.clone();
        let b = batch.len();
        let device = batch.obs.device();
        let alpha = self.nets.alpha_tensor();
        let obs = batch.obs.clone();
        // Every draw first, in the order the module docs give (π at s, π at
        // s', the sampled actions), so the passes below can run side by side
        // and still see the same numbers.
        let noise_pi = self.rng.normal([b, ACTION_DIM], &device);
        let noise_next = self.inner_normal(b);
        let draws = self.draw_sampled_actions(b);
        let nets = &self.nets;

        // Three independent passes: π at s (tracked), the critic's encoder at
        // s (tracked), π at s' with the target critic (untracked).
        let ((dist_s, a_pi, log_pi), (features, (dist_next, y))) = rayon::join(
            || {
                let dist = TanhGaussian::new(nets.actor.net.forward(obs.clone()));
                let (a_pi, log_pi) = dist.rsample(noise_pi);
                (dist, a_pi, log_pi)
            },
            || {
                rayon::join(
                    || nets.critic.online.net.encode(obs.clone()),
                    || nets.next_state_target(batch, noise_next, alpha.clone(), cfg.backup_entropy),
                )
            },
        );
        let diagnostics = policy_diagnostics(&dist_s, &a_pi, &batch.actions);
        let (alpha_loss, mut metrics) = alpha_loss(
            nets.log_alpha.net.log_value.val(),
            log_pi.clone().detach(),
            cfg.target_entropy,
        );
        metrics.extend(diagnostics);

        // The actor's loss, then Q at the data action and the 30 sampled ones:
        // in turn, as both pass through the critic's heads.
        let actor_loss = if step <= cfg.bc_steps {
            let bc = dist_s.action_log_likelihood(batch.actions.clone());
            actor_loss(alpha.clone(), log_pi, bc)
        } else {
            let (qp1, qp2) = nets.actor_q(&features, a_pi);
            actor_loss(alpha.clone(), log_pi, min_q(qp1, qp2))
        };
        let [(q1, s1), (q2, s2)] = self.score_sampled_actions(
            &features,
            &dist_s,
            &dist_next,
            batch.actions.clone(),
            draws,
        );
        metrics.push(("q/mean", mean_of(&q1)));
        metrics.push(("q/target_mean", mean_of(&y)));
        metrics.push(("q/random_mean", mean_of(&s1.random)));
        metrics.push(("q/policy_mean", mean_of(&s1.current)));
        let p1 = cql_penalty(q1.clone(), s1, cfg.temperature, cfg.importance_sample);
        let p2 = cql_penalty(q2.clone(), s2, cfg.temperature, cfg.importance_sample);
        metrics.push((
            "losses/cql_penalty",
            (p1.clone() + p2.clone()).detach().mul_scalar(0.5),
        ));

        let alpha_prime = self
            .log_alpha_prime
            .as_ref()
            .map(|ap| ap.net.value().clamp(0.0, 1e6));
        let (multiplier, gap) = match alpha_prime {
            Some(ap) => (cfg.weight * ap, cfg.target_action_gap),
            None => (cfg.weight, 0.0),
        };
        let lagrange = self.log_alpha_prime.as_ref().map(|ap| {
            lagrange_loss(
                ap.net.log_value.val(),
                p1.clone().detach(),
                p2.clone().detach(),
                cfg.weight,
                cfg.target_action_gap,
            )
        });
        let (critic_loss, td) = critic_loss(
            q1,
            q2,
            y,
            conservative_term(p1, multiplier, gap),
            conservative_term(p2, multiplier, gap),
        );
        metrics.push(("losses/td", td));

        let mut losses = vec![
            ("losses/critic", critic_loss.clone()),
            ("losses/actor", actor_loss.clone()),
            ("losses/alpha", alpha_loss.clone()),
        ];
        if let Some(l) = &lagrange {
            losses.push(("losses/lagrange", l.clone()));
        }
        // A refused update leaves the agent as it was, its random stream included.
        let losses = self
            .rng
            .rewind_on_err(rng_before, checked_losses(losses, step, readback))?;
        self.nets.step(alpha_loss, actor_loss, critic_loss);
        if let (Some(ap), Some(l)) = (self.log_alpha_prime.as_mut(), lagrange) {
            ap.step(l.backward());
        }
        self.step = step;
        metrics.push(("alpha", alpha));
        // α' is read on the host (only with the Lagrange term, off by default).
        let extra: Vec<_> = alpha_prime
            .map(|ap| ("lagrange/alpha_prime", ap))
            .into_iter()
            .collect();
        Ok(update_scalars(
            step,
            losses,
            metrics,
            &extra,
            self.metric_names(),
        ))
    }
}

impl Cql {
    /// The random draws of the sampled actions for a batch of `b` states, in
    /// order: the uniform actions, then the two policies' noise.
    fn draw_sampled_actions(&mut self, b: usize) -> SampleDraws {
        let (kr, kp) = (self.cfg.n_random, self.cfg.n_policy);
        SampleDraws {
            uniform: self
                .rng
                .uniform([b, kr, ACTION_DIM], -1.0, 1.0, &self.nets.inner_device),
            current: self.inner_normal(b * kp),
            next: self.inner_normal(b * kp),
        }
    }

    /// The conservative term's action block: each state's data action, then
    /// `n_random` uniform actions and `n_policy` draws from π(·|s) and from
    /// π(·|s'), all scored by both online heads at s in one pass over the
    /// shared features (state-major, `1 + n_random + 2·n_policy` per state).
    /// The sampled actions carry no gradient; the Q values do. Returns, per
    /// head, Q(s, a_data) `[B]` and the [`SampledQ`] of the others.
    fn score_sampled_actions(
        &self,
        features: &CriticFeatures,
        dist_s: &TanhGaussian,
        dist_next: &TanhGaussian,
        data_actions: Tensor<2>,
        draws: SampleDraws,
    ) -> [(Tensor<1>, SampledQ); 2] {
        let cfg = &self.cfg;
        let b = data_actions.dims()[0];
        let (kr, kp) = (cfg.n_random, cfg.n_policy);
        let random = draws.uniform;
        let (cur, cur_log_pi) = dist_s.inner().repeat(kp).rsample(draws.current);
        let (nxt, nxt_log_pi) = dist_next.repeat(kp).rsample(draws.next);
        let k = 1 + kr + 2 * kp;
        let all_actions = Tensor::cat(
            vec![
                data_actions.inner().unsqueeze_dim::<3>(1),
                random,
                cur.reshape([b, kp, ACTION_DIM]),
                nxt.reshape([b, kp, ACTION_DIM]),
            ],
            1,
        )
        .reshape([b * k, ACTION_DIM]);
        let (q1_all, q2_all) = self
            .nets
            .critic
            .online
            .net
            .q_from_features(features, constant(all_actions));
        let cur_log_pi = constant(cur_log_pi.reshape([b, kp]));
        let nxt_log_pi = constant(nxt_log_pi.reshape([b, kp]));
        let split = |q: Tensor<1>| {
            let q = q.reshape([b, k]);
            let data = q.clone().slice([0..b, 0..1]).squeeze_dim::<1>(1);
            let sampled = SampledQ {
                random: q.clone().slice([0..b, 1..1 + kr]),
                current: q.clone().slice([0..b, 1 + kr..1 + kr + kp]),
                current_log_pi: cur_log_pi.clone(),
                next: q.slice([0..b, 1 + kr + kp..k]),
                next_log_pi: nxt_log_pi.clone(),
            };
            (data, sampled)
        };
        [split(q1_all), split(q2_all)]
    }

    /// Standard-normal noise `[rows, 5]` without autodiff.
    fn inner_normal(&mut self, rows: usize) -> Tensor<2> {
        self.rng.normal([rows, ACTION_DIM], &self.nets.inner_device)
    }

    pub(crate) fn save_parts(&self, w: &mut PartWriter) -> Result<(), AgentError> {
        self.nets.save_parts(w)?;
        if let Some(ap) = &self.log_alpha_prime {
            ap.save(w, "log_alpha_prime")?;
        }
        Ok(())
    }

    pub(crate) fn load_parts(mut self, r: &PartReader) -> Result<Self, AgentError> {
        self.nets = self.nets.load_parts(r)?;
        if let Some(ap) = self.log_alpha_prime.take() {
            self.log_alpha_prime = Some(ap.load(r, "log_alpha_prime")?);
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

    fn t2(v: &[f32], rows: usize, device: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v.to_vec(), [rows, v.len() / rows]), device)
    }

    fn logsumexp(x: &[f64]) -> f64 {
        let m = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        m + x.iter().map(|v| (v - m).exp()).sum::<f64>().ln()
    }

    #[test]
    fn loss_functions_match_hand_computed_values() {
        let d = Device::flex();
        // T · logsumexp(x / T) row-wise, including large values.
        let x = [1.0f32, 2.0, 3.0, 100.0, 101.0, 99.0];
        let s = values(soft_max_rows(t2(&x, 2, &d), 2.0));
        assert_close(s[0], 2.0 * logsumexp(&[0.5, 1.0, 1.5]), 1e-6, "lse row 0");
        assert_close(
            s[1],
            2.0 * logsumexp(&[50.0, 50.5, 49.5]),
            1e-6,
            "lse row 1",
        );
    }

    #[test]
    fn penalty_matches_hand_computed_values() {
        let d = Device::flex();
        let q_data = [0.5f32, -1.0];
        let random = [1.0f32, 0.0, -0.5, 2.0];
        let current = [0.3f32, -0.2];
        let current_lp = [-1.5f32, 0.7];
        let next = [0.8f32, 0.1];
        let next_lp = [2.0f32, -3.0];
        let sampled = || SampledQ {
            random: t2(&random, 2, &d),
            current: t2(&current, 2, &d),
            current_log_pi: t2(&current_lp, 2, &d),
            next: t2(&next, 2, &d),
            next_log_pi: t2(&next_lp, 2, &d),
        };
        let log_u = -5.0 * std::f64::consts::LN_2;
        for temperature in [1.0, 0.5] {
            let mut expected = 0.0;
            for b in 0..2 {
                let cat = [
                    f64::from(random[2 * b]) - log_u,
                    f64::from(random[2 * b + 1]) - log_u,
                    f64::from(next[b] - next_lp[b]),
                    f64::from(current[b] - current_lp[b]),
                ];
                let scaled: Vec<f64> = cat.iter().map(|c| c / temperature).collect();
                expected += (temperature * logsumexp(&scaled) - f64::from(q_data[b])) / 2.0;
            }
            let p = cql_penalty(t1(&q_data, &d), sampled(), temperature, true);
            assert_close(values(p)[0], expected, 1e-5, "importance-sampled penalty");
        }
        let mut expected = 0.0;
        for b in 0..2 {
            let cat = [
                f64::from(random[2 * b]),
                f64::from(random[2 * b + 1]),
                f64::from(q_data[b]),
                f64::from(next[b]),
                f64::from(current[b]),
            ];
            expected += (logsumexp(&cat) - f64::from(q_data[b])) / 2.0;
        }
        let p = cql_penalty(t1(&q_data, &d), sampled(), 1.0, false);
        assert_close(values(p)[0], expected, 1e-5, "plain penalty");
        let c = conservative_term(t1(&[3.0], &d), 2.0, 1.0);
        assert_close(values(c)[0], 4.0, 1e-6, "conservative term");
        let (total, td) = critic_loss(
            t1(&[1.0, 2.0], &d),
            t1(&[0.0, 1.0], &d),
            t1(&[1.5, 1.5], &d),
            t1(&[0.5], &d),
            t1(&[-0.25], &d),
        );
        assert_close(values(td)[0], 1.5, 1e-6, "td");
        assert_close(values(total)[0], 1.75, 1e-6, "total");
        // −½ α' w Σ (p − gap), α' = 2, w = 3, gap = 1: −½·2·3·((4 − 1) + (0 − 1)).
        let l = lagrange_loss(
            t1(&[2.0f32.ln()], &d),
            t1(&[4.0], &d),
            t1(&[0.0], &d),
            3.0,
            1.0,
        );
        assert_close(values(l)[0], -6.0, 1e-5, "lagrange loss");
    }

    fn agent(extra: &[&str]) -> (Cql, RunConfig, Device) {
        let device = Device::flex().autodiff();
        let cfg = tiny_config(AlgoKind::Cql, extra);
        let shape = NetShape::of_run(&cfg);
        let agent = Cql::new(&cfg, shape, AgentRng::seed_from_u64(cfg.seed), &device).unwrap();
        (agent, cfg, device)
    }

    /// Samples `rows` tanh-Gaussian actions with the given noise in f64:
    /// (actions, log-probs); `state(r)` is the distribution row of sample r.
    fn sample(
        mean: &[f64],
        log_std: &[f64],
        noise: &[f32],
        rows: usize,
        state: impl Fn(usize) -> usize,
    ) -> (Vec<f64>, Vec<f64>) {
        let mut actions = Vec::with_capacity(rows * 5);
        let mut log_probs = Vec::with_capacity(rows);
        for r in 0..rows {
            let s = state(r);
            let (m, ls) = (&mean[s * 5..s * 5 + 5], &log_std[s * 5..s * 5 + 5]);
            let u: Vec<f64> = (0..5)
                .map(|i| m[i] + ls[i].clamp(-20.0, 2.0).exp() * f64::from(noise[r * 5 + i]))
                .collect();
            actions.extend(u.iter().map(|x| x.tanh()));
            log_probs.push(tanh_gaussian_log_prob(m, ls, &u));
        }
        (actions, log_probs)
    }

    /// Every CQL loss of an update against an independent scalar
    /// recomputation that replays the agent's random draws.
    #[test]
    fn update_losses_match_a_scalar_recomputation() {
        let cases: [&[&str]; 3] = [
            &[],
            &[
                "cql.weight=2.0",
                "cql.temperature=2.0",
                "cql.backup_entropy=false",
            ],
            &[
                "cql.lagrange=true",
                "cql.target_action_gap=0.5",
                "cql.lagrange_init=3.0",
            ],
        ];
        for extra in cases {
            let (mut agent, cfg, device) = agent(extra);
            let c = cfg.cql.clone();
            let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
            let (kr, kp) = (c.n_random, c.n_policy);
            for seed in [1, 2] {
                agent.update(&fixed_batch(seed, b, h, &device).0).unwrap();
            }
            let (batch, raw) = fixed_batch(12, b, h, &device);
            let alpha = agent.alpha();
            let alpha_prime = agent.log_alpha_prime.as_ref().map(|a| a.net.value());

            // Replay the update's draws, in its order.
            let mut rng = agent.rng.clone();
            let eps_pi = rng.normal_vec(b * 5);
            let eps_next = rng.normal_vec(b * 5);
            let random = rng.uniform_vec(b * kr * 5, -1.0, 1.0);
            let eps_cur = rng.normal_vec(b * kp * 5);
            let eps_nxt = rng.normal_vec(b * kp * 5);

            let out = agent.nets.actor.net.forward(batch.obs.clone());
            let (mean_s, ls_s) = (values(out.mean), values(out.log_std));
            let out = agent.nets.actor.net.forward(batch.next_obs.clone());
            let (mean_n, ls_n) = (values(out.mean), values(out.log_std));
            let (a_pi, lp_pi) = sample(&mean_s, &ls_s, &eps_pi, b, |r| r);
            let (a_next, lp_next) = sample(&mean_n, &ls_n, &eps_next, b, |r| r);
            let (a_cur, lp_cur) = sample(&mean_s, &ls_s, &eps_cur, b * kp, |r| r / kp);
            let (a_nxt, lp_nxt) = sample(&mean_n, &ls_n, &eps_nxt, b * kp, |r| r / kp);

            let critic = &agent.nets.critic.online.net;
            let q_at = |actions: &[f64]| {
                let (q1, q2) = critic.forward(batch.obs.clone(), tensor2(actions, b, &device));
                (values(q1), values(q2))
            };
            let (qp1, qp2) = q_at(&a_pi);
            let (qd1, qd2) = q_at(
                &raw.actions
                    .iter()
                    .map(|&x| f64::from(x))
                    .collect::<Vec<_>>(),
            );
            let (tq1, tq2) = agent.nets.critic.target.forward(
                batch.next_obs.clone().inner(),
                tensor2(&a_next, b, &device).inner(),
            );
            let (tq1, tq2) = (values(tq1), values(tq2));
            // Q at s of sample j of every state: gather row b·k + j for each b.
            let group = |acts: &[f64], k: usize, j: usize| -> Vec<f64> {
                (0..b)
                    .flat_map(|s| acts[(s * k + j) * 5..(s * k + j) * 5 + 5].to_vec())
                    .collect()
            };
            let random_f64: Vec<f64> = random.iter().map(|&x| f64::from(x)).collect();
            let q_rand: Vec<_> = (0..kr).map(|j| q_at(&group(&random_f64, kr, j))).collect();
            let q_cur: Vec<_> = (0..kp).map(|j| q_at(&group(&a_cur, kp, j))).collect();
            let q_nxt: Vec<_> = (0..kp).map(|j| q_at(&group(&a_nxt, kp, j))).collect();

            let (mut l_alpha, mut l_actor, mut td) = (0.0, 0.0, 0.0);
            let mut penalty = [0.0f64; 2];
            let log_u = -5.0 * std::f64::consts::LN_2;
            let t = c.temperature;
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
                for (head, p) in penalty.iter_mut().enumerate() {
                    let pick = |q: &(Vec<f64>, Vec<f64>)| if head == 0 { q.0[s] } else { q.1[s] };
                    let mut cat: Vec<f64> = q_rand.iter().map(|q| pick(q) - log_u).collect();
                    cat.extend((0..kp).map(|j| pick(&q_nxt[j]) - lp_nxt[s * kp + j]));
                    cat.extend((0..kp).map(|j| pick(&q_cur[j]) - lp_cur[s * kp + j]));
                    let scaled: Vec<f64> = cat.iter().map(|x| x / t).collect();
                    let q_data = if head == 0 { qd1[s] } else { qd2[s] };
                    *p += (t * logsumexp(&scaled) - q_data) / b as f64;
                }
            }
            let (mult, gap) = match alpha_prime {
                Some(ap) => (c.weight * ap, c.target_action_gap),
                None => (c.weight, 0.0),
            };
            let critic_total = td + mult * (penalty[0] - gap) + mult * (penalty[1] - gap);

            let m = agent.update(&batch).unwrap();
            assert_close(metric(&m, "losses/alpha"), l_alpha, 1e-4, "alpha loss");
            assert_close(metric(&m, "losses/actor"), l_actor, 1e-3, "actor loss");
            assert_close(metric(&m, "losses/td"), td, 1e-4, "td loss");
            assert_close(
                metric(&m, "losses/cql_penalty"),
                (penalty[0] + penalty[1]) / 2.0,
                1e-4,
                "penalty",
            );
            assert_close(
                metric(&m, "losses/critic"),
                critic_total,
                1e-4,
                "critic loss",
            );
            assert_close(metric(&m, "alpha"), alpha, 1e-9, "alpha");
            if let Some(ap) = alpha_prime {
                let expected = -0.5 * ap * c.weight * (penalty[0] - gap + penalty[1] - gap);
                assert_close(
                    metric(&m, "losses/lagrange"),
                    expected,
                    1e-4,
                    "lagrange loss",
                );
                assert_close(metric(&m, "lagrange/alpha_prime"), ap, 1e-9, "alpha'");
            }
            let names: Vec<&str> = m.iter().map(|(n, _)| *n).collect();
            assert_eq!(names, agent.metric_names());
        }
    }

    #[test]
    fn a_non_finite_loss_leaves_the_agent_untouched() {
        let (mut agent, cfg, device) = agent(&[]);
        let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
        let (_, mut raw) = fixed_batch(6, b, h, &device);
        raw.obs[3] = f32::INFINITY;
        let batch = raw.tensors(b, h, &device);
        let rng = agent.rng.state();
        let actor = crate::paths::param_values(&agent.nets.actor.net);
        let err = agent.update(&batch).unwrap_err();
        assert!(
            matches!(err, AgentError::NonFiniteLoss { step: 1, .. }),
            "{err}"
        );
        assert_eq!(agent.step, 0);
        assert_eq!(agent.rng.state(), rng);
        assert_eq!(crate::paths::param_values(&agent.nets.actor.net), actor);
        // The next good batch proceeds as update 1.
        agent.update(&fixed_batch(7, b, h, &device).0).unwrap();
        assert_eq!(agent.step, 1);
    }

    #[test]
    fn training_on_a_fixed_batch_makes_the_critic_conservative() {
        // Target entropy −50: log π stays below −H̄ = 50 here (asserted), so α must fall.
        let (mut agent, cfg, device) = agent(&["train.lr=1e-3", "cql.target_entropy=-50.0"]);
        let (batch, _) = fixed_batch(5, cfg.train.batch_size, cfg.env.obs_size, &device);
        let first = agent.update(&batch).unwrap();
        let mut last = first.clone();
        for _ in 0..150 {
            last = agent.update(&batch).unwrap();
        }
        // The conservative gap shrinks and data actions outscore random ones.
        let (p0, p1) = (
            metric(&first, "losses/cql_penalty"),
            metric(&last, "losses/cql_penalty"),
        );
        assert!(p1 < p0 - 0.5, "penalty {p0} → {p1}");
        assert!(
            metric(&last, "q/mean") > metric(&last, "q/random_mean"),
            "{last:?}"
        );
        // α adapts: the policy's entropy stays above the target, so α falls.
        assert!(metric(&last, "policy/log_prob_mean") < 50.0, "{last:?}");
        assert!(metric(&last, "alpha") < cfg.cql.alpha_init, "{last:?}");
    }
}
