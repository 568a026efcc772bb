//! The 2-D convolution and its two gradients, and max-pooling, on contiguous
//! `f32` slices (NCHW data, `[C_out, C_in, k, k]` filters); the convolution
//! as im2col + GEMM on the `gemm` crate, or, for the larger 3 × 3 layers, as
//! [`winograd`]'s F(2 × 2, 3 × 3).
//!
//! Why not Flex's own: Flex runs every convolution as a 3-D one through an
//! NHWC copy, writes each GEMM tile back transposed, and gets its weight
//! gradient from a convolution whose "kernel" is the output gradient — GEMMs
//! with 9 rows at batch 8. Here the filter is already the `[C_out, C_in·k²]`
//! matrix im2col's row order needs, the GEMM writes the output in place, and
//! the weight gradient is one `[C_out, HW] × [HW, C_in·k²]` product per group
//! of batch elements. Results agree with Flex's to float rounding (the tests in
//! `kernels` hold them to it), not bitwise: the sums run in another order.
//!
//! Work is split over the batch with rayon. The forward pass gives a batch
//! element the same bits whatever the batch size or thread count (see
//! [`conv2d`]); the backward passes group batch elements by thread count and
//! the weight gradient sums its per-chunk parts in chunk order, so a given
//! thread count gives the same bits.

use rayon::prelude::*;

use super::winograd;

/// Rows of one dense forward GEMM (see [`conv2d`]): a fixed shape, so a
/// row's result does not depend on the batch size.
const DENSE_ROWS: usize = 8;

/// The sizes of one convolution (square filter, same stride and padding on
/// both axes, no dilation, no groups: what `R2Conv` runs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Batch size.
    pub batch: usize,
    /// Input channels.
    pub c_in: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Output channels.
    pub c_out: usize,
    /// Filter side.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
}

impl ConvGeometry {
    /// A 3 × 3 stride-1 filter on `size` × `size` maps: the encoders' layers.
    pub fn square_3x3(batch: usize, c_in: usize, size: usize, c_out: usize, pad: usize) -> Self {
        Self {
            batch,
            c_in,
            h: size,
            w: size,
            c_out,
            k: 3,
            stride: 1,
            pad,
        }
    }

    /// Output height.
    pub fn h_out(&self) -> usize {
        (self.h + 2 * self.pad - self.k) / self.stride + 1
    }

    /// Output width.
    pub fn w_out(&self) -> usize {
        (self.w + 2 * self.pad - self.k) / self.stride + 1
    }

    /// Rows of the im2col matrix: `C_in·k²`.
    fn col_rows(&self) -> usize {
        self.c_in * self.k * self.k
    }

    fn hw_in(&self) -> usize {
        self.h * self.w
    }

    fn hw_out(&self) -> usize {
        self.h_out() * self.w_out()
    }

    /// A 1 × 1, stride-1, unpadded filter: the input is its own im2col.
    fn is_pointwise(&self) -> bool {
        self.k == 1 && self.stride == 1 && self.pad == 0
    }

    /// Batch elements one GEMM of a backward pass takes side by side (the
    /// forward pass keeps one per GEMM, see [`conv2d`]): enough output columns
    /// (≥ 256) that a GEMM on small maps runs near its rate and streams the
    /// filter once for all of them, but no fewer groups than threads where
    /// the batch allows, so that every thread has one.
    fn group_size(&self) -> usize {
        let wanted = 256usize.div_ceil(self.hw_out());
        let per_thread = self.batch.div_ceil(rayon::current_num_threads().max(1));
        wanted.min(per_thread).clamp(1, self.batch.max(1))
    }

    /// A pointwise filter on 1 × 1 maps (the heads' layers): a dense layer,
    /// GEMMs over many batch rows at once instead of one per batch element.
    fn is_dense(&self) -> bool {
        self.is_pointwise() && self.h == 1 && self.w == 1
    }

    /// The output columns `[lo, hi)` whose tap at filter column `kx` lands
    /// inside the input (the same rule serves rows).
    fn valid_range(&self, kx: usize, size_in: usize, size_out: usize) -> (usize, usize) {
        let (s, p) = (self.stride, self.pad);
        // o·s + kx − p ≥ 0  ⇔  o ≥ ⌈(p − kx)/s⌉
        let lo = if kx >= p { 0 } else { (p - kx).div_ceil(s) };
        // o·s + kx − p ≤ size_in − 1  ⇔  o ≤ ⌊(size_in − 1 + p − kx)/s⌋
        let hi = if size_in + p > kx {
            ((size_in - 1 + p - kx) / s + 1).min(size_out)
        } else {
            0
        };
        (lo.min(hi), hi)
    }

