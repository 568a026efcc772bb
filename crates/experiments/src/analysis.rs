//! The invariant-critic analysis (the paper's appendix "Analysis of the
//! Invariant Critic", SPEC §6).
//!
//! Every dataset transition's (s, a) is rotated by K angles θ_k = 2πk/K,
//! k = 0 … K−1 (K = 128 in the paper), with the data crate's rotation — the
//! observation about the image centre (bilinear, edges extended), (dx, dy) by
//! ρ1 and clipped to [−1, 1], exactly as training augments — and the critic
//! scores every rotated pair by the mean of its two heads. Subtracting the
//! unrotated pair's value, ΔQ_k(s, a) = Q(g_k s, g_k a) − Q(s, a), removes
//! the large spread of Q across the dataset, so what is left shows how the
//! critic treats rotated copies of the data: an invariant C_N critic gives
//! ΔQ = 0 at the multiples of 2π/N that are exact on the pixel grid (90° for
//! any N divisible by 4), a CNN critic does not.
//!
//! Rotated copies are scored in batches of `rows_per_forward` (state, action)
//! rows, one critic forward each.
//!
//! [`actor_fit`] is the actor's counterpart for offline learning on expert
//! data: how far the greedy action tanh μ(s) is from the dataset's action, per
//! action component, and how often the gripper command p has the expert's
//! sign. It tells which part of the demonstrations an agent has not learnt
//! (a CQL actor only learns them through ∂Q/∂a).

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use equirl_data::{Dataset, ReplayBuffer, rotate_batch};
use serde::{Deserialize, Serialize};

use equirl_agents::error::AgentError;
use equirl_agents::nets::{ACTION_DIM, Critic, CriticFeatures, OBS_CHANNELS};
use equirl_agents::policy::GreedyPolicy;
use equirl_agents::run::RunError;

/// How the analysis is run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct AnalysisSettings {
    /// Number of angles K over [0, 2π) (paper: 128).
    pub angles: usize,
    /// Use at most this many transitions, evenly spaced over the dataset
    /// (default: all, as the paper).
    pub max_transitions: Option<usize>,
    /// (state, action) rows per critic forward.
    pub rows_per_forward: usize,
}

impl Default for AnalysisSettings {
    fn default() -> Self {
        Self {
            angles: 128,
            max_transitions: None,
            rows_per_forward: 256,
        }
    }
}

/// ΔQ per angle over the analysed transitions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CriticAnalysis {
    /// θ_k in radians.
    pub angles: Vec<f64>,
    /// Mean of ΔQ_k over transitions.
    pub mean: Vec<f64>,
    /// Standard deviation of ΔQ_k over transitions (population: divided by n).
    pub std: Vec<f64>,
    /// Transitions analysed.
    pub transitions: usize,
    /// Mean and std of the unrotated Q(s, a) (the scale ΔQ is relative to).
    pub q_mean: f64,
    /// See `q_mean`.
    pub q_std: f64,
}

/// The transition indices analysed: all, or `max` evenly spaced ones.
fn chosen(len: usize, max: Option<usize>) -> Vec<usize> {
    match max {
        Some(m) if m < len && m > 0 => (0..m).map(|i| i * len / m).collect(),
        _ => (0..len).collect(),
    }
}

/// Population mean and standard deviation.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// Mean-of-heads Q values of `n` states `obs` ([n, C, h, h] row-major) with
/// one action each (`actions`, [n, ACTION_DIM]).
fn mean_q(
    critic: &Critic,
    obs: Vec<f32>,
    actions: Vec<f32>,
    (n, h): (usize, usize),
    device: &Device,
) -> Result<Vec<f64>, RunError> {
    let obs = Tensor::<4>::from_data(TensorData::new(obs, [n, OBS_CHANNELS, h, h]), device);
    mean_q_of_features(critic, &critic.encode(obs), actions, device)
}

