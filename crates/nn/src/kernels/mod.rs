//! Compute kernels of our own behind burn's backend-extension mechanism:
//! the 2-D convolution and the max-pooling the encoders run.
//!
//! [`conv2d`] is a drop-in for `burn::tensor::module::conv2d` (no dilation,
//! no groups, square filter) and [`max_pool2d`] for burn's unpadded
//! max-pooling. On Flex with `f32` they run [`cpu`]'s kernels and, on an
//! autodiff device, record one node whose backward pass calls the kernels'
//! gradients; other dtypes run burn's own ops, which also stay the reference
//! the tests hold these kernels to (the convolution to float rounding, the
//! pooling bit for bit).
//!
//! Why: burn-flex's convolution spends as long outside its matrix products
//! as in them at the cpu preset's sizes, and its pooling ~40 ns per output;
//! these kernels made the cpu-preset Equi-CQL / Equi-IQL update 1.5–1.7×
//! faster on one thread and 1.6–2× on two (`docs/performance.md`).
//!
//! The trait lists the backends it routes to (`Flex`, `Autodiff` and, in a
//! GPU build, `Cube`: every cubecl runtime), since an unlisted backend panics.
//! On `Cube` the default bodies run, i.e. burn's own (fused) ops.

pub mod cpu;
pub mod winograd;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::ops::ModuleOps;
use burn::backend::tensor::{FloatTensor, IntTensor};
use burn::backend::{
    Autodiff, AutodiffBackend, Backend, Dispatch, Flex, TensorMetadata, backend_extension,
    get_or_init_device_settings,
};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Bytes, DType, Element, Shape, Tensor};

use cpu::{ConvGeometry, PoolGeometry};

/// The convolution of [`conv2d`], the max-pooling of [`max_pool2d`] and their
/// gradients as backend operations. The default bodies are burn's own ops.
#[backend_extension(
    Flex,
    Autodiff,
    Cube: cfg(any(feature = "wgpu", feature = "vulkan", feature = "cuda"))
)]
pub trait ConvKernels: Backend {
    /// `conv2d(x, weight)` with `stride` and zero `padding` on both axes.
    fn steerable_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self> {
        Self::conv2d(x, weight, None, options(stride, padding))
    }

    /// The gradient `of` the input or of the filter, given the output
    /// gradient `grad`.
    fn steerable_conv2d_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        stride: usize,
        padding: usize,
        of: ConvGrad,
    ) -> FloatTensor<Self> {
        burn_conv2d_grad::<Self>(x, weight, grad, stride, padding, of)
    }

    /// Max-pooling with a `k × k` window, `stride`, no padding.
    fn steerable_max_pool2d(x: FloatTensor<Self>, k: usize, stride: usize) -> FloatTensor<Self> {
        Self::max_pool2d(x, [k; 2], [stride; 2], [0; 2], [1; 2], false)
    }

    /// [`steerable_max_pool2d`](Self::steerable_max_pool2d) and the plane
    /// index (`y·W + x`) of each maximum, as the device's integer type
    /// (`i64` on Flex).
    fn steerable_max_pool2d_with_indices(
        x: FloatTensor<Self>,
        k: usize,
        stride: usize,
    ) -> (FloatTensor<Self>, IntTensor<Self>) {
        burn_max_pool2d_with_indices::<Self>(x, k, stride)
    }

    /// The gradient of the max-pooling with respect to `x`, from the output
    /// gradient `grad` and the forward's `indices`.
    fn steerable_max_pool2d_grad(
        x: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        indices: IntTensor<Self>,
        k: usize,
        stride: usize,
    ) -> FloatTensor<Self> {
        burn_max_pool2d_grad::<Self>(x, grad, indices, k, stride)
    }
}

/// Which gradient of the convolution [`ConvKernels::steerable_conv2d_grad`] computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvGrad {
    /// With respect to the input `x`.
    Input,
    /// With respect to the filter.
    Weight,
}

fn options(stride: usize, padding: usize) -> ConvOptions<2> {
    ConvOptions::new([stride; 2], [padding; 2], [1, 1], 1)
}

