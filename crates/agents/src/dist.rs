//! The tanh-squashed diagonal Gaussian policy distribution.
//!
//! The actor predicts a Gaussian over pre-tanh actions u; the action is
//! a = tanh(u) ∈ (−1, 1)^5. Two log-densities serve two uses:
//!
//! - Of the policy's own samples (SAC, CQL): the change of variables
//!   log π(a) = log N(u; μ, σ) − Σ log(1 − tanh² u + ε), ε = 1e-6, as the
//!   authors' SAC (and most SAC code) writes it. The ε caps each dimension's
//!   log-det near −log ε ≈ 13.8 and its gradient vanishes once a component
//!   saturates; the exact log-det grows without bound with |u|, so a policy
//!   imitating the expert's saturated gripper (p = ±1) could raise log π, and
//!   with it the auto-tuned α, forever.
//! - Of dataset actions (IQL, BC's `nll`): the Gaussian likelihood around the
//!   squashed mean, Σ log N(a_i; tanh μ_i, σ_i) (Kostrikov's IQL, CORL).
//!   The expert's actions are often exactly ±1; atanh of them (clamped to
//!   ±(1 − 1e-6)) gives pre-tanh targets of ±7.25, hundreds of nats each at
//!   σ = e⁻¹, which stalled IQL's actor for thousands of updates (SPEC §4).

use burn::tensor::Tensor;

use crate::nets::ActorOutput;

/// Lower clamp of the log-std (SPEC §3).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of the log-std (SPEC §3).
pub const LOG_STD_MAX: f32 = 2.0;
/// ε in log(1 − tanh² u + ε), the capped tanh log-det of sampled actions.
pub const TANH_LOG_DET_EPS: f32 = 1e-6;

const HALF_LOG_2PI: f32 = 0.918_938_5;

/// A batch of tanh-Gaussians, one per state.
#[derive(Debug, Clone)]
pub struct TanhGaussian {
    mean: Tensor<2>,
    log_std: Tensor<2>,
}

impl TanhGaussian {
    /// The distribution of an actor's output, with the log-std clamped to
    /// [`LOG_STD_MIN`], [`LOG_STD_MAX`].
    pub fn new(output: ActorOutput) -> Self {
        Self {
            mean: output.mean,
            log_std: output.log_std.clamp(LOG_STD_MIN, LOG_STD_MAX),
        }
    }

    /// Pre-tanh means `[B, 5]`.
    pub fn mean(&self) -> &Tensor<2> {
        &self.mean
    }

    /// Clamped log-stds `[B, 5]`.
    pub fn log_std(&self) -> &Tensor<2> {
        &self.log_std
    }

    /// The same distributions without autodiff (for samples that must not be
    /// differentiated, drawn without recording anything).
    pub fn inner(&self) -> Self {
        Self {
            mean: self.mean.clone().inner(),
            log_std: self.log_std.clone().inner(),
        }
    }

    /// The greedy action tanh(μ), `[B, 5]`.
    pub fn greedy(&self) -> Tensor<2> {
        self.mean.clone().tanh()
    }

    /// The same distributions, each repeated `k` times: row `b·k + j` is state `b`'s.
    pub fn repeat(&self, k: usize) -> Self {
        if k == 1 {
            return self.clone();
        }
        let rep = |t: &Tensor<2>| {
            let [b, d] = t.dims();
            t.clone()
                .unsqueeze_dim::<3>(1)
                .repeat_dim(1, k)
                .reshape([b * k, d])
        };
        Self {
            mean: rep(&self.mean),
            log_std: rep(&self.log_std),
        }
    }

    /// Reparameterised sample a = tanh(μ + σ ε) for standard-normal `noise` ε
    /// of the same shape, with its log-density (gradients flow to μ and σ).
    ///
    /// # Shapes
    /// - noise: `[B, 5]`
    /// - output: actions `[B, 5]`, log-probs `[B]`
    pub fn rsample(&self, noise: Tensor<2>) -> (Tensor<2>, Tensor<1>) {
        let u = self.mean.clone() + self.log_std.clone().exp() * noise.clone();
        let log_prob = self.log_prob_of(noise, u.clone());
        (u.tanh(), log_prob)
    }

