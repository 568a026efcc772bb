//! End-to-end checks of the layer library: parity of parameter counts with
//! e2cnn, equivariance of layers and deep stacks, export, gradients through
//! the basis expansion, and the filter cache.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Device, Distribution, Gradients, Tensor};
use equirl_nn::bench::ReferenceArch;
use equirl_nn::{
    CheckOptions, EquivariantLayer, FieldType, GSpace, GeometricTensor, GroupPooling, InputSpec,
    PointwiseMaxPool, R2Conv, R2ConvConfig, ReLU, SequentialModule, check_equivariance,
    check_equivariance_multi,
};

fn gspace(name: &str) -> GSpace {
    let g: equirl_nn::Group = name.parse().unwrap();
    GSpace::new(g)
}

fn device() -> Device {
    let d = Device::flex();
    d.seed(0);
    d
}

fn conv(gs: GSpace, i: &str, o: &str, k: usize, pad: usize, device: &Device) -> R2Conv {
    R2ConvConfig::new(gs.parse_type(i).unwrap(), gs.parse_type(o).unwrap(), k)
        .with_padding(pad)
        .init(device)
        .unwrap()
}

/// (group, input type, output type, kernel, e2cnn 0.2.3 parameter count).
/// Produced by `/work/venvs/e2cnn/bin/python tools/e2cnn_param_counts.py`
/// (the script's docstring says how to set up the virtualenv); it prints
/// exactly these rows. Counts include biases, as torch's `parameters()` does.
const E2CNN_COUNTS: &[(&str, &str, &str, usize, usize)] = &[
    ("C8", "2xtrivial", "8xregular", 3, 104),
    ("C8", "8xregular", "16xregular", 3, 6160),
    ("C8", "64xregular", "1xirrep1+8xtrivial", 1, 648),
    (
        "C8",
        "64xregular+3xtrivial+1xirrep1",
        "64xregular",
        1,
        33152,
    ),
    (
        "C8",
        "2xirrep2+1xirrep4+1xtrivial",
        "2xirrep3+1xregular",
        5,
        91,
    ),
    ("C8", "4xregular", "4xregular", 7, 2308),
    ("C4", "3xtrivial", "4xregular", 5, 136),
    (
        "C4",
        "2xregular+1xirrep1",
        "3xregular+2xirrep1+1xirrep2",
        3,
        261,
    ),
    ("C4", "4xregular", "2xirrep1+1xtrivial", 5, 221),
    ("C4", "1xtrivial", "1xtrivial", 1, 2),
    (
        "C4",
        "2xregular+1xtrivial+1xregular",
        "1xirrep2+2xregular",
        3,
        178,
    ),
    ("D4", "2xtrivial", "4xregular", 3, 52),
    ("D4", "2xregular", "2xregular+1xirrep1,1", 5, 398),
    (
        "D4",
        "1xirrep1,1+1xirrep1,0+1xirrep0,2",
        "2xregular+1xirrep1,2",
        3,
        52,
    ),
    ("D4", "3xregular", "4xtrivial", 1, 16),
    ("D4", "2xregular", "2xregular", 7, 578),
    ("C1", "2xtrivial", "3xtrivial", 3, 39),
    ("D1", "1xregular+1xtrivial", "2xregular", 5, 68),
    ("D1", "1xregular", "2xregular+1xirrep1,0", 3, 32),
    ("C2", "1xregular+1xirrep1", "1xregular", 5, 34),
    ("C3", "2xregular+1xirrep1", "1xirrep1+2xtrivial", 7, 194),
    ("C5", "1xregular+1xirrep2", "2xregular", 3, 86),
    ("D3", "2xregular+1xirrep1,1", "1xregular+1xirrep1,0", 5, 181),
    ("D5", "1xregular+1xirrep1,2", "2xregular", 3, 146),
    // the side-view D4 nets: 5 input channels; the action's fields
    // (p, dx, dy, dz, dθ) with dθ the pseudo-scalar irrep (1, 0).
    ("D4", "5xtrivial", "8xregular", 3, 248),
    (
        "D4",
        "8xregular",
        "1xtrivial+1xirrep1,1+1xtrivial+1xirrep1,0",
        1,
        42,
    ),
    (
        "D4",
        "8xregular+1xtrivial+1xirrep1,1+1xtrivial+1xirrep1,0",
        "8xregular",
        1,
        560,
    ),
];

