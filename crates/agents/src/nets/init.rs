//! Layer construction with weights drawn from the agent's own generator.
//!
//! burn's initialisers draw from the process-global device RNG, which parallel
//! tests and other models share; drawing from [`AgentRng`] instead makes a
//! network a pure function of the run's seed. The distributions are the
//! authors' `weights_init` (SPEC §3): convolution weights Xavier-normal,
//! N(0, 2 / (fan_in + fan_out)), with PyTorch's default bias
//! U(±1/√fan_in); linear weights Xavier-uniform, U(±√(6 / (fan_in + fan_out))),
//! with zero bias. PyTorch's default U(±1/√fan_in) weights have 1.4–1.7× less
//! gain per layer, which over the CNN's 5–7 layers starts the baselines with
//! vanishing outputs and gradients.

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::{Device, Tensor};

use crate::rng::AgentRng;

/// The bound √(6 / (fan_in + fan_out)) of Xavier-uniform weights.
pub(crate) fn xavier_uniform_bound(fan_in: usize, fan_out: usize) -> f32 {
    (6.0 / (fan_in + fan_out) as f32).sqrt()
}

/// The standard deviation √(2 / (fan_in + fan_out)) of Xavier-normal weights.
pub(crate) fn xavier_normal_std(fan_in: usize, fan_out: usize) -> f32 {
    (2.0 / (fan_in + fan_out) as f32).sqrt()
}

/// A `d_in → d_out` linear layer: Xavier-uniform weights, zero bias.
pub(crate) fn linear(d_in: usize, d_out: usize, rng: &mut AgentRng, device: &Device) -> Linear {
    let bound = xavier_uniform_bound(d_in, d_out);
    let mut layer = LinearConfig::new(d_in, d_out).init(device);
    layer.weight = Param::from_tensor(rng.uniform([d_in, d_out], -bound, bound, device));
    layer.bias = Some(Param::from_tensor(Tensor::zeros([d_out], device)));
    layer
}

/// A 3 × 3 convolution `c_in → c_out` with symmetric `padding`:
/// Xavier-normal weights, bias U(±1/√fan_in).
pub(crate) fn conv3x3(
    c_in: usize,
    c_out: usize,
    padding: usize,
    rng: &mut AgentRng,
    device: &Device,
) -> Conv2d {
    let (fan_in, fan_out) = (c_in * 9, c_out * 9);
    let std = xavier_normal_std(fan_in, fan_out);
    let bound = 1.0 / (fan_in as f32).sqrt();
    let mut layer = Conv2dConfig::new([c_in, c_out], [3, 3])
        .with_padding(PaddingConfig2d::Explicit(
            padding, padding, padding, padding,
        ))
        .init(device);
    layer.weight = Param::from_tensor(rng.normal([c_out, c_in, 3, 3], device).mul_scalar(std));
    layer.bias = Some(Param::from_tensor(rng.uniform(
        [c_out],
        -bound,
        bound,
        device,
    )));
    layer
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moments(t: Tensor<1>) -> (f64, f64, f64) {
        let v: Vec<f64> = t
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
            .into_iter()
            .map(f64::from)
            .collect();
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let max_abs = v.iter().fold(0f64, |m, x| m.max(x.abs()));
        (mean, var, max_abs)
    }

    /// Each layer of the paper-width CNN ladder (16-32-64-128-256-256-128 and
    /// the MLP heads) has the mean and variance Xavier's formulas give:
    /// Var = 2 / (fan_in + fan_out) for both forms (uniform: bound² / 3).
    /// Tolerances are 5 standard errors of the sample variance (≥ 4,608 weights).
    #[test]
    fn cnn_layers_follow_xavier_statistics() {
        let device = Device::flex();
        let mut rng = AgentRng::seed_from_u64(7);
        let ladder = [2, 16, 32, 64, 128, 256, 256, 128];
        for w in ladder.windows(2) {
            let (c_in, c_out) = (w[0], w[1]);
            let conv = conv3x3(c_in, c_out, 1, &mut rng, &device);
            let n = (c_in * c_out * 9) as f64;
            let expected = 2.0 / (9 * (c_in + c_out)) as f64;
            let (mean, var, _) = moments(conv.weight.val().reshape([-1]));
            let se = expected * (2.0 / n).sqrt();
            assert!(
                mean.abs() < 5.0 * (expected / n).sqrt(),
                "conv {c_in}→{c_out} mean {mean}"
            );
            assert!(
                (var - expected).abs() < 5.0 * se,
                "conv {c_in}→{c_out} var {var} vs {expected}"
            );
            let (_, _, bias_max) = moments(conv.bias.unwrap().val());
            assert!(
                bias_max <= 1.0 / ((c_in * 9) as f64).sqrt(),
                "conv bias {bias_max}"
            );
        }
        for (d_in, d_out) in [(128 + 5, 128), (128, 128), (128, 10)] {
            let layer = linear(d_in, d_out, &mut rng, &device);
            let n = (d_in * d_out) as f64;
            let expected = 2.0 / (d_in + d_out) as f64;
            let (mean, var, max_abs) = moments(layer.weight.val().reshape([-1]));
            // Uniform: Var of the sample variance is (4/5 − ...) ≈ 0.8 Var² / n.
            let se = expected * (0.8 / n).sqrt();
            assert!(
                mean.abs() < 5.0 * (expected / n).sqrt(),
                "linear mean {mean}"
            );
            assert!(
                (var - expected).abs() < 5.0 * se,
                "linear {d_in}→{d_out} var {var} vs {expected}"
            );
            assert!(max_abs <= f64::from(xavier_uniform_bound(d_in, d_out)));
            let (_, _, bias_max) = moments(layer.bias.unwrap().val());
            assert_eq!(bias_max, 0.0, "linear bias is zero");
        }
    }
}