    /// Log-likelihood of given actions in [−1, 1] (dataset actions) under the
    /// Gaussian around the squashed mean, Σ_i log N(a_i; tanh μ_i, σ_i): finite
    /// and bounded above by −Σ log σ_i − 5/2 log 2π for any action, ±1 included.
    ///
    /// # Shapes
    /// - actions: `[B, 5]`
    /// - output: `[B]`
    pub fn action_log_likelihood(&self, actions: Tensor<2>) -> Tensor<1> {
        let z = (actions - self.mean.clone().tanh()) / self.log_std.clone().exp();
        gaussian_log_density(z, self.log_std.clone())
            .sum_dim(1)
            .squeeze_dim::<1>(1)
    }

    /// Σ_i [log N(ε_i) − log σ_i − log(1 − tanh² u_i + ε)].
    fn log_prob_of(&self, noise: Tensor<2>, u: Tensor<2>) -> Tensor<1> {
        let gaussian = gaussian_log_density(noise, self.log_std.clone())
            .sum_dim(1)
            .squeeze_dim::<1>(1);
        gaussian + tanh_log_det(u.tanh())
    }
}

/// The change-of-variables part of a sampled action's log-density,
/// −Σ_i log(1 − a_i² + ε) for a = tanh u: how much of log π the squashing
/// adds (at most −5 log ε ≈ 69 nats), reported to see where log π comes from.
///
/// # Shapes
/// - actions: `[B, 5]`
/// - output: `[B]`
pub fn tanh_log_det(actions: Tensor<2>) -> Tensor<1> {
    actions
        .powi_scalar(2)
        .neg()
        .add_scalar(1.0 + TANH_LOG_DET_EPS)
        .log()
        .sum_dim(1)
        .squeeze_dim::<1>(1)
        .neg()
}