#[test]
fn param_counts_match_e2cnn() {
    let device = device();
    for &(g, i, o, k, expected) in E2CNN_COUNTS {
        let layer = conv(gspace(g), i, o, k, 0, &device);
        assert_eq!(layer.num_params(), expected, "{g}: {i} -> {o}, k={k}");
    }
}

#[test]
fn paper_networks_match_e2cnn_counts() {
    // e2cnn 0.2.3 totals printed by tools/e2cnn_param_counts.py; SPEC §3
    // gives the IQL actor (encoder + 1 ρ1 + 3 trivial head + 5 log-stds) as
    // 1,112,864.
    let device = device();
    let paper = ReferenceArch::paper();
    let encoder = paper.encoder(&device).unwrap();
    assert_eq!(encoder.num_params(), 1_112_536);
    assert_eq!(encoder.output_size(128), 1);
    let actor = paper.actor(8, &device).unwrap();
    assert_eq!(actor.num_params(), 1_113_184);
    let iql_head = conv(
        paper.gspace,
        "64xregular",
        "1xirrep1+3xtrivial",
        1,
        0,
        &device,
    );
    assert_eq!(encoder.num_params() + iql_head.num_params() + 5, 1_112_864);
    // smaller inputs drop the first pools and still end at 1x1
    for input_size in [64, 32] {
        let arch = ReferenceArch {
            n_hidden: 32,
            input_size,
            ..paper
        };
        assert_eq!(
            arch.encoder(&device).unwrap().output_size(input_size),
            1,
            "{input_size}"
        );
    }
    assert!(
        ReferenceArch {
            input_size: 100,
            ..paper
        }
        .encoder(&device)
        .is_err()
    );
    assert!(
        ReferenceArch {
            n_hidden: 12,
            ..paper
        }
        .encoder(&device)
        .is_err()
    );
}

/// Grid-exact elements (90° multiples, mirrors) must agree to 1e-4 relative;
/// interpolated ones (45° in C8) within `approx_bound` when given, else the
/// error is only printed (`--nocapture` shows every report).
fn assert_equivariant(
    name: &str,
    report: &equirl_nn::EquivarianceReport,
    approx_bound: Option<f64>,
) {
    println!("{name}\n{report}");
    assert!(
        report.max_exact_rel() < 1e-4,
        "{name}: exact-element error {} ≥ 1e-4\n{report}",
        report.max_exact_rel()
    );
    if let Some(bound) = approx_bound {
        assert!(
            report.max_interpolated_rms_rel() <= bound,
            "{name}: interpolated-element error {} > {bound}\n{report}",
            report.max_interpolated_rms_rel()
        );
    }
}

#[test]
fn single_layers_are_equivariant() {
    let device = device();
    let cases: &[(&str, &str, &str, usize, usize)] = &[
        ("C4", "3xtrivial", "4xregular", 3, 1),
        (
            "C4",
            "2xregular+1xirrep1",
            "3xregular+2xirrep1+1xirrep2",
            5,
            2,
        ),
        ("C8", "2xtrivial", "8xregular", 3, 1),
        (
            "C8",
            "4xregular+1xirrep1+2xtrivial",
            "1xirrep1+3xtrivial+2xregular",
            3,
            0,
        ),
        ("C8", "2xregular", "2xirrep3+1xirrep4", 7, 3),
        ("D4", "2xtrivial", "3xregular", 3, 1),
        (
            "D4",
            "2xregular+1xirrep1,1",
            "1xirrep1,1+1xirrep1,0+2xregular",
            5,
            2,
        ),
        // the D4 actor head: regular → (p, (dx, dy), dz, dθ) with dθ the pseudo-scalar
        (
            "D4",
            "2xregular",
            "1xtrivial+1xirrep1,1+1xtrivial+1xirrep1,0",
            1,
            0,
        ),
    ];
    let options = CheckOptions {
        size: 29,
        ..CheckOptions::default()
    };
    for &(g, i, o, k, p) in cases {
        let layer = conv(gspace(g), i, o, k, p, &device);
        let report =
            check_equivariance(|x| layer.forward(x), layer.in_type(), &options, &device).unwrap();
        assert_equivariant(&format!("{g} {i} -> {o} k{k}"), &report, Some(0.1));
    }
}

