//! The paper's reference equivariant networks (SPEC §3) and the measurements
//! `equirl bench nn` prints: build time, forward and forward + backward time
//! and throughput of the encoder, and each 3 × 3 layer's convolution under
//! both CPU kernels.
//!
//! Encoder (C8, n_hidden = n, input 2 × 128 × 128): R2Conv 3×3 pad 1 from
//! 2 trivial to n/8 regular fields, ReLU, max-pool 2; then n/4, n/2, n (each
//! 3×3 pad 1, ReLU, pool 2); 2n (3×3 pad 1, ReLU); n (3×3 pad 0, ReLU,
//! pool 2); n (3×3 pad 0, ReLU): a 1 × 1 map of n regular fields at 128 px.
//! Actor: the encoder then a 1×1 R2Conv to one ρ1 field (dx, dy) and trivial
//! fields (the SAC/CQL actor has 8: means of p, dz, dθ and 5 log-stds).

use std::time::Instant;

use burn::tensor::{Device, Distribution, Tensor};

use crate::conv::R2ConvConfig;
use crate::error::{NnError, Result};
use crate::field::{FieldType, GeometricTensor};
use crate::gspace::GSpace;
use crate::kernels::cpu::{self, ConvGeometry};
use crate::kernels::winograd;
use crate::pointwise::{PointwiseMaxPool, ReLU};
use crate::sequential::{EquivariantLayer, SequentialModule};

/// Input sides the reference encoder accepts: 128 px as in the paper, or
/// 128/2^j px, for which the first j max-pools are left out so the output
/// is still a 1 × 1 map.
pub const ENCODER_SIZES: [usize; 5] = [128, 64, 32, 16, 8];

/// Hyper-parameters of the reference networks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReferenceArch {
    /// Symmetry group (default: C8).
    pub gspace: GSpace,
    /// Regular fields of the encoder output; a positive multiple of 8 (default: 64).
    pub n_hidden: usize,
    /// Trivial input channels (default: 2, depth and holding flag).
    pub in_channels: usize,
    /// Input side, one of [`ENCODER_SIZES`] (default: 128).
    pub input_size: usize,
    /// Initialisation seed (layer i uses a seed derived from it); `None`
    /// draws from the device's generator (default: None).
    pub seed: Option<u64>,
}

impl ReferenceArch {
    /// The paper's configuration: C8, n_hidden 64, 2 × 128 × 128 inputs.
    pub fn paper() -> Self {
        Self {
            gspace: GSpace::rot2d_on_r2(8).expect("C8 exists"),
            n_hidden: 64,
            in_channels: 2,
            input_size: 128,
            seed: None,
        }
    }