/// Mean-of-heads Q values of already encoded states, one action row each
/// (`actions`, [B, ACTION_DIM]): several action sets of the same states
/// share one encoder pass.
fn mean_q_of_features(
    critic: &Critic,
    features: &CriticFeatures,
    actions: Vec<f32>,
    device: &Device,
) -> Result<Vec<f64>, RunError> {
    let n = features.batch();
    let actions = Tensor::<2>::from_data(TensorData::new(actions, [n, ACTION_DIM]), device);
    let (q1, q2) = critic.q_from_features(features, actions);
    let q = (q1 + q2).div_scalar(2.0).into_data();
    let q = q.try_to_vec::<f32>().map_err(|e| AgentError::Shape {
        what: "critic output".into(),
        expected: format!("[{n}] f32"),
        got: format!("{e:?}"),
    })?;
    Ok(q.into_iter().map(f64::from).collect())
}

/// Mean-of-heads Q values of rows `rows` (pairs (transition, angle index)).
fn score(
    critic: &Critic,
    buffer: &ReplayBuffer,
    rows: &[(usize, usize)],
    angles: &[f64],
    device: &Device,
) -> Result<Vec<f64>, RunError> {
    let indices: Vec<usize> = rows.iter().map(|&(i, _)| i).collect();
    let mut batch = buffer.gather(&indices).map_err(RunError::Batch)?;
    let row_angles: Vec<f64> = rows.iter().map(|&(_, k)| angles[k]).collect();
    rotate_batch(&mut batch, &row_angles).map_err(RunError::Batch)?;
    let size = (batch.len(), batch.obs_size);
    mean_q(critic, batch.obs, batch.actions, size, device)
}

/// Runs the analysis of `critic` (any kind; autodiff is dropped) on every
/// transition of `dataset`. `progress(done, total)` counts scored rows.
pub fn critic_rotation_analysis(
    critic: &Critic,
    dataset: &Dataset,
    settings: &AnalysisSettings,
    mut progress: impl FnMut(usize, usize),
) -> Result<CriticAnalysis, RunError> {
    if settings.angles == 0 || settings.rows_per_forward == 0 {
        return Err(RunError::Usage(format!(
            "the critic analysis needs at least one angle and one row per forward (got {} \
             angles, {} rows)",
            settings.angles, settings.rows_per_forward
        )));
    }
    let critic = critic.valid();
    let device = critic.devices().into_iter().next().unwrap_or_default();
    let buffer = ReplayBuffer::from_dataset(dataset, true);
    let transitions = chosen(buffer.len(), settings.max_transitions);
    if transitions.is_empty() {
        return Err(RunError::Usage("the dataset has no transitions".into()));
    }
    let k = settings.angles;
    let angles: Vec<f64> = (0..k)
        .map(|j| std::f64::consts::TAU * j as f64 / k as f64)
        .collect();
    let rows: Vec<(usize, usize)> = transitions
        .iter()
        .flat_map(|&i| (0..k).map(move |j| (i, j)))
        .collect();
    let mut q = Vec::with_capacity(rows.len());
    for chunk in rows.chunks(settings.rows_per_forward) {
        q.extend(score(&critic, &buffer, chunk, &angles, &device)?);
        progress(q.len(), rows.len());
    }
    // q[t·K + j] is transition t at angle j; angle 0 is the identity (the
    // data crate leaves it bit-exact), so ΔQ at θ_0 is exactly 0.
    let base: Vec<f64> = (0..transitions.len()).map(|t| q[t * k]).collect();
    let (mut mean, mut std) = (Vec::with_capacity(k), Vec::with_capacity(k));
    for j in 0..k {
        let delta: Vec<f64> = (0..transitions.len())
            .map(|t| q[t * k + j] - base[t])
            .collect();
        let (m, s) = mean_std(&delta);
        mean.push(m);
        std.push(s);
    }
    let (q_mean, q_std) = mean_std(&base);
    Ok(CriticAnalysis {
        angles,
        mean,
        std,
        transitions: transitions.len(),
        q_mean,
        q_std,
    })
}

/// Names of the action components, in order.
pub const ACTION_NAMES: [&str; ACTION_DIM] = ["p", "dx", "dy", "dz", "dθ"];