/// Conv 5x5 → ReLU → conv 3x3 stride 2 → ReLU → pool → conv → ReLU → pool
/// → 1x1 conv to trivial + ρ1 on a 33-px input: strides and pools tile the
/// 33 → 16 → 8 → 4 maps symmetrically, so 90° rotations commute exactly.
fn small_stack(gs: GSpace, device: &Device) -> SequentialModule {
    let t0 = FieldType::trivial(gs, 2);
    let r1 = FieldType::regular(gs, 3);
    let r2 = FieldType::regular(gs, 4);
    let head = FieldType::trivial(gs, 1)
        .concat(&FieldType::new(gs, vec![gs.standard_repr().unwrap()]).unwrap())
        .unwrap();
    let layers: Vec<EquivariantLayer> = vec![
        R2ConvConfig::new(t0, r1.clone(), 5)
            .with_padding(2)
            .init(device)
            .unwrap()
            .into(),
        ReLU::new(r1.clone()).unwrap().into(),
        R2ConvConfig::new(r1, r2.clone(), 3)
            .with_stride(2)
            .init(device)
            .unwrap()
            .into(),
        ReLU::new(r2.clone()).unwrap().into(),
        PointwiseMaxPool::new(r2.clone(), 2).unwrap().into(),
        R2ConvConfig::new(r2.clone(), r2.clone(), 3)
            .with_padding(1)
            .init(device)
            .unwrap()
            .into(),
        ReLU::new(r2.clone()).unwrap().into(),
        PointwiseMaxPool::new(r2.clone(), 2).unwrap().into(),
        R2ConvConfig::new(r2, head, 1).init(device).unwrap().into(),
    ];
    SequentialModule::new(layers).unwrap()
}

#[test]
fn deep_stacks_are_equivariant() {
    let device = device();
    for g in ["C4", "C8", "D4"] {
        let stack = small_stack(gspace(g), &device);
        assert_eq!(stack.output_size(33), 4);
        let options = CheckOptions {
            size: 33,
            ..CheckOptions::default()
        };
        let report =
            check_equivariance(|x| stack.forward(x), stack.in_type(), &options, &device).unwrap();
        // 45° is not bounded here: after 8x downsampling a 45° rotation of
        // the 4x4 output map needs interpolating between output pixels
        // (measured rms ≈ 0.6); the 45° bound is checked on single layers and
        // on the paper actor, whose output is a single pixel.
        assert_equivariant(&format!("{g} stack"), &report, None);
    }
}

#[test]
fn reference_encoder_is_equivariant() {
    // the paper architecture at reduced width and input: every layer kind,
    // padding 0 and 1, poolings down to a 1x1 map of regular fields. At
    // width 8 the 45° error is large (rms ≈ 0.23; 0.05 at the paper's width,
    // see `paper_actor_is_equivariant`), so only exact elements are bounded.
    let device = device();
    let arch = ReferenceArch {
        n_hidden: 8,
        input_size: 32,
        seed: Some(5),
        ..ReferenceArch::paper()
    };
    let actor = arch.actor(8, &device).unwrap();
    let options = CheckOptions {
        size: 32,
        batch: 2,
        ..CheckOptions::default()
    };
    let report =
        check_equivariance(|x| actor.forward(x), actor.in_type(), &options, &device).unwrap();
    assert_equivariant("C8 reference actor n=8 @32px", &report, None);
}

#[test]
fn paper_actor_is_equivariant() {
    // C8, n_hidden 64, 2 x 128 x 128 → 1 ρ1 + 8 trivial (≈ 4 s in release).
    let device = Device::flex();
    let actor = ReferenceArch {
        seed: Some(5),
        ..ReferenceArch::paper()
    }
    .actor(8, &device)
    .unwrap();
    let options = CheckOptions {
        size: 128,
        batch: 2,
        ..CheckOptions::default()
    };
    let report =
        check_equivariance(|x| actor.forward(x), actor.in_type(), &options, &device).unwrap();
    assert_equivariant("paper C8 actor", &report, Some(0.1));
}