/// Per-component log N(x; m, σ) of the standardised z = (x − m)/σ.
fn gaussian_log_density(z: Tensor<2>, log_std: Tensor<2>) -> Tensor<2> {
    z.powi_scalar(2).mul_scalar(-0.5) - log_std - HALF_LOG_2PI
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{assert_close, tanh_gaussian_log_prob};
    use burn::tensor::{Device, TensorData};

    fn t2(rows: &[[f32; 5]], device: &Device) -> Tensor<2> {
        let flat: Vec<f32> = rows.iter().flatten().copied().collect();
        Tensor::from_data(TensorData::new(flat, [rows.len(), 5]), device)
    }

    fn vec1(t: Tensor<1>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    fn widen(x: &[f32; 5]) -> [f64; 5] {
        x.map(f64::from)
    }

    const MEANS: [[f32; 5]; 2] = [[0.1, -0.4, 0.8, 0.0, 1.5], [-1.0, 0.3, 0.2, -0.7, 0.05]];
    const LOG_STDS: [[f32; 5]; 2] = [[-1.0, -0.5, 0.0, 0.3, -2.0], [0.5, -1.5, 3.0, -25.0, -0.2]];

    fn dist(device: &Device) -> TanhGaussian {
        TanhGaussian::new(ActorOutput {
            mean: t2(&MEANS, device),
            log_std: t2(&LOG_STDS, device),
        })
    }

    #[test]
    fn rsample_matches_the_closed_form() {
        let device = Device::flex();
        let noise = [[0.5, -1.2, 0.3, 2.0, -0.1], [1.1, 0.0, -0.6, 0.4, 0.9]];
        let (a, lp) = dist(&device).rsample(t2(&noise, &device));
        let a = a.into_data().try_to_vec::<f32>().unwrap();
        let lp = vec1(lp);
        for b in 0..2 {
            let mut u = [0f64; 5];
            for i in 0..5 {
                let ls = (LOG_STDS[b][i] as f64).clamp(-20.0, 2.0);
                u[i] = MEANS[b][i] as f64 + ls.exp() * noise[b][i] as f64;
                assert!((a[b * 5 + i] as f64 - u[i].tanh()).abs() < 1e-6);
            }
            let expected = tanh_gaussian_log_prob(&widen(&MEANS[b]), &widen(&LOG_STDS[b]), &u);
            assert_close(f64::from(lp[b]), expected, 1e-3, "log-prob");
        }
    }

    /// Values computed by hand (f64, outside this code): row 0 with the
    /// MEANS/LOG_STDS row 0, row 1 a standard case with μ = 0, log σ = −1 and
    /// four components at ±1 (z = e each): 4 (−e²/2 + 1 − ½ log 2π) + (1 − ½ log 2π).
    #[test]
    fn dataset_action_likelihood_matches_hand_computed_values() {
        let device = Device::flex();
        let d = TanhGaussian::new(ActorOutput {
            mean: t2(&[MEANS[0], [0.0; 5]], &device),
            log_std: t2(&[LOG_STDS[0], [-1.0; 5]], &device),
        });
        let actions = [[1.0, -1.0, 0.5, 0.0, 1.0], [1.0, 1.0, -1.0, -1.0, 0.0]];
        let ll = vec1(d.action_log_likelihood(t2(&actions, &device)));
        assert_close(f64::from(ll[0]), -5.171_068_283_124_506, 1e-5, "row 0");
        assert_close(f64::from(ll[1]), -14.372_804_863_884_662, 1e-5, "row 1");
    }

    /// Actions at exactly ±1 (what the expert's gripper always is) cost a
    /// bounded number of nats: never above the Gaussian's peak density, and
    /// no more than (2/σ)²/2 per component below it, however far tanh μ is.
    #[test]
    fn dataset_action_likelihood_is_finite_and_bounded_at_the_boundary() {
        let device = Device::flex();
        let means = [[40.0, -40.0, 0.0, 3.0, -0.2], [-40.0, 40.0, 1.0, -3.0, 0.0]];
        let d = TanhGaussian::new(ActorOutput {
            mean: t2(&means, &device),
            log_std: t2(&[[-1.0; 5]; 2], &device),
        });
        let actions = [[1.0, -1.0, 1.0, -1.0, 1.0]; 2];
        let ll = vec1(d.action_log_likelihood(t2(&actions, &device)));
        let peak = 5.0 * (1.0 - 0.5 * (2.0 * std::f64::consts::PI).ln());
        let worst = peak - 5.0 * 0.5 * (2.0 * std::f64::consts::E).powi(2);
        for (b, &x) in ll.iter().enumerate() {
            let x = f64::from(x);
            assert!(
                x.is_finite() && x <= peak + 1e-5 && x >= worst - 1e-4,
                "row {b}: {x}"
            );
        }
        // Row 0 fits every saturated component: only the middle ones cost anything.
        assert!(f64::from(ll[0]) > f64::from(ll[1]), "{ll:?}");
    }

    #[test]
    fn large_pre_tanh_samples_have_a_capped_log_det() {
        let device = Device::flex();
        // u = 40: 1 − tanh² u is 0 in f32; the ε caps each component's log-det at −log ε.
        let d = TanhGaussian::new(ActorOutput {
            mean: t2(&[[40.0; 5]], &device),
            log_std: t2(&[[-1.0; 5]], &device),
        });
        let (a, lp) = d.rsample(t2(&[[0.0; 5]], &device));
        let lp = f64::from(vec1(lp)[0]);
        let gaussian = 5.0 * (1.0 - 0.5 * (2.0 * std::f64::consts::PI).ln());
        // In f32, 1 − 1 + ε rounds to the ulp-grid value of 1 + ε minus 1.
        let eps_f32 = f64::from((1.0 + TANH_LOG_DET_EPS) - 1.0);
        let cap = -5.0 * eps_f32.ln();
        assert_close(lp, gaussian + cap, 1e-4, "capped log-prob");
        assert!(
            a.into_data()
                .try_to_vec::<f32>()
                .unwrap()
                .iter()
                .all(|&x| x == 1.0)
        );
    }

    #[test]
    fn greedy_is_tanh_of_the_mean_and_repeat_interleaves_rows() {
        let device = Device::flex();
        let d = dist(&device);
        let g = d.greedy().into_data().try_to_vec::<f32>().unwrap();
        assert!((g[4] - 1.5f32.tanh()).abs() < 1e-6);
        let r = d.repeat(3);
        let m = r.mean().clone().into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(r.mean().dims(), [6, 5]);
        assert_eq!(&m[0..5], &MEANS[0]);
        assert_eq!(&m[10..15], &MEANS[0]);
        assert_eq!(&m[15..20], &MEANS[1]);
        let ls = r.log_std().clone().into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(ls[15 + 2], LOG_STD_MAX);
        assert_eq!(ls[15 + 3], LOG_STD_MIN);
    }
}