/// How closely a greedy policy reproduces a dataset's actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorFit {
    /// Transitions scored.
    pub transitions: usize,
    /// Mean squared error of tanh μ(s) to the dataset action, per component
    /// ([`ACTION_NAMES`] order).
    pub mse: [f64; ACTION_DIM],
    /// Fraction of transitions whose greedy p has the dataset p's sign (the
    /// gripper closes when the expert closes it), over those with p ≠ 0.
    pub p_sign_agreement: f64,
    /// Whether the run's critic ranks the expert's p above its opposite (when
    /// a critic was given): tells a critic that has not learnt the gripper
    /// from an actor that does not follow its critic.
    pub gripper_critic: Option<GripperCritic>,
}

/// How often a critic prefers the expert's gripper command p, over the
/// transitions with p ≠ 0, in three comparisons. A CQL actor only learns p
/// through ∂Q/∂p at its own action: an actor with the wrong p where the
/// critic prefers the right one at a distance but not locally is caught in a
/// local optimum of Q; one whose critic agrees with it was misled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GripperCritic {
    /// Q(s, a) > Q(s, a with p negated), a the dataset action.
    pub at_data_action: Preference,
    /// Q(s, g with the expert's p) > Q(s, g with −p), g the greedy action.
    pub at_greedy_action: Preference,
    /// Q(s, g with p moved [`LOCAL_P_STEP`] toward the expert's sign) >
    /// Q(s, g): the sign of the local slope the actor's gradient follows.
    pub local_slope: Preference,
    /// Transitions whose greedy p has the wrong sign.
    pub actor_wrong: usize,
}

/// The step of [`GripperCritic::local_slope`]'s finite difference in p.
pub const LOCAL_P_STEP: f32 = 0.05;

/// A fraction of transitions, over all with p ≠ 0 and over those where the
/// greedy p has the wrong sign (None when there are none).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Preference {
    /// Over every transition with p ≠ 0.
    pub all: f64,
    /// Over the transitions where the actor's p is wrong.
    pub where_actor_wrong: Option<f64>,
}

impl ActorFit {
    /// The mean over components (what training reports as `policy/data_mse`).
    pub fn mean_mse(&self) -> f64 {
        self.mse.iter().sum::<f64>() / ACTION_DIM as f64
    }
}

/// `actions` with p replaced by `p` per row.
fn with_p(actions: &[f32], p: impl Fn(usize) -> f32) -> Vec<f32> {
    let mut a = actions.to_vec();
    for (i, row) in a.chunks_mut(ACTION_DIM).enumerate() {
        row[0] = p(i);
    }
    a
}

/// Counts of "the critic prefers the expert's p" in one comparison.
#[derive(Default, Clone, Copy)]
struct PreferenceCount {
    all: usize,
    where_wrong: usize,
}

impl PreferenceCount {
    fn add(&mut self, prefers: bool, actor_wrong: bool) {
        self.all += usize::from(prefers);
        self.where_wrong += usize::from(prefers && actor_wrong);
    }

    fn fractions(self, signed: usize, wrong: usize) -> Preference {
        Preference {
            all: self.all as f64 / signed.max(1) as f64,
            where_actor_wrong: (wrong > 0).then(|| self.where_wrong as f64 / wrong as f64),
        }
    }
}