/// burn's own gradient of the convolution: the trait's default body and
/// Flex's fallback where the kernels do not apply.
fn burn_conv2d_grad<B: Backend>(
    x: FloatTensor<B>,
    weight: FloatTensor<B>,
    grad: FloatTensor<B>,
    stride: usize,
    padding: usize,
    of: ConvGrad,
) -> FloatTensor<B> {
    let options = options(stride, padding);
    match of {
        ConvGrad::Input => B::conv2d_x_backward(x, weight, grad, options),
        ConvGrad::Weight => B::conv2d_weight_backward(x, weight, grad, options),
    }
}

/// burn's own unpadded max-pooling, with indices of the device's integer
/// type (default and fallback).
fn burn_max_pool2d_with_indices<B: Backend>(
    x: FloatTensor<B>,
    k: usize,
    stride: usize,
) -> (FloatTensor<B>, IntTensor<B>) {
    // The device's own integer type, as burn's autodiff asks for: wgpu has
    // no 64-bit integers, and its pooling's `i64` indices come back wrong.
    let int_dtype = get_or_init_device_settings::<B>(&x.device()).int_dtype;
    let out = B::max_pool2d_with_indices(x, [k; 2], [stride; 2], [0; 2], [1; 2], false, int_dtype);
    (out.output, out.indices)
}

/// burn's own gradient of that pooling (default and fallback).
fn burn_max_pool2d_grad<B: Backend>(
    x: FloatTensor<B>,
    grad: FloatTensor<B>,
    indices: IntTensor<B>,
    k: usize,
    stride: usize,
) -> FloatTensor<B> {
    B::max_pool2d_with_indices_backward(
        x,
        [k; 2],
        [stride; 2],
        [0; 2],
        [1; 2],
        false,
        grad,
        indices,
    )
    .x_grad
}

/// The geometry of `x` `[B, C_in, H, W]` under `weight` `[C_out, C_in, k, k]`,
/// or `None` where the f32 kernels do not apply (another dtype, a
/// non-square or grouped filter).
fn geometry(
    x: &FlexTensor,
    weight: &FlexTensor,
    stride: usize,
    padding: usize,
) -> Option<ConvGeometry> {
    if x.dtype() != DType::F32 || weight.dtype() != DType::F32 {
        return None;
    }
    let (xs, ws) = (x.layout().shape(), weight.layout().shape());
    let [batch, c_in, h, w] = <[usize; 4]>::try_from(&xs[..]).ok()?;
    let [c_out, wc_in, k, k2] = <[usize; 4]>::try_from(&ws[..]).ok()?;
    (wc_in == c_in
        && k == k2
        && k >= 1
        && stride >= 1
        && h + 2 * padding >= k
        && w + 2 * padding >= k)
        .then_some(ConvGeometry {
            batch,
            c_in,
            h,
            w,
            c_out,
            k,
            stride,
            pad: padding,
        })
}

/// `t` with a contiguous layout (itself when it already has one).
fn contiguous(t: FlexTensor) -> FlexTensor {
    if t.is_contiguous() {
        t
    } else {
        t.to_contiguous()
    }
}

/// A contiguous Flex tensor of `shape` holding `data` (`f32` values, `i64`
/// indices).
fn flex_tensor<E: Element>(data: Vec<E>, shape: [usize; 4]) -> FlexTensor {
    FlexTensor::new(
        Bytes::from_elems(data),
        burn::backend::flex::Layout::contiguous(Shape::from(shape.to_vec())),
        E::dtype(),
    )
}

/// Every cubecl runtime (wgpu, Vulkan, CUDA) runs burn's own ops: the
/// default bodies.
#[cfg(any(feature = "wgpu", feature = "vulkan", feature = "cuda"))]
impl ConvKernels for burn::backend::Cube {}

impl ConvKernels for Flex {
    fn steerable_conv2d(
        x: FlexTensor,
        weight: FlexTensor,
        stride: usize,
        padding: usize,
    ) -> FlexTensor {
        let Some(g) = geometry(&x, &weight, stride, padding) else {
            return Self::conv2d(x, weight, None, options(stride, padding));
        };
        let (x, weight) = (contiguous(x), contiguous(weight));
        let y = cpu::conv2d(x.storage(), weight.storage(), &g);
        flex_tensor(y, [g.batch, g.c_out, g.h_out(), g.w_out()])
    }