    /// [`valid_range`](Self::valid_range) of the output rows and columns for
    /// each filter row / column index `t`: `(rows, columns)` per `t`.
    fn tap_ranges(&self) -> Vec<((usize, usize), (usize, usize))> {
        let (h_out, w_out) = (self.h_out(), self.w_out());
        (0..self.k)
            .map(|t| {
                (
                    self.valid_range(t, self.h, h_out),
                    self.valid_range(t, self.w, w_out),
                )
            })
            .collect()
    }
}

/// `dst[m×n] (+)= a[m×k] · b[k×n]`, each operand given by its row and column
/// strides; `accumulate` adds to what `dst` holds.
///
/// # Safety
/// The pointers must address the whole operands under those strides, and
/// `dst` must not overlap `a` or `b`.
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    dst_rs: usize,
    accumulate: bool,
    a: *const f32,
    (a_rs, a_cs): (usize, usize),
    b: *const f32,
    (b_rs, b_cs): (usize, usize),
) {
    // Flex's own threshold: below it a parallel GEMM costs more than it saves.
    let parallelism = if m * n * k >= 192 * 192 * 192 {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the caller's contract.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            dst_rs as isize,
            accumulate,
            a,
            a_cs as isize,
            a_rs as isize,
            b,
            b_cs as isize,
            b_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// Fills the `H_out·W_out` columns of one batch element `x` `[C_in, H, W]`
/// in `col`, whose rows are `ld` apart: row `(c·k + ky)·k + kx` holds the
/// input under filter tap (c, ky, kx) at every output position, zero where
/// the tap falls in the padding.
fn im2col(x: &[f32], g: &ConvGeometry, col: &mut [f32], ld: usize) {
    let (w_out, hw_out, k, s) = (g.w_out(), g.hw_out(), g.k, g.stride);
    let ranges = g.tap_ranges();
    for (c, plane) in x.chunks_exact(g.hw_in()).enumerate() {
        for ky in 0..k {
            let (oy0, oy1) = ranges[ky].0;
            for kx in 0..k {
                let (ox0, ox1) = ranges[kx].1;
                let row = &mut col[((c * k + ky) * k + kx) * ld..][..hw_out];
                row[..oy0 * w_out].fill(0.0);
                row[oy1 * w_out..].fill(0.0);
                for oy in oy0..oy1 {
                    let dst = &mut row[oy * w_out..][..w_out];
                    let src = &plane[(oy * s + ky - g.pad) * g.w..][..g.w];
                    dst[..ox0].fill(0.0);
                    dst[ox1..].fill(0.0);
                    if s == 1 {
                        let ix0 = ox0 + kx - g.pad;
                        dst[ox0..ox1].copy_from_slice(&src[ix0..ix0 + (ox1 - ox0)]);
                    } else {
                        for (ox, d) in dst.iter_mut().enumerate().take(ox1).skip(ox0) {
                            *d = src[ox * s + kx - g.pad];
                        }
                    }
                }
            }
        }
    }
}

/// The adjoint of [`im2col`]: adds every entry of `col` (rows `ld` apart)
/// back onto the input position it was read from (`dx` must start zeroed).
fn col2im(col: &[f32], g: &ConvGeometry, dx: &mut [f32], ld: usize) {
    let (w_out, hw_out, k, s) = (g.w_out(), g.hw_out(), g.k, g.stride);
    let ranges = g.tap_ranges();
    for (c, plane) in dx.chunks_exact_mut(g.hw_in()).enumerate() {
        for ky in 0..k {
            let (oy0, oy1) = ranges[ky].0;
            for kx in 0..k {
                let (ox0, ox1) = ranges[kx].1;
                let row = &col[((c * k + ky) * k + kx) * ld..][..hw_out];
                for oy in oy0..oy1 {
                    let src = &row[oy * w_out..][..w_out];
                    let dst = &mut plane[(oy * s + ky - g.pad) * g.w..][..g.w];
                    if s == 1 {
                        let ix0 = ox0 + kx - g.pad;
                        for (d, v) in dst[ix0..ix0 + (ox1 - ox0)].iter_mut().zip(&src[ox0..ox1]) {
                            *d += v;
                        }
                    } else {
                        for (ox, v) in src.iter().enumerate().take(ox1).skip(ox0) {
                            dst[ox * s + kx - g.pad] += v;
                        }
                    }
                }
            }
        }
    }
}

/// `y = conv2d(x, weight)` without bias: `x` `[B, C_in, H, W]`, `weight`
/// `[C_out, C_in, k, k]`, returns `[B, C_out, H_out, W_out]`. The large
/// 3 × 3 layers run as Winograd's F(2 × 2, 3 × 3) ([`winograd::applies`]),
/// the rest as im2col + GEMM.
pub fn conv2d(x: &[f32], weight: &[f32], g: &ConvGeometry) -> Vec<f32> {
    check_lengths(g, x.len(), weight.len(), None);
    if winograd::applies(g) {
        winograd::conv2d(x, weight, g)
    } else {
        im2col_conv2d(x, weight, g)
    }
}

/// The gradient of [`conv2d`] with respect to `x`, from the output gradient
/// `dy` `[B, C_out, H_out, W_out]`: `[B, C_in, H, W]`.
pub fn conv2d_input_grad(weight: &[f32], dy: &[f32], g: &ConvGeometry) -> Vec<f32> {
    check_lengths(
        g,
        g.batch * g.c_in * g.hw_in(),
        weight.len(),
        Some(dy.len()),
    );
    if winograd::applies_to_input_grad(g) {
        winograd::conv2d_input_grad(weight, dy, g)
    } else {
        im2col_conv2d_input_grad(weight, dy, g)
    }
}

/// The gradient of [`conv2d`] with respect to `weight`, from the input `x`
/// and the output gradient `dy`: `[C_out, C_in, k, k]`.
pub fn conv2d_weight_grad(x: &[f32], dy: &[f32], g: &ConvGeometry) -> Vec<f32> {
    check_lengths(g, x.len(), g.c_out * g.col_rows(), Some(dy.len()));
    if winograd::applies(g) {
        winograd::conv2d_weight_grad(x, dy, g)
    } else {
        im2col_conv2d_weight_grad(x, dy, g)
    }
}

/// [`conv2d`] as im2col + GEMM, for every geometry.
pub fn im2col_conv2d(x: &[f32], weight: &[f32], g: &ConvGeometry) -> Vec<f32> {
    check_lengths(g, x.len(), weight.len(), None);
    let (rows, hw_out, plane_in) = (g.col_rows(), g.hw_out(), g.c_in * g.hw_in());
    // The forward pass is batch-invariant: a batch element's output does not
    // depend on how many others share the call (a policy acting on one
    // observation gives the bits it gives in a batch), so every GEMM here has
    // a shape fixed by the layer alone. The `gemm` crate picks its blocking,
    // hence its summation order, from the shape.
    if g.is_dense() {
        // y [B, C_out] = x [B, C_in] · weightᵀ, in blocks of DENSE_ROWS rows,
        // the last one padded.
        let mut y = vec![0.0; g.batch * g.c_out];
        let (mut x_pad, mut y_pad) = (Vec::new(), Vec::new());
        for (x_blk, y_blk) in x
            .chunks(DENSE_ROWS * g.c_in)
            .zip(y.chunks_mut(DENSE_ROWS * g.c_out))
        {
            let full = x_blk.len() == DENSE_ROWS * g.c_in;
            if !full {
                x_pad.clear();
                x_pad.extend_from_slice(x_blk);
                x_pad.resize(DENSE_ROWS * g.c_in, 0.0);
                y_pad.resize(DENSE_ROWS * g.c_out, 0.0);
            }
            let (src, dst) = if full {
                (x_blk.as_ptr(), y_blk.as_mut_ptr())
            } else {
                (x_pad.as_ptr(), y_pad.as_mut_ptr())
            };
            // SAFETY: the shapes in the comment, row-major, DENSE_ROWS rows.
            unsafe {
                matmul(
                    (DENSE_ROWS, g.c_out, g.c_in),
                    dst,
                    g.c_out,
                    false,
                    src,
                    (g.c_in, 1),
                    weight.as_ptr(),
                    (1, g.c_in),
                );
            }
            if !full {
                y_blk.copy_from_slice(&y_pad[..y_blk.len()]);
            }
        }
        return y;
    }
    let mut y = vec![0.0; g.batch * g.c_out * hw_out];
    y.par_chunks_mut(g.c_out * hw_out)
        .zip(x.par_chunks(plane_in))
        .for_each_init(Vec::new, |col_buf, (y_b, x_b)| {
            let col = columns(x_b, g, col_buf);
            // SAFETY: y_b is [C_out, HW_out], weight [C_out, rows], col [rows, HW_out].
            unsafe {
                matmul(
                    (g.c_out, hw_out, rows),
                    y_b.as_mut_ptr(),
                    hw_out,
                    false,
                    weight.as_ptr(),
                    (rows, 1),
                    col.as_ptr(),
                    (hw_out, 1),
                );
            }
        });
    y
}

/// [`conv2d_input_grad`] as GEMM + col2im, for every geometry.
pub fn im2col_conv2d_input_grad(weight: &[f32], dy: &[f32], g: &ConvGeometry) -> Vec<f32> {
    check_lengths(
        g,
        g.batch * g.c_in * g.hw_in(),
        weight.len(),
        Some(dy.len()),
    );
    let (rows, hw_out) = (g.col_rows(), g.hw_out());
    if g.is_dense() {
        // dx [B, C_in] = dy [B, C_out] · weight
        let mut dx = vec![0.0; g.batch * g.c_in];
        // SAFETY: the shapes in the comment, row-major.
        unsafe {
            matmul(
                (g.batch, g.c_in, g.c_out),
                dx.as_mut_ptr(),
                g.c_in,
                false,
                dy.as_ptr(),
                (g.c_out, 1),
                weight.as_ptr(),
                (g.c_in, 1),
            );
        }
        return dx;
    }
    let (group, plane_in) = (g.group_size(), g.c_in * g.hw_in());
    let mut dx = vec![0.0; g.batch * plane_in];
    dx.par_chunks_mut(group * plane_in)
        .zip(dy.par_chunks(group * g.c_out * hw_out))
        .for_each_init(
            || (Vec::new(), Vec::new()),
            |(dy_buf, col_buf), (dx_g, dy_g)| {
                let n = dx_g.len() / plane_in * hw_out;
                let dy_g = group_rows(dy_g, g.c_out, hw_out, dy_buf);
                // One pointwise element: the GEMM writes the gradient in place.
                let direct = g.is_pointwise() && n == hw_out;
                if !direct {
                    col_buf.resize(rows * n, 0.0);
                }
                let dst = if direct {
                    dx_g.as_mut_ptr()
                } else {
                    col_buf.as_mut_ptr()
                };
                // SAFETY: dst is [rows, n], weightᵀ [rows, C_out] read through
                // strides, dy_g [C_out, n].
                unsafe {
                    matmul(
                        (rows, n, g.c_out),
                        dst,
                        n,
                        false,
                        weight.as_ptr(),
                        (1, rows),
                        dy_g.as_ptr(),
                        (n, 1),
                    );
                }
                if !direct {
                    for (b, dx_b) in dx_g.chunks_exact_mut(plane_in).enumerate() {
                        col2im(&col_buf[b * hw_out..], g, dx_b, n);
                    }
                }
            },
        );
    dx
}

/// [`conv2d_weight_grad`] as im2col + GEMM, for every geometry.
pub fn im2col_conv2d_weight_grad(x: &[f32], dy: &[f32], g: &ConvGeometry) -> Vec<f32> {
    check_lengths(g, x.len(), g.c_out * g.col_rows(), Some(dy.len()));
    let (rows, hw_out) = (g.col_rows(), g.hw_out());
    if g.is_dense() {
        // dw [C_out, C_in] = dyᵀ [C_out, B] · x [B, C_in]
        let mut dw = vec![0.0; g.c_out * g.c_in];
        // SAFETY: the shapes in the comment, row-major.
        unsafe {
            matmul(
                (g.c_out, g.c_in, g.batch),
                dw.as_mut_ptr(),
                g.c_in,
                false,
                dy.as_ptr(),
                (1, g.c_out),
                x.as_ptr(),
                (g.c_in, 1),
            );
        }
        return dw;
    }
    let (size, group) = (g.c_out * rows, g.group_size());
    let (plane_in, plane_out) = (g.c_in * g.hw_in(), g.c_out * hw_out);
    sum_over_batch_chunks(g.batch, size, |first, end| {
        let mut dw = vec![0.0; size];
        let (mut col_buf, mut dy_buf) = (Vec::new(), Vec::new());
        for lo in (first..end).step_by(group) {
            let hi = (lo + group).min(end);
            let col = columns(&x[lo * plane_in..hi * plane_in], g, &mut col_buf);
            let dy_g = group_rows(
                &dy[lo * plane_out..hi * plane_out],
                g.c_out,
                hw_out,
                &mut dy_buf,
            );
            let n = (hi - lo) * hw_out;
            // SAFETY: dw [C_out, rows], dy_g [C_out, n], colᵀ [n, rows]
            // read through strides.
            unsafe {
                matmul(
                    (g.c_out, rows, n),
                    dw.as_mut_ptr(),
                    rows,
                    lo > first,
                    dy_g.as_ptr(),
                    (n, 1),
                    col.as_ptr(),
                    (1, n),
                );
            }
        }
        dw
    })
}

/// `Σ part(first, end)` over chunks `[first, end)` of a batch of `batch`,
/// each a `size`-long partial sum computed in parallel, added in chunk
/// order. Chunks are one per thread, so the same thread count gives the same
/// chunks, hence the same bits.
pub(super) fn sum_over_batch_chunks(
    batch: usize,
    size: usize,
    part: impl Fn(usize, usize) -> Vec<f32> + Sync,
) -> Vec<f32> {
    let chunks = rayon::current_num_threads().clamp(1, batch.max(1));
    let per_chunk = batch.div_ceil(chunks).max(1);
    let partials: Vec<Vec<f32>> = (0..batch.div_ceil(per_chunk))
        .into_par_iter()
        .map(|chunk| part(chunk * per_chunk, ((chunk + 1) * per_chunk).min(batch)))
        .collect();
    let mut parts = partials.into_iter();
    let mut sum = parts.next().unwrap_or_else(|| vec![0.0; size]);
    for part in parts {
        for (d, p) in sum.iter_mut().zip(&part) {
            *d += p;
        }
    }
    sum
}

/// The im2col matrix `[rows, n·H_out·W_out]` of the `n` batch elements in
/// `x_g`, side by side, built in `buf`; a single element under a pointwise
/// filter is its own.
fn columns<'a>(x_g: &'a [f32], g: &ConvGeometry, buf: &'a mut Vec<f32>) -> &'a [f32] {
    let plane_in = g.c_in * g.hw_in();
    let n = x_g.len() / plane_in * g.hw_out();
    if g.is_pointwise() && n == g.hw_out() {
        return x_g;
    }
    buf.resize(g.col_rows() * n, 0.0);
    for (b, x_b) in x_g.chunks_exact(plane_in).enumerate() {
        im2col(x_b, g, &mut buf[b * g.hw_out()..], n);
    }
    buf
}

/// `[n, c, hw]` batch-major data as `[c, n·hw]` (the elements side by side),
/// built in `buf`; a single element is already that.
fn group_rows<'a>(src: &'a [f32], c: usize, hw: usize, buf: &'a mut Vec<f32>) -> &'a [f32] {
    let n = src.len() / (c * hw);
    if n == 1 {
        return src;
    }
    buf.resize(src.len(), 0.0);
    for (b, src_b) in src.chunks_exact(c * hw).enumerate() {
        for (ch, row) in src_b.chunks_exact(hw).enumerate() {
            buf[(ch * n + b) * hw..][..hw].copy_from_slice(row);
        }
    }
    buf
}

/// Panics on slices that do not match `g` (the callers checked shapes; a
/// mismatch here is a bug, and unchecked lengths would be unsound).
pub(super) fn check_lengths(g: &ConvGeometry, x: usize, weight: usize, dy: Option<usize>) {
    assert!(
        g.k >= 1 && g.stride >= 1 && g.h + 2 * g.pad >= g.k && g.w + 2 * g.pad >= g.k,
        "impossible convolution {g:?}"
    );
    assert_eq!(x, g.batch * g.c_in * g.hw_in(), "input length for {g:?}");
    assert_eq!(weight, g.c_out * g.col_rows(), "filter length for {g:?}");
    if let Some(dy) = dy {
        assert_eq!(
            dy,
            g.batch * g.c_out * g.hw_out(),
            "output-gradient length for {g:?}"
        );
    }
}

/// The sizes of one max-pooling (square window, same stride on both axes,
/// no padding: what `PointwiseMaxPool` runs by default).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PoolGeometry {
    /// Batch size × channels: the planes pooled independently.
    pub planes: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Window side.
    pub k: usize,
    /// Stride.
    pub stride: usize,
}

impl PoolGeometry {
    /// Output height (floor, as burn's `ceil_mode = false`).
    pub fn h_out(&self) -> usize {
        (self.h - self.k) / self.stride + 1
    }

    /// Output width.
    pub fn w_out(&self) -> usize {
        (self.w - self.k) / self.stride + 1
    }
}

/// Max over each window and, beside it, the position of that maximum in its
/// plane (`y·W + x`). Ties and NaN go as in Flex: the first of equal values
/// in row-major window order wins, a NaN always wins, so the gradients route
/// to the same inputs as Flex's.
pub fn max_pool2d(x: &[f32], g: &PoolGeometry) -> (Vec<f32>, Vec<i64>) {
    assert!(
        g.k >= 1 && g.stride >= 1 && g.h >= g.k && g.w >= g.k,
        "impossible pooling {g:?}"
    );
    assert_eq!(x.len(), g.planes * g.h * g.w, "input length for {g:?}");
    let (h_out, w_out) = (g.h_out(), g.w_out());
    let n_out = h_out * w_out;
    let mut y = vec![0.0f32; g.planes * n_out];
    let mut idx = vec![0i64; g.planes * n_out];
    y.par_chunks_mut(n_out)
        .zip(idx.par_chunks_mut(n_out))
        .zip(x.par_chunks(g.h * g.w))
        .for_each(|((y_p, idx_p), x_p)| {
            for oy in 0..h_out {
                let y_row = &mut y_p[oy * w_out..][..w_out];
                let idx_row = &mut idx_p[oy * w_out..][..w_out];
                if g.k == 2 && g.stride == 2 {
                    // The encoders' pooling: two input rows, pairs of columns.
                    let top = 2 * oy * g.w;
                    let (r0, r1) = (&x_p[top..][..2 * w_out], &x_p[top + g.w..][..2 * w_out]);
                    let pairs = r0.chunks_exact(2).zip(r1.chunks_exact(2));
                    for (ox, ((y, at), (a, b))) in
                        y_row.iter_mut().zip(idx_row).zip(pairs).enumerate()
                    {
                        let i = top + 2 * ox;
                        let (mut best, mut arg) = (a[0], i);
                        for (v, j) in [(a[1], i + 1), (b[0], i + g.w), (b[1], i + g.w + 1)] {
                            if v > best || v.is_nan() {
                                (best, arg) = (v, j);
                            }
                        }
                        (*y, *at) = (best, arg as i64);
                    }
                    continue;
                }
                for (ox, (y, at)) in y_row.iter_mut().zip(idx_row).enumerate() {
                    let mut arg = (oy * g.stride) * g.w + ox * g.stride;
                    let mut best = x_p[arg];
                    for ky in 0..g.k {
                        let row = (oy * g.stride + ky) * g.w + ox * g.stride;
                        for (kx, &v) in x_p[row..row + g.k].iter().enumerate() {
                            if v > best || v.is_nan() {
                                (best, arg) = (v, row + kx);
                            }
                        }
                    }
                    (*y, *at) = (best, arg as i64);
                }
            }
        });
    (y, idx)
}

/// The gradient of [`max_pool2d`]: each output gradient added to the input
/// position its maximum came from.
pub fn max_pool2d_grad(dy: &[f32], idx: &[i64], g: &PoolGeometry) -> Vec<f32> {
    let n_out = g.h_out() * g.w_out();
    assert_eq!(
        dy.len(),
        g.planes * n_out,
        "output-gradient length for {g:?}"
    );
    assert_eq!(idx.len(), dy.len(), "index length for {g:?}");
    let mut dx = vec![0.0f32; g.planes * g.h * g.w];
    dx.par_chunks_mut(g.h * g.w)
        .zip(dy.par_chunks(n_out).zip(idx.par_chunks(n_out)))
        .for_each(|(dx_p, (dy_p, idx_p))| {
            for (d, &i) in dy_p.iter().zip(idx_p) {
                dx_p[i as usize] += d;
            }
        });
    dx
}