/// Scores `policy`'s greedy actions on every transition of `dataset`
/// (unrotated), `batch` observations per forward; with a `critic`, also its
/// preference for the expert's gripper command ([`GripperCritic`]).
pub fn actor_fit(
    policy: &GreedyPolicy,
    critic: Option<&Critic>,
    dataset: &Dataset,
    batch: usize,
) -> Result<ActorFit, RunError> {
    let buffer = ReplayBuffer::from_dataset(dataset, true);
    if buffer.is_empty() || batch == 0 {
        return Err(RunError::Usage(format!(
            "the actor fit needs transitions and a batch ≥ 1 ({} transitions, batch {batch})",
            buffer.len()
        )));
    }
    let critic = critic.map(|c| c.valid());
    let device = critic
        .as_ref()
        .and_then(|c| c.devices().into_iter().next())
        .unwrap_or_default();
    let (mut sq, mut agree, mut signed) = ([0f64; ACTION_DIM], 0usize, 0usize);
    // Data, greedy and local-slope comparisons; transitions with the wrong p.
    let (mut prefs, mut wrong) = ([PreferenceCount::default(); 3], 0usize);
    let indices: Vec<usize> = (0..buffer.len()).collect();
    for chunk in indices.chunks(batch) {
        let b = buffer.gather(chunk).map_err(RunError::Batch)?;
        let greedy = policy.act_slices(&b.obs, b.len(), b.obs_size)?;
        let mut right = Vec::with_capacity(b.len());
        for (g, a) in greedy.chunks(ACTION_DIM).zip(b.actions.chunks(ACTION_DIM)) {
            for d in 0..ACTION_DIM {
                sq[d] += f64::from(g[d] - a[d]).powi(2);
            }
            let same_sign = (g[0] > 0.0) == (a[0] > 0.0);
            right.push(same_sign);
            if a[0] != 0.0 {
                signed += 1;
                agree += usize::from(same_sign);
            }
        }
        if let Some(critic) = &critic {
            let (n, h) = (b.len(), b.obs_size);
            let obs = Tensor::<4>::from_data(
                TensorData::new(b.obs.clone(), [n, OBS_CHANNELS, h, h]),
                &device,
            );
            let features = critic.encode(obs);
            let p = |i: usize| b.actions[i * ACTION_DIM];
            let q = |actions: Vec<f32>| mean_q_of_features(critic, &features, actions, &device);
            let data = q(b.actions.clone())?;
            let data_flipped = q(with_p(&b.actions, |i| -p(i)))?;
            let greedy_expert = q(with_p(&greedy, p))?;
            let greedy_flipped = q(with_p(&greedy, |i| -p(i)))?;
            let greedy_now = q(greedy.clone())?;
            let step = |i: usize| {
                let g = greedy[i * ACTION_DIM];
                (g + LOCAL_P_STEP * p(i).signum()).clamp(-1.0, 1.0)
            };
            let greedy_stepped = q(with_p(&greedy, step))?;
            for i in (0..b.len()).filter(|&i| p(i) != 0.0) {
                let is_wrong = !right[i];
                wrong += usize::from(is_wrong);
                prefs[0].add(data[i] > data_flipped[i], is_wrong);
                prefs[1].add(greedy_expert[i] > greedy_flipped[i], is_wrong);
                prefs[2].add(greedy_stepped[i] > greedy_now[i], is_wrong);
            }
        }
    }
    let n = buffer.len() as f64;
    Ok(ActorFit {
        transitions: buffer.len(),
        mse: sq.map(|v| v / n),
        p_sign_agreement: agree as f64 / signed.max(1) as f64,
        gripper_critic: critic.map(|_| GripperCritic {
            at_data_action: prefs[0].fractions(signed, wrong),
            at_greedy_action: prefs[1].fractions(signed, wrong),
            local_slope: prefs[2].fractions(signed, wrong),
            actor_wrong: wrong,
        }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use equirl_agents::config::AlgoKind;
    use equirl_agents::config::NetKind;
    use equirl_agents::nets::{NetShape, build_critic};
    use equirl_agents::rng::AgentRng;
    use equirl_agents::testutil::{bowl_expert_dataset, tiny_config};

    fn dataset() -> Dataset {
        bowl_expert_dataset(1, 3, "critic analysis tests")
    }

    fn critic(kind: NetKind, group_order: usize) -> Critic {
        let cfg = tiny_config(AlgoKind::Cql, &[&format!("nets.group_order={group_order}")]);
        let shape = NetShape::of_run(&cfg);
        build_critic(
            kind,
            shape,
            &mut AgentRng::seed_from_u64(7),
            &Device::flex(),
        )
        .unwrap()
    }

    /// An invariant critic's ΔQ vanishes at 90°, 180° and 270° (exact on the
    /// pixel grid) but not at 45°-odd angles in general; a CNN critic's does
    /// not vanish at 90°. Batched scores equal one-row forwards.
    #[test]
    fn an_invariant_critic_is_flat_at_quarter_turns_and_a_cnn_is_not() {
        let data = dataset();
        let settings = AnalysisSettings {
            angles: 16,
            max_transitions: None,
            rows_per_forward: 37,
        };
        let mut calls = 0;
        let equi = critic(NetKind::Equivariant, 8);
        let a = critic_rotation_analysis(&equi, &data, &settings, |_, _| calls += 1).unwrap();
        let n = data.total_steps();
        assert_eq!(a.transitions, n);
        assert_eq!(calls, (n * 16).div_ceil(37));
        assert_eq!(a.angles.len(), 16);
        assert!((a.angles[4] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!((a.mean[0], a.std[0]), (0.0, 0.0));
        let scale = a.q_std.max(1e-6);
        for j in [4, 8, 12] {
            assert!(
                a.mean[j].abs() < 1e-4 * scale.max(1.0) && a.std[j] < 1e-4 * scale.max(1.0),
                "invariant critic at {}°: {} ± {}",
                j * 360 / 16,
                a.mean[j],
                a.std[j]
            );
        }

        let cnn = critic(NetKind::Cnn, 8);
        let b = critic_rotation_analysis(&cnn, &data, &settings, |_, _| {}).unwrap();
        let quarter = b.std[4].max(b.std[8]).max(b.std[12]);
        assert!(
            quarter > 1e-3 * b.q_std.max(1e-3) && quarter > 100.0 * a.std[4].max(1e-9),
            "CNN critic looks invariant: std at 90° {} (Q std {})",
            b.std[4],
            b.q_std
        );

        // The batched rows are the one-at-a-time forwards.
        let buffer = ReplayBuffer::from_dataset(&data, true);
        let device = Device::flex();
        let valid = cnn.valid();
        for (t, j) in [(0, 4), (n - 1, 7), (n / 2, 13)] {
            let q = score(&valid, &buffer, &[(t, j)], &b.angles, &device).unwrap()[0];
            let q0 = score(&valid, &buffer, &[(t, 0)], &b.angles, &device).unwrap()[0];
            let all = score(
                &valid,
                &buffer,
                &(0..n).flat_map(|i| [(i, 0), (i, j)]).collect::<Vec<_>>(),
                &b.angles,
                &device,
            )
            .unwrap();
            assert!((all[2 * t + 1] - q).abs() < 1e-5 && (all[2 * t] - q0).abs() < 1e-5);
        }
        // Means over transitions agree with a direct computation at one angle.
        let j = 5;
        let direct: Vec<f64> = (0..n)
            .map(|t| {
                let rows = [(t, j), (t, 0)];
                let q = score(&valid, &buffer, &rows, &b.angles, &device).unwrap();
                q[0] - q[1]
            })
            .collect();
        let (m, s) = mean_std(&direct);
        assert!((m - b.mean[j]).abs() < 1e-5 && (s - b.std[j]).abs() < 1e-5);

        // Subsampling keeps evenly spaced transitions.
        assert_eq!(chosen(10, Some(4)), [0, 2, 5, 7]);
        assert_eq!(chosen(3, Some(4)), [0, 1, 2]);
        let e = critic_rotation_analysis(
            &cnn,
            &data,
            &AnalysisSettings {
                angles: 0,
                ..settings
            },
            |_, _| {},
        )
        .unwrap_err();
        assert!(e.to_string().contains("at least one angle"), "{e}");
    }

    #[test]
    fn population_statistics() {
        assert_eq!(mean_std(&[1.0, 3.0]), (2.0, 1.0));
        let (m, s) = mean_std(&[0.5]);
        assert_eq!((m, s), (0.5, 0.0));
    }

    /// The critic's preference counts equal per-row forwards of the critic on
    /// the data and greedy actions with p set to ±the expert's p.
    #[test]
    fn the_gripper_preference_counts_single_row_critic_comparisons() {
        use equirl_agents::algos::Agent;
        let dataset = bowl_expert_dataset(2, 0, "gripper preference test");
        let cfg = tiny_config(AlgoKind::Cql, &[]);
        let agent = Agent::new(&cfg, &Device::flex()).unwrap();
        let policy = agent.policy();
        let critic = agent.critic().unwrap();
        let fit = actor_fit(&policy, Some(critic), &dataset, 5).unwrap();
        let g = fit.gripper_critic.clone().unwrap();
        assert_eq!(
            actor_fit(&policy, None, &dataset, 5)
                .unwrap()
                .gripper_critic,
            None
        );

        let buffer = ReplayBuffer::from_dataset(&dataset, true);
        let valid = critic.valid();
        let device = Device::flex();
        let q_of = |obs: &[f32], a: &[f32], h: usize| -> f64 {
            let o = Tensor::<4>::from_data(
                TensorData::new(obs.to_vec(), [1, OBS_CHANNELS, h, h]),
                &device,
            );
            let a = Tensor::<2>::from_data(TensorData::new(a.to_vec(), [1, ACTION_DIM]), &device);
            let (q1, q2) = valid.forward(o, a);
            let q: Vec<f32> = (q1 + q2).into_data().try_to_vec().unwrap();
            f64::from(q[0]) / 2.0
        };
        let (mut data, mut greedy, mut local, mut wrong, mut signed) = (0, 0, 0, 0, 0);
        for i in 0..buffer.len() {
            let b = buffer.gather(&[i]).unwrap();
            let h = b.obs_size;
            let act = policy.act_slices(&b.obs, 1, h).unwrap();
            let p = b.actions[0];
            if p == 0.0 {
                continue;
            }
            signed += 1;
            let set = |a: &[f32], v: f32| {
                let mut a = a.to_vec();
                a[0] = v;
                a
            };
            data +=
                usize::from(q_of(&b.obs, &b.actions, h) > q_of(&b.obs, &set(&b.actions, -p), h));
            greedy += usize::from(q_of(&b.obs, &set(&act, p), h) > q_of(&b.obs, &set(&act, -p), h));
            let stepped = (act[0] + LOCAL_P_STEP * p.signum()).clamp(-1.0, 1.0);
            local += usize::from(q_of(&b.obs, &set(&act, stepped), h) > q_of(&b.obs, &act, h));
            wrong += usize::from((act[0] > 0.0) != (p > 0.0));
        }
        assert!(signed > 0);
        assert_eq!(g.actor_wrong, wrong);
        let close = |f: Preference, k: usize| (f.all - k as f64 / signed as f64).abs() < 1e-9;
        assert!(close(g.at_data_action, data), "{g:?}");
        assert!(close(g.at_greedy_action, greedy), "{g:?}");
        assert!(close(g.local_slope, local), "{g:?}");
        assert_eq!(g.local_slope.where_actor_wrong.is_some(), wrong > 0);
        assert!((fit.p_sign_agreement - (signed - wrong) as f64 / signed as f64).abs() < 1e-9);
    }

    /// The per-component fit averages to the BC loss of the same actor on a
    /// batch of every transition (an independent tensor computation), and a
    /// BC-trained actor fits better than its initial self.
    #[test]
    fn actor_fit_matches_the_bc_loss_and_improves_with_training() {
        use equirl_agents::algos::Agent;
        use equirl_agents::batch::TensorBatch;
        let dataset = bowl_expert_dataset(2, 0, "actor fit test");
        let cfg = tiny_config(
            AlgoKind::Bc,
            &["nets.actor=\"equivariant\"", "train.lr=1e-3"],
        );
        let mut agent = Agent::new(&cfg, &Device::flex()).unwrap();
        let fit = actor_fit(&agent.policy(), None, &dataset, 7).unwrap();
        let buffer = ReplayBuffer::from_dataset(&dataset, true);
        assert_eq!(fit.transitions, buffer.len());
        assert!((0.0..=1.0).contains(&fit.p_sign_agreement));
        let all: Vec<usize> = (0..buffer.len()).collect();
        let device = Device::flex().autodiff();
        let batch = TensorBatch::from_data(&buffer.gather(&all).unwrap(), &device).unwrap();
        assert!(
            matches!(agent, Agent::Bc(_)),
            "a BC config builds a BC agent"
        );
        let m = agent.update(&batch).unwrap();
        let bc_mse = equirl_agents::testutil::metric(&m, "bc/mse");
        assert!(
            (fit.mean_mse() - bc_mse).abs() < 1e-5,
            "{fit:?} vs {bc_mse}"
        );
        for _ in 0..150 {
            agent.update(&batch).unwrap();
        }
        let trained = actor_fit(&agent.policy(), None, &dataset, 64).unwrap();
        assert!(
            trained.mean_mse() < 0.5 * fit.mean_mse(),
            "{fit:?} → {trained:?}"
        );
        assert!(trained.p_sign_agreement > 0.9, "{trained:?}");
    }
}
