//! The RL algorithms and the [`Agent`] a training loop drives: CQL, IQL and
//! BC offline, SAC and SACfD online (`crate::train::online`).
//!
//! Each algorithm file (`cql.rs`, `iql.rs`, `bc.rs`, `sac.rs`) holds its config and
//! pure loss functions named for the paper's terms, returning the loss and
//! the scalars worth logging; its `update` only sequences them: target
//! quantities without autodiff, every loss from the pre-update networks, a
//! finiteness check of every loss (`checked_losses`), then one Adam step per
//! network and the soft target update, and the scalars in the agent's metric
//! order (`update_scalars`). Nothing is changed when a loss is not finite,
//! so a training loop can stop with the last good state intact. On a GPU a
//! loop defers the check and every read ([`Readback::Deferred`]) to its log
//! boundaries, so that no update waits for the device. SAC, SACfD and CQL share their networks and the SAC half of the
//! update (`sac::SoftActorCritic`).
//!
//! A training loop ([`crate::train`](mod@crate::train)) drives an agent as: sample a batch → augment →
//! [`Agent::update`] → record the returned scalars → every K updates
//! evaluate with [`Agent::policy`] (batched greedy inference) → checkpoint
//! with [`crate::checkpoint::Checkpoints`].

pub mod bc;
pub mod cql;
pub mod iql;
pub mod sac;

use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Gradients, Tensor};

use crate::batch::TensorBatch;
use crate::checkpoint::{PartReader, PartWriter};
use crate::config::{AlgoKind, ReadbackMode, RunConfig};
use crate::dist::TanhGaussian;
use crate::error::AgentError;
use crate::nets::{Actor, Critic, NetShape};
use crate::policy::GreedyPolicy;
use crate::rng::AgentRng;
use crate::target::soft_update;

