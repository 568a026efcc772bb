//! The GPU path against Flex, on whatever adapter wgpu picks (in CI: Mesa's
//! lavapipe, a CPU Vulkan driver). Built only with the `wgpu` feature.

use burn::tensor::Device;

use super::{Adapter, DeviceSpec};
use crate::algos::Agent;
use crate::config::AlgoKind;
use crate::nets::check::network_reports;
use crate::paths::param_values;
use crate::testutil::{fixed_batch, tiny_config};
use equirl_nn::CheckOptions;

/// Relative agreement asked of one update on the GPU against Flex.
const UPDATE_TOLERANCE: f64 = 1e-3;

fn gpu() -> Device {
    DeviceSpec::Wgpu(Adapter::Default).device().unwrap()
}

fn kinds(kind: &str) -> Vec<String> {
    ["actor", "critic", "value"]
        .iter()
        .map(|net| format!("nets.{net}={kind}"))
        .collect()
}

/// Largest |a − b| over the largest |a| (at least 1e-6).
fn relative(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = a.iter().fold(1e-6f64, |m, v| m.max(v.abs() as f64));
    let diff = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (p, q)| m.max((p - q).abs() as f64));
    diff / scale
}

/// [`relative`] per named tensor: the worst and its name.
fn worst_relative(a: &[(String, Vec<f32>)], b: &[(String, Vec<f32>)]) -> (f64, String) {
    assert_eq!(a.len(), b.len());
    let mut worst = (0.0, String::new());
    for ((name, x), (_, y)) in a.iter().zip(b) {
        let rel = relative(x, y);
        if rel > worst.0 {
            worst = (rel, name.clone());
        }
    }
    worst
}

/// For CQL, IQL and BC with equivariant and with CNN networks, the same
/// agent (same seed, so the same initial weights, drawn on the host) makes
/// one update on a fixed batch on each device: the losses and the updated
/// weights agree to [`UPDATE_TOLERANCE`] relative.
#[test]
fn one_update_on_the_gpu_agrees_with_flex() {
    let (cpu, gpu) = (Device::flex(), gpu());
    for algo in [AlgoKind::Cql, AlgoKind::Iql, AlgoKind::Bc] {
        for kind in ["equivariant", "cnn"] {
            let overrides = kinds(kind);
            let refs: Vec<&str> = overrides.iter().map(String::as_str).collect();
            let cfg = tiny_config(algo, &refs);
            let (b, h) = (cfg.train.batch_size, cfg.env.obs_size);
            let mut on_cpu = Agent::new(&cfg, &cpu).unwrap();
            let mut on_gpu = Agent::new(&cfg, &gpu).unwrap();
            let before =
                worst_relative(&param_values(on_cpu.actor()), &param_values(on_gpu.actor()));
            assert_eq!(before.0, 0.0, "{algo:?} {kind}: initial weights differ");
            let m_cpu = on_cpu.update(&fixed_batch(1, b, h, &cpu).0).unwrap();
            let m_gpu = on_gpu.update(&fixed_batch(1, b, h, &gpu).0).unwrap();
            for ((name, x), (_, y)) in m_cpu.iter().zip(m_gpu.iter()) {
                let rel = (x - y).abs() / x.abs().max(1e-3);
                eprintln!("{algo:?} {kind} {name}: cpu {x:.6e} gpu {y:.6e} rel {rel:.1e}");
                assert!(
                    rel <= UPDATE_TOLERANCE,
                    "{algo:?} {kind} {name}: cpu {x} gpu {y} (relative {rel:.2e})"
                );
            }
            let mut nets = vec![(
                "actor",
                param_values(on_cpu.actor()),
                param_values(on_gpu.actor()),
            )];
            if let (Some(c), Some(g)) = (on_cpu.critic(), on_gpu.critic()) {
                nets.push(("critic", param_values(c), param_values(g)));
            }
            for (net, a, g) in nets {
                let (rel, tensor) = worst_relative(&a, &g);
                eprintln!("{algo:?} {kind} {net} weights: worst relative {rel:.1e} ({tensor})");
                assert!(
                    rel <= UPDATE_TOLERANCE,
                    "{algo:?} {kind} {net} weights after one update: {tensor} differs by \
                     {rel:.2e} relative"
                );
            }
        }
    }
}

