//! Layer construction with weights drawn from the agent's own generator.
//!
//! burn's initialisers draw from the process-global device RNG, which parallel
//! tests and other models share; drawing from [`AgentRng`] instead makes a
//! network a pure function of the run's seed. The distribution is PyTorch's
//! default for `Linear`/`Conv2d` (what the reference implementation used):
//! weights and biases ~ U(−1/√fan_in, 1/√fan_in).

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::Device;

use crate::rng::AgentRng;

/// A `d_in → d_out` linear layer with bias.
pub(crate) fn linear(d_in: usize, d_out: usize, rng: &mut AgentRng, device: &Device) -> Linear {
    let bound = 1.0 / (d_in as f32).sqrt();
    let mut layer = LinearConfig::new(d_in, d_out).init(device);
    layer.weight = Param::from_tensor(rng.uniform([d_in, d_out], -bound, bound, device));
    layer.bias = Some(Param::from_tensor(rng.uniform(
        [d_out],
        -bound,
        bound,
        device,
    )));
    layer
}

/// A 3 × 3 convolution `c_in → c_out` with symmetric `padding` and bias.
pub(crate) fn conv3x3(
    c_in: usize,
    c_out: usize,
    padding: usize,
    rng: &mut AgentRng,
    device: &Device,
) -> Conv2d {
    let fan_in = c_in * 9;
    let bound = 1.0 / (fan_in as f32).sqrt();
    let mut layer = Conv2dConfig::new([c_in, c_out], [3, 3])
        .with_padding(PaddingConfig2d::Explicit(
            padding, padding, padding, padding,
        ))
        .init(device);
    layer.weight = Param::from_tensor(rng.uniform([c_out, c_in, 3, 3], -bound, bound, device));
    layer.bias = Some(Param::from_tensor(rng.uniform(
        [c_out],
        -bound,
        bound,
        device,
    )));
    layer
}