    fn layer_seed(&self, layer: u64) -> Option<u64> {
        self.seed
            .map(|s| s ^ (layer + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
    }

    /// The encoder: trivial inputs → 1 × 1 map of `n_hidden` regular fields.
    pub fn encoder(&self, device: &Device) -> Result<SequentialModule> {
        let n = self.n_hidden;
        if n == 0 || !n.is_multiple_of(8) {
            return Err(NnError::InvalidArgument {
                context: "ReferenceArch::encoder".into(),
                name: "n_hidden".into(),
                value: n.to_string(),
                expected:
                    "a positive multiple of 8 (the first layer has n_hidden/8 regular fields)"
                        .into(),
            });
        }
        let Some(skipped_pools) = ENCODER_SIZES.iter().position(|&s| s == self.input_size) else {
            return Err(NnError::InvalidArgument {
                context: "ReferenceArch::encoder".into(),
                name: "input_size".into(),
                value: self.input_size.to_string(),
                expected: format!("one of {ENCODER_SIZES:?} so that the output is a 1x1 map"),
            });
        };
        // (output regular fields, padding, pool after)
        let plan = [
            (n / 8, 1, true),
            (n / 4, 1, true),
            (n / 2, 1, true),
            (n, 1, true),
            (2 * n, 1, false),
            (n, 0, true),
            (n, 0, false),
        ];
        let gs = self.gspace;
        let mut layers: Vec<EquivariantLayer> = Vec::new();
        let mut ty = FieldType::trivial(gs, self.in_channels);
        for (i, (fields, padding, pool)) in plan.into_iter().enumerate() {
            let out = FieldType::regular(gs, fields);
            let conv = R2ConvConfig::new(ty, out.clone(), 3)
                .with_padding(padding)
                .with_seed(self.layer_seed(i as u64))
                .init(device)?;
            layers.push(conv.into());
            layers.push(ReLU::new(out.clone())?.into());
            if pool && i >= skipped_pools {
                layers.push(PointwiseMaxPool::new(out.clone(), 2)?.into());
            }
            ty = out;
        }
        SequentialModule::new(layers)
    }

    /// The SAC/CQL actor: the encoder, then a 1×1 R2Conv to one standard
    /// (ρ1) field and `trivial_outputs` trivial fields (8 in the paper).
    pub fn actor(&self, trivial_outputs: usize, device: &Device) -> Result<SequentialModule> {
        let gs = self.gspace;
        let mut net = self.encoder(device)?;
        let head_type = FieldType::new(gs, vec![gs.standard_repr()?])?
            .concat(&FieldType::trivial(gs, trivial_outputs))?;
        let head = R2ConvConfig::new(net.out_type().clone(), head_type, 1)
            .with_seed(self.layer_seed(7))
            .init(device)?;
        net.layers.push(head.into());
        SequentialModule::new(net.layers)
    }
}

/// Measured cost of one network configuration.
#[derive(Clone, Debug)]
pub struct EncoderTiming {
    /// What was measured.
    pub label: String,
    /// Learnable parameters.
    pub params: usize,
    /// Input side.
    pub size: usize,
    /// Batch size.
    pub batch: usize,
    /// Seconds to build the network (basis sampling and initialisation).
    pub build_secs: f64,
    /// Forward FLOPs of the convolutions for one batch.
    pub forward_flop: f64,
    /// Mean seconds of one training forward + backward pass (filters
    /// expanded every pass, gradients of all coefficients).
    pub train_step_secs: f64,
    /// Mean seconds of one inference forward pass with cached filters.
    pub inference_secs: f64,
    /// Mean seconds of one forward pass of the exported plain network.
    pub exported_secs: f64,
}

impl EncoderTiming {
    /// Training throughput, counting backward as twice the forward FLOPs.
    pub fn train_gflops(&self) -> f64 {
        3.0 * self.forward_flop / self.train_step_secs / 1e9
    }

    /// Inference throughput.
    pub fn inference_gflops(&self) -> f64 {
        self.forward_flop / self.inference_secs / 1e9
    }
}

/// Times the reference encoder of `gspace` with `n_hidden` on `batch`
/// random 2-channel images of side `size` (one of [`ENCODER_SIZES`]): `iters` measured repetitions
/// after one warm-up, on `device` (autodiff is added for the training pass).
pub fn time_encoder(
    gspace: GSpace,
    n_hidden: usize,
    size: usize,
    batch: usize,
    iters: usize,
    device: &Device,
) -> Result<EncoderTiming> {
    let iters = iters.max(1);
    let train_device = device.clone().autodiff();
    let arch = ReferenceArch {
        gspace,
        n_hidden,
        in_channels: 2,
        input_size: size,
        seed: Some(0),
    };
    let t0 = Instant::now();
    let encoder = arch.encoder(&train_device)?;
    let build_secs = t0.elapsed().as_secs_f64();
    let params = burn::module::Module::num_params(&encoder);
    let images = Tensor::<4>::random(
        [batch, 2, size, size],
        Distribution::Uniform(0.0, 1.0),
        device,
    );
    let train_input = GeometricTensor::new(images.clone().autodiff(), encoder.in_type().clone())?;
    let input = GeometricTensor::new(images.clone(), encoder.in_type().clone())?;

    let train_step_secs = mean_secs(iters, || {
        let y = encoder.forward(train_input.clone())?;
        drop(y.into_tensor().sum().backward());
        sync(&train_device)
    })?;
    let valid = burn::module::Module::valid(&encoder);
    let inference_secs = mean_secs(iters, || {
        let y = valid.forward(input.clone())?;
        sync(device)?;
        drop(y);
        Ok(())
    })?;
    let exported = valid.export();
    let exported_secs = mean_secs(iters, || {
        let y = exported.forward(images.clone());
        sync(device)?;
        drop(y);
        Ok(())
    })?;

    Ok(EncoderTiming {
        label: format!(
            "{} encoder n_hidden={n_hidden}, {batch}x2x{size}x{size}",
            gspace.group()
        ),
        params,
        size,
        batch,
        build_secs,
        forward_flop: encoder.forward_flops(batch, size),
        train_step_secs,
        inference_secs,
        exported_secs,
    })
}

/// Seconds to build the paper's SAC/CQL actor (C8, n_hidden 64, 2 input
/// channels, 1 ρ1 + 8 trivial outputs), basis construction included, and its
/// parameter count.
pub fn time_paper_actor_build(device: &Device) -> Result<(f64, usize)> {
    let t = Instant::now();
    let actor = ReferenceArch::paper().actor(8, device)?;
    sync(device)?;
    Ok((
        t.elapsed().as_secs_f64(),
        burn::module::Module::num_params(&actor),
    ))
}

/// One 3 × 3 layer's convolution under both CPU kernels (`f32` slices, no
/// autodiff): seconds of the forward pass, the input gradient and the
/// weight gradient, each as `[im2col, winograd]`.
#[derive(Clone, Debug)]
pub struct KernelTiming {
    /// The layer.
    pub geometry: ConvGeometry,
    /// Whether the default kernels run its forward pass (and weight
    /// gradient) as Winograd.
    pub winograd_forward: bool,
    /// Whether they run its input gradient as Winograd.
    pub winograd_input_grad: bool,
    /// Forward seconds, `[im2col, winograd]`.
    pub forward_secs: [f64; 2],
    /// Input-gradient seconds, `[im2col, winograd]`.
    pub input_grad_secs: [f64; 2],
    /// Weight-gradient seconds, `[im2col, winograd]`.
    pub weight_grad_secs: [f64; 2],
}

/// The 3 × 3 layers of the paper's encoder (n_hidden 64, 128 px) after its
/// 2-channel first one, then those of the cpu preset's (32 px; the actor's
/// width 16, the critic's 8) on maps of 16 × 16 and more, at `batch`.
pub fn encoder_conv_layers(batch: usize) -> Vec<ConvGeometry> {
    [
        (64, 64, 128, 1),
        (128, 32, 256, 1),
        (256, 16, 512, 1),
        (512, 8, 1024, 1),
        (1024, 8, 512, 0),
        (16, 32, 32, 1),
        (32, 32, 64, 1),
        (64, 16, 128, 1),
        (8, 32, 16, 1),
        (32, 16, 64, 1),
    ]
    .map(|(c_in, size, c_out, pad)| ConvGeometry::square_3x3(batch, c_in, size, c_out, pad))
    .to_vec()
}

/// Times `g`'s three passes under both kernels: `iters` runs after a warm-up.
pub fn time_conv_kernels(g: &ConvGeometry, iters: usize) -> Result<KernelTiming> {
    let iters = iters.max(1);
    let fill = |n: usize, m: usize| -> Vec<f32> {
        (0..n)
            .map(|i| ((i * m % 97) as f32 - 48.0) / 32.0)
            .collect()
    };
    let x = fill(g.batch * g.c_in * g.h * g.w, 31);
    let w = fill(g.c_out * g.c_in * 9, 17);
    let dy = fill(g.batch * g.c_out * g.h_out() * g.w_out(), 53);
    let time = |f: &dyn Fn() -> Vec<f32>| {
        mean_secs(iters, || {
            std::hint::black_box(f());
            Ok(())
        })
    };
    Ok(KernelTiming {
        geometry: *g,
        winograd_forward: winograd::applies(g),
        winograd_input_grad: winograd::applies_to_input_grad(g),
        forward_secs: [
            time(&|| cpu::im2col_conv2d(&x, &w, g))?,
            time(&|| winograd::conv2d(&x, &w, g))?,
        ],
        input_grad_secs: [
            time(&|| cpu::im2col_conv2d_input_grad(&w, &dy, g))?,
            time(&|| winograd::conv2d_input_grad(&w, &dy, g))?,
        ],
        weight_grad_secs: [
            time(&|| cpu::im2col_conv2d_weight_grad(&x, &dy, g))?,
            time(&|| winograd::conv2d_weight_grad(&x, &dy, g))?,
        ],
    })
}

/// Mean seconds of `f` over `iters` runs after one warm-up run.
fn mean_secs(iters: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let t = Instant::now();
    for _ in 0..iters {
        f()?;
    }
    Ok(t.elapsed().as_secs_f64() / iters as f64)
}

fn sync(device: &Device) -> Result<()> {
    device.sync().map_err(|e| NnError::Device {
        context: format!("bench on {device:?}"),
        message: format!("{e:?}"),
    })
}