/// The scalars one update reports, by namespaced name (`losses/critic`, `q/mean`, ...).
pub type UpdateMetrics = Vec<(&'static str, f64)>;

/// A loss-side scalar not read yet: reading every scalar once, after all
/// losses are built, keeps the update free of intermediate synchronisation.
pub type LazyMetrics = Vec<(&'static str, Tensor<1>)>;

/// Reads lazily computed scalars (each a one-element tensor).
pub fn read_metrics(metrics: LazyMetrics) -> UpdateMetrics {
    metrics
        .into_iter()
        .map(|(name, t)| (name, f64::from(t.into_scalar::<f32>())))
        .collect()
}

/// `values` in the order of `names` (an algorithm's `metrics.csv` columns),
/// names it does not list last.
pub(crate) fn in_metric_order(mut values: UpdateMetrics, names: &[&str]) -> UpdateMetrics {
    values.sort_by_key(|(name, _)| names.iter().position(|m| m == name).unwrap_or(usize::MAX));
    values
}

/// Fails with [`AgentError::NonFiniteLoss`] naming the first non-finite loss.
pub(crate) fn check_finite(losses: &UpdateMetrics, step: u64) -> Result<(), AgentError> {
    match losses.iter().find(|(_, v)| !v.is_finite()) {
        Some(&(loss, value)) => Err(AgentError::NonFiniteLoss {
            loss,
            value,
            step,
            previous: step - 1,
        }),
        None => Ok(()),
    }
}

/// When an update's losses are read back to the host and checked finite.
///
/// On the CPU a read costs nothing (Flex computes eagerly), so every update
/// is checked before its optimizer steps and a refused update changes no
/// weight. On a GPU each read is a wait for the device to drain its queue,
/// which stops the host from queueing the next update while the device runs
/// this one, so a training loop defers the reads ([`PendingScalars`]) to its
/// log, evaluation and checkpoint boundaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Readback {
    /// Read and check the losses before the optimizer steps (the CPU's way).
    Checked,
    /// Read nothing: the steps are applied and the scalars come back lazily.
    Deferred,
}

impl Readback {
    /// What a training loop on `device` uses: [`Readback::Checked`] on the
    /// CPU (Flex), [`Readback::Deferred`] on a GPU.
    pub fn for_device(device: &Device) -> Self {
        if crate::device::is_flex(device) {
            Readback::Checked
        } else {
            Readback::Deferred
        }
    }

    /// A run's readback: `train.readback`, `auto` resolved for `device`.
    pub fn of_run(mode: ReadbackMode, device: &Device) -> Self {
        match mode {
            ReadbackMode::Auto => Self::for_device(device),
            ReadbackMode::Checked => Readback::Checked,
            ReadbackMode::Deferred => Readback::Deferred,
        }
    }
}

/// The losses of an update before its optimizer steps: read and checked
/// now, or left on the device.
pub(crate) enum Losses {
    /// Read back and finite.
    Read(UpdateMetrics),
    /// Not read yet ([`Readback::Deferred`]).
    Lazy(LazyMetrics),
}

/// Applies `readback` to an update's losses: [`Readback::Checked`] reads
/// them back — the update's one wait for its scalars — and refuses a
/// non-finite one before any optimizer step, so a refused update changes no
/// weight.
pub(crate) fn checked_losses(
    losses: LazyMetrics,
    step: u64,
    readback: Readback,
) -> Result<Losses, AgentError> {
    match readback {
        Readback::Checked => {
            let losses = read_metrics(losses);
            check_finite(&losses, step)?;
            Ok(Losses::Read(losses))
        }
        Readback::Deferred => Ok(Losses::Lazy(losses)),
    }
}

/// One algorithm's gradient update (each algorithm file implements it).
pub(crate) trait Update {
    /// One update on `batch`, its losses read back and checked when
    /// `readback` says ([`Readback`]); on a refused (non-finite) checked
    /// update nothing is changed.
    fn update_with(
        &mut self,
        batch: &TensorBatch,
        readback: Readback,
    ) -> Result<PendingScalars, AgentError>;

    /// A checked update, its scalars read back (the algorithms' own tests;
    /// [`Agent::update`] is the same for any algorithm).
    #[cfg(test)]
    fn update(&mut self, batch: &TensorBatch) -> Result<UpdateMetrics, AgentError> {
        self.update_with(batch, Readback::Checked)?.read()
    }
}

/// An update's scalars, not necessarily read back yet: its losses, the
/// metrics it gathered, in the order of the agent's metric names.
/// [`read`](Self::read) waits for the device and checks the losses (again
/// for a checked update: a no-op).
pub struct PendingScalars {
    step: u64,
    losses: Losses,
    metrics: LazyMetrics,
    /// Host-side values (read before the update).
    extra: Vec<(&'static str, f64)>,
    names: &'static [&'static str],
}

impl PendingScalars {
    /// The update these scalars belong to (1-based).
    pub fn step(&self) -> u64 {
        self.step
    }

    /// The scalars as host values, in the agent's metric order; a deferred
    /// update's non-finite loss is [`AgentError::NonFiniteLoss`] here (its
    /// optimizer steps, and those of any update after it, were applied).
    pub fn read(self) -> Result<UpdateMetrics, AgentError> {
        let mut scalars = match self.losses {
            Losses::Read(losses) => losses,
            Losses::Lazy(losses) => {
                let losses = read_metrics(losses);
                check_finite(&losses, self.step)?;
                losses
            }
        };
        scalars.extend(read_metrics(self.metrics));
        scalars.extend(self.extra);
        Ok(in_metric_order(scalars, self.names))
    }
}

/// What an update returns: its losses, then the metrics it gathered, then
/// `extra` (host-side values), in the order of `names`, read back when the
/// caller asks.
pub(crate) fn update_scalars(
    step: u64,
    losses: Losses,
    metrics: LazyMetrics,
    extra: &[(&'static str, f64)],
    names: &'static [&'static str],
) -> PendingScalars {
    PendingScalars {
        step,
        losses,
        metrics,
        extra: extra.to_vec(),
        names,
    }
}

/// The optimizer every network uses: Adam with PyTorch's defaults
/// (β = (0.9, 0.999), ε = 1e-8), as the reference implementation did; burn's
/// own default ε is 1e-5.
pub(crate) fn adam() -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(1e-8).init()
}

/// A network together with its own optimizer and learning rate.
#[derive(Clone)]
pub(crate) struct Trained<M: Module> {
    pub(crate) net: M,
    optim: ModuleOptimizer,
    lr: f64,
}

impl<M: Module> Trained<M> {
    pub(crate) fn new(net: M, lr: f64) -> Self {
        Self {
            net,
            optim: adam(),
            lr,
        }
    }

    /// One Adam step on the gradients of a loss this network contributed to;
    /// gradients of other networks in `grads` are ignored.
    pub(crate) fn step(&mut self, grads: Gradients) {
        let grads = GradientsParams::from_grads(grads, &self.net);
        self.net = self.optim.step(self.lr, self.net.clone(), grads);
    }

    pub(crate) fn save(&self, w: &mut PartWriter, name: &str) -> Result<(), AgentError> {
        w.module(name, &self.net)?;
        w.optimizer(name, &self.optim)
    }

    pub(crate) fn load(self, r: &PartReader, name: &str) -> Result<Self, AgentError> {
        Ok(Self {
            net: r.module(name, self.net)?,
            optim: r.optimizer(name, self.optim)?,
            lr: self.lr,
        })
    }
}

/// A twin critic with its target copy (CQL and IQL): the target is kept
/// without autodiff and follows the critic by soft updates.
#[derive(Clone)]
pub(crate) struct CriticPair {
    pub(crate) online: Trained<Critic>,
    pub(crate) target: Critic,
}

impl CriticPair {
    pub(crate) fn new(critic: Critic, lr: f64) -> Self {
        Self {
            target: critic.valid(),
            online: Trained::new(critic, lr),
        }
    }

    /// θ' ← τ θ + (1 − τ) θ'.
    pub(crate) fn update_target(&mut self, tau: f64) {
        self.target = soft_update(&self.online.net, self.target.clone(), tau);
    }

    pub(crate) fn save(&self, w: &mut PartWriter) -> Result<(), AgentError> {
        self.online.save(w, "critic")?;
        w.module("critic_target", &self.target)
    }

    pub(crate) fn load(self, r: &PartReader) -> Result<Self, AgentError> {
        Ok(Self {
            online: self.online.load(r, "critic")?,
            target: r.module("critic_target", self.target)?,
        })
    }
}

/// A learnable scalar kept as its logarithm (the entropy temperature α, the
/// CQL Lagrange multiplier α'), so it stays positive under gradient steps.
#[derive(Module, Debug)]
pub struct LogScalar {
    /// log of the scalar, shape `[1]`.
    pub log_value: Param<Tensor<1>>,
}

impl LogScalar {
    /// A scalar starting at `value` (> 0).
    pub fn new(value: f64, device: &Device) -> Self {
        Self {
            log_value: Param::from_tensor(Tensor::from_floats([value.ln() as f32], device)),
        }
    }

    /// The scalar exp(log_value), read out.
    pub fn value(&self) -> f64 {
        f64::from(self.value_tensor().into_scalar::<f32>())
    }

    /// exp(log_value) as a `[1]` tensor without gradient, on the device: an
    /// update uses α this way so as not to wait for the device to read it.
    pub fn value_tensor(&self) -> Tensor<1> {
        self.log_value.val().exp().detach()
    }
}

/// An agent of any algorithm: what training, evaluation and checkpoints handle.
#[derive(Clone)]
pub enum Agent {
    /// Conservative Q-Learning.
    Cql(Box<cql::Cql>),
    /// Implicit Q-Learning.
    Iql(Box<iql::Iql>),
    /// Behaviour cloning.
    Bc(Box<bc::Bc>),
    /// SAC, or SACfD with its behaviour-cloning term (online).
    Sac(Box<sac::Sac>),
}

impl Agent {
    /// A fresh agent for `config.algo`, its networks initialised from
    /// `config.seed`. Training runs on `device.autodiff()`.
    pub fn new(config: &RunConfig, device: &Device) -> Result<Self, AgentError> {
        let device = device.clone().autodiff();
        let rng = AgentRng::seed_from_u64(config.seed);
        let shape = NetShape::of_run(config);
        Ok(match config.algo {
            AlgoKind::Cql => Agent::Cql(Box::new(cql::Cql::new(config, shape, rng, &device)?)),
            AlgoKind::Iql => Agent::Iql(Box::new(iql::Iql::new(config, shape, rng, &device)?)),
            AlgoKind::Bc => Agent::Bc(Box::new(bc::Bc::new(config, shape, rng, &device)?)),
            AlgoKind::Sac | AlgoKind::Sacfd => {
                Agent::Sac(Box::new(sac::Sac::new(config, shape, rng, &device)?))
            }
        })
    }

    /// One gradient update on `batch` (already augmented). On a non-finite
    /// loss nothing is changed and [`AgentError::NonFiniteLoss`] is returned.
    pub fn update(&mut self, batch: &TensorBatch) -> Result<UpdateMetrics, AgentError> {
        self.update_with(batch, Readback::Checked)?.read()
    }

    /// One gradient update whose scalars are read back when `readback`
    /// says: [`Readback::Checked`] is [`update`](Self::update);
    /// [`Readback::Deferred`] queues the whole update on the device and
    /// returns without waiting for it (a GPU training loop's way).
    pub fn update_with(
        &mut self,
        batch: &TensorBatch,
        readback: Readback,
    ) -> Result<PendingScalars, AgentError> {
        match self {
            Agent::Cql(a) => a.update_with(batch, readback),
            Agent::Iql(a) => a.update_with(batch, readback),
            Agent::Bc(a) => a.update_with(batch, readback),
            Agent::Sac(a) => a.update_with(batch, readback),
        }
    }

    /// Which algorithm this is.
    pub fn algo(&self) -> AlgoKind {
        match self {
            Agent::Cql(_) => AlgoKind::Cql,
            Agent::Iql(_) => AlgoKind::Iql,
            Agent::Bc(_) => AlgoKind::Bc,
            Agent::Sac(a) => a.algo(),
        }
    }

    /// Updates applied so far.
    pub fn step(&self) -> u64 {
        match self {
            Agent::Cql(a) => a.step,
            Agent::Iql(a) => a.step,
            Agent::Bc(a) => a.step,
            Agent::Sac(a) => a.step,
        }
    }

    /// Names of the scalars [`update`](Self::update) returns, in order (the
    /// metrics writer's columns).
    pub fn metric_names(&self) -> &'static [&'static str] {
        match self {
            Agent::Cql(a) => a.metric_names(),
            Agent::Iql(_) => iql::METRICS,
            Agent::Bc(_) => bc::METRICS,
            Agent::Sac(a) => a.metric_names(),
        }
    }

    /// The policy network (with autodiff).
    pub fn actor(&self) -> &Actor {
        match self {
            Agent::Cql(a) => &a.nets.actor.net,
            Agent::Iql(a) => &a.actor.net,
            Agent::Bc(a) => &a.actor.net,
            Agent::Sac(a) => &a.nets.actor.net,
        }
    }

    /// The Q network, if the algorithm has one (for the invariance analysis).
    pub fn critic(&self) -> Option<&Critic> {
        match self {
            Agent::Cql(a) => Some(&a.nets.critic.online.net),
            Agent::Iql(a) => Some(&a.critic.online.net),
            Agent::Sac(a) => Some(&a.nets.critic.online.net),
            Agent::Bc(_) => None,
        }
    }

    /// A snapshot of the current policy for batched greedy inference, without autodiff.
    pub fn policy(&self) -> GreedyPolicy {
        GreedyPolicy::new(self.actor().valid())
    }

    /// The agent's random generator (checkpoints save its state).
    pub(crate) fn rng(&self) -> &AgentRng {
        match self {
            Agent::Cql(a) => &a.rng,
            Agent::Iql(a) => &a.rng,
            Agent::Bc(a) => &a.rng,
            Agent::Sac(a) => &a.rng,
        }
    }

    /// Restores the step counter and generator of a checkpoint.
    pub(crate) fn set_progress(&mut self, step: u64, rng: AgentRng) {
        match self {
            Agent::Cql(a) => (a.step, a.rng) = (step, rng),
            Agent::Iql(a) => (a.step, a.rng) = (step, rng),
            Agent::Bc(a) => (a.step, a.rng) = (step, rng),
            Agent::Sac(a) => (a.step, a.rng) = (step, rng),
        }
    }

    /// Writes every network, target and optimizer state.
    pub(crate) fn save_parts(&self, w: &mut PartWriter) -> Result<(), AgentError> {
        match self {
            Agent::Cql(a) => a.save_parts(w),
            Agent::Iql(a) => a.save_parts(w),
            Agent::Bc(a) => a.save_parts(w),
            Agent::Sac(a) => a.save_parts(w),
        }
    }

    /// Replaces every network, target and optimizer state by the saved ones.
    pub(crate) fn load_parts(self, r: &PartReader) -> Result<Self, AgentError> {
        Ok(match self {
            Agent::Cql(a) => Agent::Cql(Box::new(a.load_parts(r)?)),
            Agent::Iql(a) => Agent::Iql(Box::new(a.load_parts(r)?)),
            Agent::Bc(a) => Agent::Bc(Box::new(a.load_parts(r)?)),
            Agent::Sac(a) => Agent::Sac(Box::new(a.load_parts(r)?)),
        })
    }
}