/// The tiny preset's equivariant networks are equivariant on the GPU to
/// 1e-4 (relative to their outputs) at every rotation of C8 that maps the
/// pixel grid to itself (multiples of 90°).
#[test]
fn equivariant_nets_are_equivariant_on_the_gpu() {
    let device = gpu();
    for algo in [AlgoKind::Cql, AlgoKind::Iql] {
        let overrides = kinds("equivariant");
        let refs: Vec<&str> = overrides.iter().map(String::as_str).collect();
        let cfg = tiny_config(algo, &refs);
        let options = CheckOptions {
            batch: 2,
            ..CheckOptions::default()
        };
        for net in network_reports(&cfg, &options, &device).unwrap() {
            for degrees in [90, 180, 270] {
                let e = net.error_at(degrees);
                eprintln!("{algo:?} {} at {degrees}°: {e:?}", net.role);
                assert!(
                    e.max_rel <= 1e-4,
                    "{algo:?} {} at {degrees}°: {e:?}",
                    net.role
                );
            }
        }
    }
}

/// A convolution layer's forward and backward pass on both devices — the
/// kernels' extension ops (`conv2d` with stride and padding, max-pooling,
/// their gradients) and the bias's broadcast — agree with Flex's to 1e-4
/// relative to each tensor's largest value.
#[test]
fn a_conv_layers_gradients_agree_with_flex() {
    use burn::tensor::activation::relu;
    use burn::tensor::{Distribution, Tensor};
    use equirl_nn::kernels::{conv2d, max_pool2d};
    let cpu = Device::flex();
    let [b, c, h, k] = [4usize, 8, 12, 3];
    let normal = |shape: [usize; 4], std: f64| {
        Tensor::<4>::random(shape, Distribution::Normal(0.0, std), &cpu)
    };
    for (stride, padding, pool) in [(1, 0, false), (1, 1, false), (2, 1, false), (1, 1, true)] {
        let side = (h + 2 * padding - k) / stride + 1;
        let out = if pool { side / 2 } else { side };
        let (x, w) = (normal([b, 4, h, h], 1.0), normal([c, 4, k, k], 0.3));
        let bias = normal([1, 1, 1, c], 0.1).reshape([c]);
        let r = normal([b, c, out, out], 1.0);
        let run = |d: &Device| {
            let ad = d.clone().autodiff();
            let on = |t: &Tensor<4>| Tensor::<4>::from_data(t.to_data(), &ad).require_grad();
            let (x, w, r) = (on(&x), on(&w), on(&r));
            let bias = Tensor::<1>::from_data(bias.to_data(), &ad).require_grad();
            let mut y = conv2d(x.clone(), w.clone(), Some(bias.clone()), stride, padding);
            if pool {
                y = max_pool2d(relu(y), 2, 2);
            }
            let grads = (y.clone() * r).sum().backward();
            [
                y.into_data(),
                x.grad(&grads).unwrap().into_data(),
                w.grad(&grads).unwrap().into_data(),
                bias.grad(&grads).unwrap().into_data(),
            ]
            .map(|t| t.try_to_vec::<f32>().unwrap())
        };
        let (a, g) = (run(&cpu), run(&gpu()));
        for (what, p, q) in ["output", "x grad", "weight grad", "bias grad"]
            .iter()
            .zip(&a)
            .zip(&g)
            .map(|((w, p), q)| (w, p, q))
        {
            let rel = relative(p, q);
            let case = format!("stride {stride}, padding {padding}, pool {pool}: {what}");
            eprintln!("{case}: relative {rel:.2e}");
            assert!(rel <= 1e-4, "{case}: relative {rel:.2e}");
        }
    }
}