#[test]
fn critic_with_action_input_is_invariant() {
    // encoder output ⊕ action (3 trivial + 1 ρ1) → regular → group pooling:
    // the agents' critic pattern, checked through the multi-input helper.
    let device = device();
    let c4 = GSpace::rot2d_on_r2(4).unwrap();
    let enc = conv(c4, "1xtrivial", "2xregular", 3, 0, &device);
    let action_type = c4.parse_type("3xtrivial+1xirrep1").unwrap();
    let q_in = enc.out_type().concat(&action_type).unwrap();
    let q = R2ConvConfig::new(q_in, FieldType::regular(c4, 3), 1)
        .init(&device)
        .unwrap();
    let pool = GroupPooling::new(q.out_type().clone()).unwrap();
    let specs = [
        InputSpec {
            ty: enc.in_type().clone(),
            size: 3,
        },
        InputSpec {
            ty: action_type,
            size: 1,
        },
    ];
    let report = check_equivariance_multi(
        |mut xs| {
            let action = xs.pop().unwrap();
            let feat = enc.forward(xs.pop().unwrap())?;
            let h = q.forward(GeometricTensor::directsum(vec![feat, action])?)?;
            pool.forward(h)
        },
        &specs,
        &CheckOptions::default(),
        &device,
    )
    .unwrap();
    assert_equivariant("C4 critic head", &report, None);
}

#[test]
fn export_gives_the_same_outputs() {
    let device = device();
    let d4 = GSpace::flip_rot2d_on_r2(4).unwrap();
    let layer = conv(
        d4,
        "2xregular+1xirrep1,1",
        "1xirrep1,1+1xtrivial+2xregular",
        3,
        1,
        &device,
    );
    let x = Tensor::<4>::random(
        [2, layer.in_type().size(), 9, 9],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let y = layer
        .forward(GeometricTensor::new(x.clone(), layer.in_type().clone()).unwrap())
        .unwrap();
    let y_plain = layer.export().forward(x);
    let diff = (y.into_tensor() - y_plain).abs().max().into_scalar::<f32>();
    assert!(diff < 1e-5, "conv export differs by {diff}");

    let stack = small_stack(GSpace::rot2d_on_r2(8).unwrap(), &device);
    let pool = GroupPooling::new(stack.out_type().clone());
    assert!(pool.is_err(), "a ρ1 output cannot be group-pooled");
    let mut layers = small_stack(GSpace::rot2d_on_r2(8).unwrap(), &device).layers;
    layers.pop();
    let r = layers.last().unwrap().out_type().clone();
    layers.push(GroupPooling::new(r).unwrap().into());
    let stack = SequentialModule::new(layers).unwrap();
    let x = Tensor::<4>::random([2, 2, 33, 33], Distribution::Normal(0.0, 1.0), &device);
    let y = stack
        .forward(GeometricTensor::new(x.clone(), stack.in_type().clone()).unwrap())
        .unwrap();
    let y_plain = stack.export().forward(x);
    assert_eq!(y.tensor().dims(), y_plain.dims());
    let diff = (y.into_tensor() - y_plain).abs().max().into_scalar::<f32>();
    assert!(diff < 1e-5, "stack export differs by {diff}");
}

/// Collects the gradient of every float parameter, in visiting order.
struct GradCollector<'a> {
    grads: &'a Gradients,
    out: Vec<Vec<f32>>,
}

impl ModuleVisitor for GradCollector<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let g = param
            .val()
            .grad(self.grads)
            .expect("every parameter has a gradient");
        self.out
            .push(g.into_data().try_into_vec_as::<f32>().unwrap());
    }
}

/// Adds `delta` to element `index` of the `which`-th float parameter.
struct Nudge {
    which: usize,
    index: usize,
    delta: f32,
    seen: usize,
}

impl ModuleMapper for Nudge {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let hit = self.seen == self.which;
        self.seen += 1;
        if !hit {
            return param;
        }
        let (index, delta) = (self.index, self.delta);
        param.map(|t| {
            let shape = t.dims();
            let n: usize = shape.iter().product();
            let mut bump = vec![0f32; n];
            bump[index] = delta;
            let bump =
                Tensor::<1>::from_data(burn::tensor::TensorData::new(bump, [n]), &t.device())
                    .reshape(shape);
            t + bump
        })
    }
}