/// Moves a tensor computed without autodiff (a target-network output) into
/// the autodiff context as a constant, so it can meet tracked tensors.
pub(crate) fn constant<const D: usize>(t: Tensor<D>) -> Tensor<D> {
    t.autodiff()
}

/// Element-wise minimum of the twin heads.
pub(crate) fn min_q(q1: Tensor<1>, q2: Tensor<1>) -> Tensor<1> {
    q1.min_pair(q2)
}

/// Mean of a tensor as a `[1]` tensor metric.
pub(crate) fn mean_of<const D: usize>(t: &Tensor<D>) -> Tensor<1> {
    t.clone().detach().mean()
}

/// `policy/data_mse`: BC's objective, E‖tanh μ(s) − a‖², as a detached
/// scalar, so CQL and IQL report how well their actors imitate the data.
pub(crate) fn greedy_data_mse(dist: &TanhGaussian, actions: &Tensor<2>) -> Tensor<1> {
    bc::mse_loss(dist.greedy(), actions.clone()).detach()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::*;

    /// Every algorithm; the fixed batches carry expert flags for SACfD.
    const ALGOS: [AlgoKind; 5] = [
        AlgoKind::Cql,
        AlgoKind::Iql,
        AlgoKind::Bc,
        AlgoKind::Sac,
        AlgoKind::Sacfd,
    ];

    /// `fixed_batch` with every other transition flagged expert.
    fn flagged_batch(seed: u64, b: usize, h: usize, device: &Device) -> (TensorBatch, RawBatch) {
        let (batch, raw) = fixed_batch(seed, b, h, device);
        let flags: Vec<bool> = (0..b).map(|i| i % 2 == 1).collect();
        (batch.with_expert(&flags).unwrap(), raw)
    }

    /// The passes an update runs side by side (IQL's value / actor / critic,
    /// CQL's and SAC's actor / critic) give the same numbers however the
    /// pool schedules them: two runs on a 4-thread pool agree bit for bit,
    /// metrics and weights.
    #[test]
    fn concurrent_passes_are_reproducible() {
        let device = Device::flex();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap();
        for algo in ALGOS {
            let cfg = tiny_config(algo, &["nets.actor=equivariant", "nets.critic=equivariant"]);
            let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
            let run = || {
                pool.install(|| {
                    let mut agent = Agent::new(&cfg, &device).unwrap();
                    let metrics: Vec<Vec<u64>> = (1..=3)
                        .map(|seed| {
                            let m = agent.update(&flagged_batch(seed, b, h, &device).0).unwrap();
                            m.iter().map(|(_, v)| v.to_bits()).collect()
                        })
                        .collect();
                    (metrics, crate::paths::param_values(agent.actor()))
                })
            };
            assert!(run() == run(), "{algo:?}: two runs differ");
        }
    }

    /// The tiny preset's equivariant networks and both ablations (an
    /// equivariant actor with a CNN critic and value, and the reverse) build
    /// and train for every algorithm.
    #[test]
    fn equivariant_and_mixed_networks_train() {
        use crate::config::NetKind;
        let device = Device::flex();
        let kinds = [
            ["equivariant", "equivariant", "equivariant"],
            ["equivariant", "cnn", "cnn"],
            ["cnn", "equivariant", "equivariant"],
        ];
        for algo in ALGOS {
            for [actor, critic, value] in kinds {
                let set = [
                    format!("nets.actor={actor}"),
                    format!("nets.critic={critic}"),
                    format!("nets.value={value}"),
                ];
                let extra: Vec<&str> = set.iter().map(String::as_str).collect();
                let cfg = tiny_config(algo, &extra);
                let mut agent = Agent::new(&cfg, &device).unwrap();
                let expected = |k: &str| {
                    if k == "equivariant" {
                        NetKind::Equivariant
                    } else {
                        NetKind::Cnn
                    }
                };
                assert_eq!(agent.actor().kind(), expected(actor));
                if let Some(c) = agent.critic() {
                    assert_eq!(c.kind(), expected(critic));
                }
                let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
                for seed in [1, 2] {
                    let m = agent.update(&flagged_batch(seed, b, h, &device).0).unwrap();
                    assert!(
                        m.iter().all(|(_, v)| v.is_finite()),
                        "{algo:?} {set:?}: {m:?}"
                    );
                }
                assert_eq!(agent.step(), 2);
            }
        }
    }

    #[test]
    fn agents_report_their_declared_metrics_and_act_greedily() {
        let device = Device::flex();
        for algo in ALGOS {
            let cfg = tiny_config(algo, &[]);
            let mut agent = Agent::new(&cfg, &device).unwrap();
            assert_eq!(agent.algo(), algo);
            let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
            let (batch, raw) = flagged_batch(1, b, h, &device);
            let m = agent.update(&batch).unwrap();
            let names: Vec<&str> = m.iter().map(|(n, _)| *n).collect();
            assert_eq!(names, agent.metric_names(), "{algo:?}");
            assert_eq!(agent.step(), 1);
            assert_eq!(agent.critic().is_some(), algo != AlgoKind::Bc);

            let policy = agent.policy();
            let acts = policy.act_slices(&raw.obs, b, h).unwrap();
            let expected = values(agent.actor().forward(batch.obs.clone()).mean.tanh());
            assert_eq!(acts.len(), b * 5);
            for (a, e) in acts.iter().zip(&expected) {
                assert!((f64::from(*a) - e).abs() < 1e-6);
                assert!(a.abs() <= 1.0);
            }
            assert!(policy.act_slices(&raw.obs[1..], b, h).is_err());
        }
    }
}
