//! The tanh-squashed diagonal Gaussian policy distribution.
//!
//! The actor predicts a Gaussian over pre-tanh actions u; the action is
//! a = tanh(u) ∈ (−1, 1)^5. Log-densities include the change of variables,
//! log π(a) = log N(u; μ, σ) − Σ log(1 − tanh² u), with the correction written
//! in the overflow-free form log(1 − tanh² u) = 2 (log 2 − u + log σ(2u)) (σ the
//! logistic function), which stays finite where 1 − tanh² u rounds to 0.

use burn::tensor::Tensor;
use burn::tensor::activation::log_sigmoid;

use crate::nets::ActorOutput;

/// Lower clamp of the log-std (SPEC §3).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of the log-std (SPEC §3).
pub const LOG_STD_MAX: f32 = 2.0;
/// Dataset actions are clamped to ±this before atanh, so |a| = 1 has a finite log-prob.
pub const ACTION_CLAMP: f32 = 1.0 - 1e-6;

const HALF_LOG_2PI: f32 = 0.918_938_5;
const LN_2: f32 = std::f32::consts::LN_2;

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

    /// Log-density of given actions in [−1, 1] (e.g. dataset actions), through
    /// u = atanh of the action clamped to ±[`ACTION_CLAMP`].
    ///
    /// # Shapes
    /// - actions: `[B, 5]`
    /// - output: `[B]`
    pub fn log_prob(&self, actions: Tensor<2>) -> Tensor<1> {
        let u = actions.clamp(-ACTION_CLAMP, ACTION_CLAMP).atanh();
        let noise = (u.clone() - self.mean.clone()) / self.log_std.clone().exp();
        self.log_prob_of(noise, u)
    }

    /// Σ_i [log N(ε_i) − log σ_i − log(1 − tanh² u_i)].
    fn log_prob_of(&self, noise: Tensor<2>, u: Tensor<2>) -> Tensor<1> {
        let gaussian = noise.powi_scalar(2).mul_scalar(-0.5) - self.log_std.clone() - HALF_LOG_2PI;
        let correction = (u.clone().neg() + log_sigmoid(u.mul_scalar(2.0)) + LN_2).mul_scalar(2.0);
        (gaussian - correction).sum_dim(1).squeeze_dim::<1>(1)
    }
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
        let device = Device::default();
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

    #[test]
    fn log_prob_of_dataset_actions_matches_the_closed_form() {
        let device = Device::default();
        let actions = [[0.2, -0.9, 0.5, 0.0, 0.99], [-0.3, 0.6, -0.1, 0.8, -0.5]];
        let lp = vec1(dist(&device).log_prob(t2(&actions, &device)));
        for b in 0..2 {
            let u = actions[b].map(|x| (x as f64).atanh());
            let expected = tanh_gaussian_log_prob(&widen(&MEANS[b]), &widen(&LOG_STDS[b]), &u);
            assert_close(f64::from(lp[b]), expected, 1e-3, "log-prob");
        }
    }

    #[test]
    fn boundary_actions_and_large_pre_tanh_values_stay_finite() {
        let device = Device::default();
        let actions = [[1.0, -1.0, 1.0, -1.0, 1.0], [0.0; 5]];
        let lp = vec1(dist(&device).log_prob(t2(&actions, &device)));
        assert!(lp.iter().all(|x| x.is_finite()), "{lp:?}");
        // u = 40 would make 1 − tanh² u underflow to 0 in a naive formula.
        let d = TanhGaussian::new(ActorOutput {
            mean: t2(&[[40.0; 5]], &device),
            log_std: t2(&[[-1.0; 5]], &device),
        });
        let (a, lp) = d.rsample(t2(&[[0.0; 5]], &device));
        assert!(vec1(lp)[0].is_finite());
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
        let device = Device::default();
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