#[test]
fn gradients_through_the_basis_expansion_match_finite_differences() {
    // loss = Σ c ⊙ conv(x)² is quadratic in the coefficients, so central
    // differences are exact up to rounding: a large step keeps f32 rounding
    // small relative to the difference.
    let device = Device::flex().autodiff();
    device.seed(3);
    let c4 = GSpace::rot2d_on_r2(4).unwrap();
    // mixed, non-contiguous types exercise block assembly, channel
    // permutation and the bias expansion.
    let layer = conv(
        c4,
        "1xregular+1xirrep1+1xregular",
        "1xtrivial+1xregular+1xirrep2+1xtrivial",
        3,
        1,
        &device,
    );
    let x = Tensor::<4>::random(
        [2, layer.in_type().size(), 6, 6],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let c = Tensor::<4>::random(
        [2, layer.out_type().size(), 6, 6],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let loss_of = |l: &R2Conv| -> Tensor<1> {
        let y = l
            .forward(GeometricTensor::new(x.clone(), l.in_type().clone()).unwrap())
            .unwrap();
        (y.into_tensor().powi_scalar(2) * c.clone()).sum()
    };
    let grads = loss_of(&layer).backward();
    let mut collector = GradCollector {
        grads: &grads,
        out: Vec::new(),
    };
    layer.visit(&mut collector);
    let analytic = collector.out;
    assert!(analytic.len() >= 4, "coefficient blocks and bias");
    let h = 0.05f32;
    let mut checked = 0;
    for (which, grad) in analytic.iter().enumerate() {
        for index in (0..grad.len()).step_by((grad.len() / 5).max(1)) {
            let plus = layer.clone().map(&mut Nudge {
                which,
                index,
                delta: h,
                seen: 0,
            });
            let minus = layer.clone().map(&mut Nudge {
                which,
                index,
                delta: -h,
                seen: 0,
            });
            let fd = (loss_of(&plus).into_scalar::<f32>() - loss_of(&minus).into_scalar::<f32>())
                / (2.0 * h);
            let a = grad[index];
            let scale = a.abs().max(fd.abs()).max(1.0);
            assert!(
                (a - fd).abs() / scale < 2e-3,
                "param {which}[{index}]: autodiff {a} vs finite difference {fd}"
            );
            checked += 1;
        }
    }
    assert!(checked >= 15, "{checked}");
}

#[test]
fn cached_filter_follows_parameter_changes() {
    let device = Device::flex();
    device.seed(1);
    let c8 = GSpace::rot2d_on_r2(8).unwrap();
    let layer = conv(c8, "2xregular", "2xregular", 3, 1, &device);
    let x = GeometricTensor::new(
        Tensor::<4>::random([1, 16, 5, 5], Distribution::Normal(0.0, 1.0), &device),
        layer.in_type().clone(),
    )
    .unwrap();
    let y1 = layer.forward(x.clone()).unwrap().into_tensor();
    let y1_again = layer.forward(x.clone()).unwrap().into_tensor();
    assert_eq!(
        y1.clone().into_data().try_into_vec_as::<f32>().unwrap(),
        y1_again.into_data().try_into_vec_as::<f32>().unwrap()
    );
    let changed = layer.clone().map(&mut Nudge {
        which: 0,
        index: 3,
        delta: 0.5,
        seen: 0,
    });
    let y2 = changed.forward(x.clone()).unwrap().into_tensor();
    let (f2, _) = changed.expand();
    let y2_fresh = burn::tensor::module::conv2d(
        x.into_tensor(),
        f2,
        changed.expand().1,
        burn::tensor::ops::ConvOptions::new([1, 1], [1, 1], [1, 1], 1),
    );
    let moved = (y2.clone() - y1).abs().max().into_scalar::<f32>();
    let stale = (y2 - y2_fresh).abs().max().into_scalar::<f32>();
    assert!(
        moved > 1e-3,
        "changing a coefficient must change the output"
    );
    // Two summation orders (the kernels' and burn's) differ by float
    // rounding, ~1e-6 here; a stale filter is off by about `moved`.
    assert!(stale < 1e-5, "cached filter is stale: {stale}");
}

#[test]
fn basis_is_not_a_parameter_and_seeds_reproduce() {
    // seeded initialisation does not depend on the device's shared
    // generator, which other tests of this binary draw from concurrently.
    let make = |seed| {
        let c8 = GSpace::rot2d_on_r2(8).unwrap();
        R2ConvConfig::new(FieldType::regular(c8, 2), FieldType::regular(c8, 1), 3)
            .with_seed(Some(seed))
            .init(&Device::flex())
            .unwrap()
    };
    let a = make(7);
    // 1 pair × 48 elements × 2 in-fields + 1 bias: the basis is not counted
    assert_eq!(a.num_params(), 2 * 48 + 1);
    let (fa, _) = a.expand();
    let (fb, _) = make(7).expand();
    let (fc, _) = make(8).expand();
    let same = (fa.clone() - fb).abs().max().into_scalar::<f32>();
    let other = (fa - fc).abs().max().into_scalar::<f32>();
    assert_eq!(same, 0.0);
    assert!(other > 1e-3);
}