    fn steerable_conv2d_grad(
        x: FlexTensor,
        weight: FlexTensor,
        grad: FlexTensor,
        stride: usize,
        padding: usize,
        of: ConvGrad,
    ) -> FlexTensor {
        let Some(g) = geometry(&x, &weight, stride, padding) else {
            return burn_conv2d_grad::<Self>(x, weight, grad, stride, padding, of);
        };
        let grad = contiguous(grad);
        match of {
            ConvGrad::Input => {
                let dx = cpu::conv2d_input_grad(contiguous(weight).storage(), grad.storage(), &g);
                flex_tensor(dx, [g.batch, g.c_in, g.h, g.w])
            }
            ConvGrad::Weight => {
                let dw = cpu::conv2d_weight_grad(contiguous(x).storage(), grad.storage(), &g);
                flex_tensor(dw, [g.c_out, g.c_in, g.k, g.k])
            }
        }
    }

    fn steerable_max_pool2d(x: FlexTensor, k: usize, stride: usize) -> FlexTensor {
        Self::steerable_max_pool2d_with_indices(x, k, stride).0
    }

    fn steerable_max_pool2d_with_indices(
        x: FlexTensor,
        k: usize,
        stride: usize,
    ) -> (FlexTensor, FlexTensor) {
        let Some((g, [b, c])) = pool_geometry(&x, k, stride) else {
            return burn_max_pool2d_with_indices::<Self>(x, k, stride);
        };
        let x = contiguous(x);
        let (y, idx) = cpu::max_pool2d(x.storage(), &g);
        let shape = [b, c, g.h_out(), g.w_out()];
        (flex_tensor(y, shape), flex_tensor(idx, shape))
    }

    fn steerable_max_pool2d_grad(
        x: FlexTensor,
        grad: FlexTensor,
        indices: FlexTensor,
        k: usize,
        stride: usize,
    ) -> FlexTensor {
        let g = pool_geometry(&x, k, stride).filter(|_| indices.dtype() == DType::I64);
        let Some((g, [b, c])) = g else {
            return burn_max_pool2d_grad::<Self>(x, grad, indices, k, stride);
        };
        let (grad, indices) = (contiguous(grad), contiguous(indices));
        let dx = cpu::max_pool2d_grad(grad.storage(), indices.storage(), &g);
        flex_tensor(dx, [b, c, g.h, g.w])
    }
}

/// The geometry of pooling `x` `[B, C, H, W]` and its `[B, C]`, or `None`
/// where the f32 kernel does not apply.
fn pool_geometry(x: &FlexTensor, k: usize, stride: usize) -> Option<(PoolGeometry, [usize; 2])> {
    let [b, c, h, w] = <[usize; 4]>::try_from(&x.layout().shape()[..]).ok()?;
    (x.dtype() == DType::F32 && k >= 1 && stride >= 1 && h >= k && w >= k).then_some((
        PoolGeometry {
            planes: b * c,
            h,
            w,
            k,
            stride,
        },
        [b, c],
    ))
}

/// The node an autodiff device records for [`conv2d`].
#[derive(Debug)]
struct ConvNode;

impl<B: Backend + ConvKernels> Backward<B, 2> for ConvNode {
    /// The input, the filter, the stride and the padding.
    type State = (FloatTensor<B>, FloatTensor<B>, usize, usize);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [x_node, weight_node] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (x, weight, stride, padding) = ops.state;
        for (node, of) in [(x_node, ConvGrad::Input), (weight_node, ConvGrad::Weight)] {
            if let Some(node) = node {
                let g = B::steerable_conv2d_grad(
                    x.clone(),
                    weight.clone(),
                    grad.clone(),
                    stride,
                    padding,
                    of,
                );
                grads.register::<B>(node.id, g);
            }
        }
    }
}

/// The node an autodiff device records for [`max_pool2d`].
#[derive(Debug)]
struct PoolNode;

impl<B: Backend + ConvKernels> Backward<B, 1> for PoolNode {
    /// The input, the indices of the maxima, the window and the stride.
    type State = (FloatTensor<B>, IntTensor<B>, usize, usize);

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [x_node] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (x, indices, k, stride) = ops.state;
        if let Some(node) = x_node {
            grads.register::<B>(
                node.id,
                B::steerable_max_pool2d_grad(x, grad, indices, k, stride),
            );
        }
    }
}

impl<B: Backend + ConvKernels, C: CheckpointStrategy> ConvKernels for Autodiff<B, C> {
    fn steerable_max_pool2d(x: FloatTensor<Self>, k: usize, stride: usize) -> FloatTensor<Self> {
        let nodes = [x.node()];
        let x = x.into_primitive();
        match PoolNode.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (y, indices) = B::steerable_max_pool2d_with_indices(x.clone(), k, stride);
                prep.finish((x, indices, k, stride), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::steerable_max_pool2d(x, k, stride)),
        }
    }

    fn steerable_max_pool2d_with_indices(
        x: FloatTensor<Self>,
        k: usize,
        stride: usize,
    ) -> (FloatTensor<Self>, IntTensor<Self>) {
        let (y, indices) = B::steerable_max_pool2d_with_indices(x.into_primitive(), k, stride);
        (<Self as AutodiffBackend>::from_inner(y), indices)
    }

    fn steerable_max_pool2d_grad(
        x: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        indices: IntTensor<Self>,
        k: usize,
        stride: usize,
    ) -> FloatTensor<Self> {
        <Self as AutodiffBackend>::from_inner(B::steerable_max_pool2d_grad(
            x.into_primitive(),
            grad.into_primitive(),
            indices,
            k,
            stride,
        ))
    }

    fn steerable_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        stride: usize,
        padding: usize,
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), weight.node()];
        let (x, weight) = (x.into_primitive(), weight.into_primitive());
        match ConvNode.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let y = B::steerable_conv2d(x.clone(), weight.clone(), stride, padding);
                prep.finish((x, weight, stride, padding), y)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::steerable_conv2d(x, weight, stride, padding))
            }
        }
    }

    fn steerable_conv2d_grad(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        stride: usize,
        padding: usize,
        of: ConvGrad,
    ) -> FloatTensor<Self> {
        <Self as AutodiffBackend>::from_inner(B::steerable_conv2d_grad(
            x.into_primitive(),
            weight.into_primitive(),
            grad.into_primitive(),
            stride,
            padding,
            of,
        ))
    }
}

/// Max-pooling `x` `[B, C, H, W]` with a `k × k` window and `stride`, no
/// padding: `[B, C, (H − k)/s + 1, (W − k)/s + 1]`. Differentiable on an
/// autodiff device; the gradient goes to the first maximum of each window.
pub fn max_pool2d(x: Tensor<4>, k: usize, stride: usize) -> Tensor<4> {
    Tensor::from_dispatch(<Dispatch as ConvKernels>::steerable_max_pool2d(
        x.into_dispatch(),
        k,
        stride,
    ))
}

/// `conv2d(x, weight) + bias`: `x` `[B, C_in, H, W]`, `weight`
/// `[C_out, C_in, k, k]`, `bias` `[C_out]`, `stride` and zero `padding` on
/// both axes; returns `[B, C_out, (H + 2p − k)/s + 1, (W + 2p − k)/s + 1]`.
/// Differentiable on an autodiff device (the bias through burn's own add).
pub fn conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    stride: usize,
    padding: usize,
) -> Tensor<4> {
    let y = Tensor::from_dispatch(<Dispatch as ConvKernels>::steerable_conv2d(
        x.into_dispatch(),
        weight.into_dispatch(),
        stride,
        padding,
    ));
    match bias {
        Some(bias) => {
            let c = bias.dims()[0];
            y + bias.reshape([1, c, 1, 1])
        }
        None => y,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::module::conv2d as flex_conv2d;
    use burn::tensor::{Device, Distribution, TensorData};

    /// [`rel_err_of`] of two tensors' data.
    fn rel_err(a: TensorData, b: TensorData) -> f32 {
        rel_err_of(
            &a.try_to_vec::<f32>().unwrap(),
            &b.try_to_vec::<f32>().unwrap(),
        )
    }

    /// Largest |a − b| over max(1, max |b|): a relative error on the tensor's scale.
    pub(super) fn rel_err_of(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        let scale = b.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        a.iter()
            .zip(b)
            .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
            / scale
    }

    /// The encoder's 3 × 3 layers with and without padding, the heads' 1 × 1
    /// maps, strides, odd sizes, a 5 × 5 filter, and two layers the Winograd
    /// kernels take.
    fn cases() -> Vec<ConvGeometry> {
        [
            (2, 2, 9, 9, 8, 3, 1, 1),
            (3, 8, 6, 6, 16, 3, 1, 0),
            (1, 4, 7, 5, 3, 3, 2, 1),
            (2, 3, 8, 8, 5, 3, 2, 0),
            (5, 24, 1, 1, 16, 1, 1, 0),
            (2, 4, 5, 6, 6, 1, 2, 1),
            (1, 2, 3, 3, 4, 3, 1, 0),
            (2, 3, 4, 4, 2, 5, 1, 2),
            (8, 16, 4, 4, 32, 3, 1, 1),
            (7, 4, 3, 3, 8, 1, 1, 0),
            // Large enough for Winograd (`winograd::applies`), padded and not.
            (2, 16, 16, 16, 32, 3, 1, 1),
            (1, 24, 19, 17, 16, 3, 1, 0),
        ]
        .map(|(batch, c_in, h, w, c_out, k, stride, pad)| ConvGeometry {
            batch,
            c_in,
            h,
            w,
            c_out,
            k,
            stride,
            pad,
        })
        .to_vec()
    }

    /// Forward and both gradients against burn's own convolution on Flex, for
    /// each case, through the autodiff device the agents train on; on the
    /// default pool and on one thread, which groups batch elements otherwise.
    #[test]
    fn matches_flex_convolution_and_its_gradients() {
        let wino = cases().iter().filter(|g| winograd::applies(g)).count();
        assert_eq!(wino, 2, "the Winograd cases no longer reach its kernels");
        check_against_flex();
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        one.install(check_against_flex);
    }

    fn check_against_flex() {
        let device = Device::flex().autodiff();
        for (i, g) in cases().into_iter().enumerate() {
            let (b, ci, h, w, co, k, s, p) =
                (g.batch, g.c_in, g.h, g.w, g.c_out, g.k, g.stride, g.pad);
            let normal = Distribution::Normal(0.0, 1.0);
            let x = Tensor::<4>::random([b, ci, h, w], normal, &device);
            let wt = Tensor::<4>::random([co, ci, k, k], normal, &device);
            let (ho, wo) = ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1);
            // A fixed, non-uniform output gradient, so every position counts.
            let probe = Tensor::<4>::random([b, co, ho, wo], normal, &device);
            let run = |ours: bool| {
                let (x, wt) = (x.clone().require_grad(), wt.clone().require_grad());
                let y = if ours {
                    conv2d(x.clone(), wt.clone(), None, s, p)
                } else {
                    flex_conv2d(x.clone(), wt.clone(), None, options(s, p))
                };
                let grads = (y.clone() * probe.clone()).sum().backward();
                (
                    y.into_data(),
                    x.grad(&grads).unwrap().into_data(),
                    wt.grad(&grads).unwrap().into_data(),
                )
            };
            let (ours, flex) = (run(true), run(false));
            assert_eq!(ours.0.shape(), flex.0.shape(), "case {i}: output shape");
            for (what, a, r) in [
                ("output", ours.0, flex.0),
                ("dx", ours.1, flex.1),
                ("dw", ours.2, flex.2),
            ] {
                let e = rel_err(a, r);
                assert!(e < 1e-5, "case {i} {g:?}: {what} differs by {e:e}");
            }
        }
    }

    /// Pooling and its gradient against burn's own on Flex: windows that
    /// tile the input, overlap, or leave a border; ties (ReLU's zeros) included.
    #[test]
    fn max_pool_matches_flex() {
        use burn::tensor::module::max_pool2d as flex_max_pool2d;
        use burn::tensor::ops::MaxPoolOptions;
        let device = Device::flex().autodiff();
        for (i, &(b, c, h, w, k, s)) in [
            (2, 3, 8, 8, 2, 2),
            (1, 2, 7, 5, 2, 2),
            (2, 2, 6, 7, 3, 2),
            (1, 4, 5, 5, 2, 1),
        ]
        .iter()
        .enumerate()
        {
            // Rounded, clipped values: many ties and zeros, as after a ReLU.
            let x = (Tensor::<4>::random([b, c, h, w], Distribution::Normal(0.0, 1.0), &device)
                * 2.0)
                .round()
                .clamp_min(0.0);
            let (ho, wo) = ((h - k) / s + 1, (w - k) / s + 1);
            let probe =
                Tensor::<4>::random([b, c, ho, wo], Distribution::Normal(0.0, 1.0), &device);
            let run = |ours: bool| {
                let x = x.clone().require_grad();
                let y = if ours {
                    max_pool2d(x.clone(), k, s)
                } else {
                    flex_max_pool2d(x.clone(), MaxPoolOptions::new([k; 2]).with_stride([s; 2]))
                };
                let grads = (y.clone() * probe.clone()).sum().backward();
                (y.into_data(), x.grad(&grads).unwrap().into_data())
            };
            let (ours, flex) = (run(true), run(false));
            assert_eq!(ours.0, flex.0, "case {i}: output");
            assert_eq!(ours.1, flex.1, "case {i}: gradient");
        }
    }

    /// The forward pass gives a batch element the same bits alone as in any
    /// batch (a policy acting on one observation acts as in a batch), on the
    /// default pool and on one thread.
    #[test]
    fn forward_is_batch_invariant() {
        let check = || {
            for g in cases() {
                let batch = 11;
                let g = ConvGeometry { batch, ..g };
                let n_in = g.c_in * g.h * g.w;
                let x: Vec<f32> = (0..batch * n_in)
                    .map(|i| ((i * 31 % 113) as f32 - 56.0) / 40.0)
                    .collect();
                let w: Vec<f32> = (0..g.c_out * g.c_in * g.k * g.k)
                    .map(|i| ((i * 17 % 89) as f32 - 44.0) / 60.0)
                    .collect();
                let all = cpu::conv2d(&x, &w, &g);
                let n_out = g.c_out * g.h_out() * g.w_out();
                for b in [0, 5, 10] {
                    let one = ConvGeometry { batch: 1, ..g };
                    let alone = cpu::conv2d(&x[b * n_in..][..n_in], &w, &one);
                    assert_eq!(alone, all[b * n_out..][..n_out], "{g:?}, element {b}");
                }
            }
        };
        check();
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        one.install(check);
    }

    /// The weight gradient sums its batch chunks in a fixed order: repeated
    /// calls give the same bits, and a one-thread pool gives the sequential sum.
    #[test]
    fn gradients_are_reproducible() {
        let g = ConvGeometry {
            batch: 6,
            c_in: 3,
            h: 7,
            w: 7,
            c_out: 4,
            k: 3,
            stride: 1,
            pad: 1,
        };
        let x: Vec<f32> = (0..6 * 3 * 49)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 25.0)
            .collect();
        let dy: Vec<f32> = (0..6 * 4 * 49)
            .map(|i| ((i * 53 % 97) as f32 - 48.0) / 24.0)
            .collect();
        let a = cpu::conv2d_weight_grad(&x, &dy, &g);
        assert_eq!(a, cpu::conv2d_weight_grad(&x, &dy, &g));
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let seq = one.install(|| cpu::conv2d_weight_grad(&x, &dy, &g));
        let err = a
            .iter()
            .zip(&seq)
            .fold(0.0f32, |m, (p, q)| m.max((p - q).abs()));
        assert!(err < 1e-4, "thread counts differ by {err}");
    }

    /// Shapes the kernels do not take (f64 here) fall back to burn's own.
    #[test]
    fn other_dtypes_fall_back_to_burn() {
        let device = Device::flex();
        let x = Tensor::<4>::ones([1, 2, 4, 4], &device).cast(DType::F64);
        let wt = Tensor::<4>::ones([3, 2, 3, 3], &device).cast(DType::F64);
        let y = conv2d(x, wt, None, 1, 1);
        assert_eq!(y.dims(), [1, 3, 4, 4]);
        // The centre sees all 2·9 ones, a corner 2·4.
        let v = y.cast(DType::F32).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!((v[5], v[0]), (18.0, 8.0));
    }
}
