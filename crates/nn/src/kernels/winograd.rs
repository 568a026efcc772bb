//! The 3 × 3, stride-1 convolution as Winograd's F(2 × 2, 3 × 3) (Lavin &
//! Gray, 2016), forward and both gradients, for the encoders' larger layers.
//!
//! Why: at 128 px the encoder's 64 × 64 and 32 × 32 layers are GEMM-bound
//! at the CPU's rate, so only fewer multiplications make them faster. Each
//! 2 × 2 block of outputs ("tile") is `Aᵀ [(G g Gᵀ) ⊙ (Bᵀ d B)] A` of its
//! 4 × 4 input patch `d`: 16 products per channel pair for 4 outputs instead
//! of 36, so the products become 16 GEMMs `[C_out, C_in] · [C_in, tiles]`,
//! one per entry ξ of the 4 × 4 transform domain, with 2.25× fewer
//! multiply-adds than im2col's one. The transforms cost additions only but
//! are memory traffic, so [`applies`] takes only layers whose GEMMs are big
//! enough to amortise them: at the paper preset the 64 × 64 to 16 × 16
//! layers, at the cpu preset the 32 × 32 and 16 × 16 ones from 16 channels
//! in.
//!
//! The input gradient is the same transform applied to the output gradient
//! with the filter flipped and transposed; the weight gradient is the
//! adjoint, `Gᵀ [Σ_tiles (A dY Aᵀ) ⊙ (Bᵀ d B)] G`, one GEMM per ξ summed over
//! the tiles of every batch element. Results agree with the im2col kernels
//! to float rounding (the transforms' entries are 0, ±1 and ±½).
//!
//! The forward pass stays batch-invariant (one set of GEMMs per batch
//! element, their shapes fixed by the layer); the weight gradient sums per
//! chunk of the batch, the chunks in order, as [`super::cpu`] does.

use rayon::prelude::*;

use super::cpu::{ConvGeometry, check_lengths, matmul, sum_over_batch_chunks};

/// Entries of the transform domain: a 4 × 4 tile.
const XI: usize = 16;

/// The fewest input / output channels the transform pays for: below, the
/// GEMMs' inner dimension is too short for their rate to cover the
/// transforms (the encoders' first layer reads 2 channels; at the cpu
/// preset, 8 → 16 channels on 32 × 32 maps runs faster as im2col).
const MIN_CHANNELS: usize = 16;

/// The fewest tiles per batch element: each ξ's GEMM has this many columns,
/// and the transformed filter (16/9 of the filter) is streamed once per
/// element and ξ, which smaller maps do not amortise. At batch 8 on two
/// threads (`equirl bench nn`'s layer table), the paper encoder's 16 × 16
/// layer (64 tiles) runs 1.5–1.8× faster than im2col in the forward pass and
/// the input gradient, its 8 × 8 layers 1.2–3× slower.
const MIN_TILES: usize = 64;

/// Whether F(2 × 2, 3 × 3) computes `g` at all: a 3 × 3 stride-1 filter
/// with padding at most 2 (so that [`transposed`] has one).
fn is_f2x2_3x3(g: &ConvGeometry) -> bool {
    g.k == 3 && g.stride == 1 && g.pad <= 2
}

/// Panics unless [`is_f2x2_3x3`] holds.
fn assert_f2x2_3x3(g: &ConvGeometry) {
    assert!(is_f2x2_3x3(g), "not F(2×2, 3×3): {g:?}");
}

/// Whether a convolution runs here: one [`is_f2x2_3x3`] takes, with channels
/// and map large enough (see the constants).
pub fn applies(g: &ConvGeometry) -> bool {
    is_f2x2_3x3(g) && g.c_in >= MIN_CHANNELS && g.c_out >= MIN_CHANNELS && tiles(g).2 >= MIN_TILES
}

/// Whether the input gradient of `g` runs here (it is the forward pass of
/// [`transposed`]`(g)`).
pub fn applies_to_input_grad(g: &ConvGeometry) -> bool {
    is_f2x2_3x3(g) && applies(&transposed(g))
}

/// Tile rows, tile columns and tiles of one batch element's output.
fn tiles(g: &ConvGeometry) -> (usize, usize, usize) {
    let (th, tw) = (g.h_out().div_ceil(2), g.w_out().div_ceil(2));
    (th, tw, th * tw)
}

/// The convolution whose forward pass is the input gradient of `g`: over
/// the output map, `C_out` channels in, `C_in` out, padding `2 − pad`.
fn transposed(g: &ConvGeometry) -> ConvGeometry {
    ConvGeometry {
        batch: g.batch,
        c_in: g.c_out,
        h: g.h_out(),
        w: g.w_out(),
        c_out: g.c_in,
        k: 3,
        stride: 1,
        pad: 2 - g.pad,
    }
}

/// `G v` for one 3-vector `v`: `G` is the 4 × 3 filter transform.
fn g_times(a: f32, b: f32, c: f32) -> [f32; 4] {
    [a, 0.5 * (a + b + c), 0.5 * (a - b + c), c]
}

/// `Gᵀ v` for one 4-vector `v`, the adjoint of [`g_times`].
fn gt_times(a: f32, b: f32, c: f32, d: f32) -> [f32; 3] {
    [a + 0.5 * (b + c), 0.5 * (b - c), 0.5 * (b + c) + d]
}

/// `G g Gᵀ` of every 3 × 3 filter, as `[ξ][C_out][C_in]`.
fn filter_transform(weight: &[f32], c_out: usize, c_in: usize) -> Vec<f32> {
    let pairs = c_out * c_in;
    let mut u = vec![0.0; XI * pairs];
    for (pair, g) in weight.chunks_exact(9).enumerate() {
        // cols[j] = column j of G g.
        let cols: [[f32; 4]; 3] = std::array::from_fn(|j| g_times(g[j], g[3 + j], g[6 + j]));
        for i in 0..4 {
            for (j, v) in g_times(cols[0][i], cols[1][i], cols[2][i])
                .into_iter()
                .enumerate()
            {
                u[(i * 4 + j) * pairs + pair] = v;
            }
        }
    }
    u
}

/// The adjoint of [`filter_transform`]: `Gᵀ dU G` back to `[C_out, C_in, 3, 3]`.
fn filter_transform_adjoint(du: &[f32], c_out: usize, c_in: usize) -> Vec<f32> {
    let pairs = c_out * c_in;
    let mut dw = vec![0.0; pairs * 9];
    for (pair, dg) in dw.chunks_exact_mut(9).enumerate() {
        let at = |i: usize, j: usize| du[(i * 4 + j) * pairs + pair];
        // cols[j] = column j of Gᵀ dU.
        let cols: [[f32; 3]; 4] =
            std::array::from_fn(|j| gt_times(at(0, j), at(1, j), at(2, j), at(3, j)));
        for (i, row) in dg.chunks_exact_mut(3).enumerate() {
            row.copy_from_slice(&gt_times(cols[0][i], cols[1][i], cols[2][i], cols[3][i]));
        }
    }
    dw
}

/// The `len`-long runs at `base`, `base + stride`, `base + 2·stride` and
/// `base + 3·stride` of `v`: one tile row's entries at four consecutive ξ.
fn four_rows(v: &mut [f32], base: usize, stride: usize, len: usize) -> [&mut [f32]; 4] {
    let (r0, rest) = v[base..].split_at_mut(stride);
    let (r1, rest) = rest.split_at_mut(stride);
    let (r2, r3) = rest.split_at_mut(stride);
    [
        &mut r0[..len],
        &mut r1[..len],
        &mut r2[..len],
        &mut r3[..len],
    ]
}

/// `Bᵀ d B` of every input patch of one batch element `x` `[C_in, H, W]`,
/// into `v` `[ξ][C_in][tiles]`; the patch of tile (ty, tx) starts at input
/// (2ty − pad, 2tx − pad), zero outside the input.
///
/// A row of tiles at a time: the four input rows it reads, zero-padded, are
/// combined whole (`Bᵀ d`, vectorisable), then each combined row gives four
/// contiguous runs of `v` (`· B`).
fn input_transform(x: &[f32], g: &ConvGeometry, v: &mut [f32]) {
    let (th, tw, t_n) = tiles(g);
    let stride_xi = g.c_in * t_n;
    // Padded row width: tile tx reads columns 2tx .. 2tx + 4.
    let wp = 2 * tw + 2;
    let mut rows = vec![0.0f32; 4 * wp];
    let mut r = vec![0.0f32; 4 * wp];
    for (c, plane) in x.chunks_exact(g.h * g.w).enumerate() {
        for ty in 0..th {
            for (i, row) in rows.chunks_exact_mut(wp).enumerate() {
                row.fill(0.0);
                let y = (2 * ty + i) as isize - g.pad as isize;
                if (0..g.h as isize).contains(&y) {
                    let src = &plane[y as usize * g.w..][..g.w];
                    let n = g.w.min(wp - g.pad);
                    row[g.pad..g.pad + n].copy_from_slice(&src[..n]);
                }
            }
            let (d0, rest) = rows.split_at(wp);
            let (d1, rest) = rest.split_at(wp);
            let (d2, d3) = rest.split_at(wp);
            let (r0, rest) = r.split_at_mut(wp);
            let (r1, rest) = rest.split_at_mut(wp);
            let (r2, r3) = rest.split_at_mut(wp);
            for k in 0..wp {
                r0[k] = d0[k] - d2[k];
                r1[k] = d1[k] + d2[k];
                r2[k] = d2[k] - d1[k];
                r3[k] = d1[k] - d3[k];
            }
            let at = c * t_n + ty * tw;
            for (i, ri) in r.chunks_exact(wp).enumerate() {
                let [o0, o1, o2, o3] = four_rows(v, i * 4 * stride_xi + at, stride_xi, tw);
                for tx in 0..tw {
                    let (a, b, cc, d) =
                        (ri[2 * tx], ri[2 * tx + 1], ri[2 * tx + 2], ri[2 * tx + 3]);
                    o0[tx] = a - cc;
                    o1[tx] = b + cc;
                    o2[tx] = cc - b;
                    o3[tx] = b - d;
                }
            }
        }
    }
}

/// `Aᵀ m A` of every tile of `m` `[ξ][C_out][tiles]` into one batch
/// element's output `y` `[C_out, H_out, W_out]`, cropped at odd edges; a
/// row of tiles at a time, as [`input_transform`].
fn output_transform(m: &[f32], g: &ConvGeometry, y: &mut [f32]) {
    let (th, tw, t_n) = tiles(g);
    let (h_out, w_out) = (g.h_out(), g.w_out());
    let stride_xi = g.c_out * t_n;
    let mut s = vec![0.0f32; 8 * tw];
    let mut out = vec![0.0f32; 2 * tw];
    for (c, plane) in y.chunks_exact_mut(h_out * w_out).enumerate() {
        for ty in 0..th {
            let at = c * t_n + ty * tw;
            let e = |i: usize, j: usize| &m[(i * 4 + j) * stride_xi + at..][..tw];
            // Rows: Aᵀ m, as s[i][j] runs over the tile row.
            for j in 0..4 {
                let (m0, m1, m2, m3) = (e(0, j), e(1, j), e(2, j), e(3, j));
                let (s0, s1) = s.split_at_mut(4 * tw);
                let (s0, s1) = (&mut s0[j * tw..][..tw], &mut s1[j * tw..][..tw]);
                for tx in 0..tw {
                    s0[tx] = m0[tx] + m1[tx] + m2[tx];
                    s1[tx] = m1[tx] - m2[tx] - m3[tx];
                }
            }
            // Columns: (Aᵀ m) A, one output row per i.
            for i in 0..2 {
                let oy = 2 * ty + i;
                if oy >= h_out {
                    continue;
                }
                let si = &s[i * 4 * tw..][..4 * tw];
                let (a, rest) = si.split_at(tw);
                let (b, rest) = rest.split_at(tw);
                let (cc, d) = rest.split_at(tw);
                for tx in 0..tw {
                    out[2 * tx] = a[tx] + b[tx] + cc[tx];
                    out[2 * tx + 1] = b[tx] - cc[tx] - d[tx];
                }
                plane[oy * w_out..][..w_out].copy_from_slice(&out[..w_out]);
            }
        }
    }
}

/// `A e Aᵀ` of every 2 × 2 tile of one batch element's output gradient `dy`
/// `[C_out, H_out, W_out]` (zero past odd edges), into `w_t` `[ξ][C_out][tiles]`:
/// the adjoint of [`output_transform`], a row of tiles at a time.
fn output_grad_transform(dy: &[f32], g: &ConvGeometry, w_t: &mut [f32]) {
    let (th, tw, t_n) = tiles(g);
    let (h_out, w_out) = (g.h_out(), g.w_out());
    let stride_xi = g.c_out * t_n;
    let wp = 2 * tw;
    let mut e = vec![0.0f32; 2 * wp];
    let mut q = vec![0.0f32; 4 * wp];
    for (c, plane) in dy.chunks_exact(h_out * w_out).enumerate() {
        for ty in 0..th {
            for (i, row) in e.chunks_exact_mut(wp).enumerate() {
                row.fill(0.0);
                let oy = 2 * ty + i;
                if oy < h_out {
                    row[..w_out].copy_from_slice(&plane[oy * w_out..][..w_out]);
                }
            }
            // Rows: A e.
            let (e0, e1) = e.split_at(wp);
            let (q0, rest) = q.split_at_mut(wp);
            let (q1, rest) = rest.split_at_mut(wp);
            let (q2, q3) = rest.split_at_mut(wp);
            for k in 0..wp {
                q0[k] = e0[k];
                q1[k] = e0[k] + e1[k];
                q2[k] = e0[k] - e1[k];
                q3[k] = -e1[k];
            }
            // Columns: (A e) Aᵀ.
            let at = c * t_n + ty * tw;
            for (i, qi) in q.chunks_exact(wp).enumerate() {
                let [o0, o1, o2, o3] = four_rows(w_t, i * 4 * stride_xi + at, stride_xi, tw);
                for tx in 0..tw {
                    let (a, b) = (qi[2 * tx], qi[2 * tx + 1]);
                    o0[tx] = a;
                    o1[tx] = a + b;
                    o2[tx] = a - b;
                    o3[tx] = -b;
                }
            }
        }
    }
}

/// `y = conv2d(x, weight)` for any 3 × 3 stride-1 geometry with padding ≤ 2
/// ([`super::cpu::conv2d`] calls it where [`applies`] holds).
pub fn conv2d(x: &[f32], weight: &[f32], g: &ConvGeometry) -> Vec<f32> {
    assert_f2x2_3x3(g);
    check_lengths(g, x.len(), weight.len(), None);
    let u = filter_transform(weight, g.c_out, g.c_in);
    let (_, _, t_n) = tiles(g);
    let (plane_in, plane_out) = (g.c_in * g.h * g.w, g.c_out * g.h_out() * g.w_out());
    let mut y = vec![0.0; g.batch * plane_out];
    y.par_chunks_mut(plane_out)
        .zip(x.par_chunks(plane_in))
        .for_each_init(
            || (vec![0.0; XI * g.c_in * t_n], vec![0.0; XI * g.c_out * t_n]),
            |(v, m), (y_b, x_b)| {
                input_transform(x_b, g, v);
                for xi in 0..XI {
                    // SAFETY: m[ξ] is [C_out, tiles], u[ξ] [C_out, C_in], v[ξ] [C_in, tiles].
                    unsafe {
                        matmul(
                            (g.c_out, t_n, g.c_in),
                            m[xi * g.c_out * t_n..].as_mut_ptr(),
                            t_n,
                            false,
                            u[xi * g.c_out * g.c_in..].as_ptr(),
                            (g.c_in, 1),
                            v[xi * g.c_in * t_n..].as_ptr(),
                            (t_n, 1),
                        );
                    }
                }
                output_transform(m, g, y_b);
            },
        );
    y
}

/// The gradient of [`conv2d`] with respect to `x`: the forward pass of the
/// [`transposed`] geometry on `dy`, under the filter flipped in both axes
/// with its channel axes swapped.
pub fn conv2d_input_grad(weight: &[f32], dy: &[f32], g: &ConvGeometry) -> Vec<f32> {
    assert_f2x2_3x3(g);
    check_lengths(
        g,
        g.batch * g.c_in * g.h * g.w,
        weight.len(),
        Some(dy.len()),
    );
    let mut flipped = vec![0.0; weight.len()];
    for co in 0..g.c_out {
        for ci in 0..g.c_in {
            let src = &weight[(co * g.c_in + ci) * 9..][..9];
            let dst = &mut flipped[(ci * g.c_out + co) * 9..][..9];
            for (d, s) in dst.iter_mut().zip(src.iter().rev()) {
                *d = *s;
            }
        }
    }
    conv2d(dy, &flipped, &transposed(g))
}

/// The gradient of [`conv2d`] with respect to `weight`: `[C_out, C_in, 3, 3]`.
pub fn conv2d_weight_grad(x: &[f32], dy: &[f32], g: &ConvGeometry) -> Vec<f32> {
    assert_f2x2_3x3(g);
    check_lengths(g, x.len(), g.c_out * g.c_in * 9, Some(dy.len()));
    let (_, _, t_n) = tiles(g);
    let (plane_in, plane_out) = (g.c_in * g.h * g.w, g.c_out * g.h_out() * g.w_out());
    let size = XI * g.c_out * g.c_in;
    // One partial sum per chunk of the batch, the chunks in order.
    let du = sum_over_batch_chunks(g.batch, size, |first, end| {
        let mut du = vec![0.0; size];
        let mut v = vec![0.0; XI * g.c_in * t_n];
        let mut w_t = vec![0.0; XI * g.c_out * t_n];
        for b in first..end {
            input_transform(&x[b * plane_in..][..plane_in], g, &mut v);
            output_grad_transform(&dy[b * plane_out..][..plane_out], g, &mut w_t);
            for xi in 0..XI {
                // SAFETY: du[ξ] is [C_out, C_in], w_t[ξ] [C_out, tiles],
                // v[ξ]ᵀ [tiles, C_in] read through strides.
                unsafe {
                    matmul(
                        (g.c_out, g.c_in, t_n),
                        du[xi * g.c_out * g.c_in..].as_mut_ptr(),
                        g.c_in,
                        b > first,
                        w_t[xi * g.c_out * t_n..].as_ptr(),
                        (t_n, 1),
                        v[xi * g.c_in * t_n..].as_ptr(),
                        (1, t_n),
                    );
                }
            }
        }
        du
    });
    filter_transform_adjoint(&du, g.c_out, g.c_in)
}

#[cfg(test)]
mod tests {
    use super::super::cpu;
    use super::super::tests::rel_err_of as rel_err;
    use super::*;

    fn data(n: usize, mul: usize, modulo: usize) -> Vec<f32> {
        (0..n)
            .map(|i| ((i * mul % modulo) as f32 - modulo as f32 / 2.0) / (modulo as f32 / 3.0))
            .collect()
    }

    /// Forward and both gradients against the im2col kernels on small
    /// geometries (the thresholds of [`applies`] do not bind here): both
    /// paddings, even and odd output sizes, non-square maps.
    #[test]
    fn matches_im2col_kernels() {
        for (batch, c_in, h, w, c_out, pad) in [
            (2, 3, 8, 8, 4, 1),
            (1, 2, 7, 9, 3, 1),
            (3, 4, 6, 6, 5, 0),
            (2, 3, 9, 7, 2, 0),
            (1, 5, 3, 3, 6, 0),
            (1, 1, 1, 2, 1, 1),
            (2, 2, 5, 4, 3, 2),
        ] {
            let g = ConvGeometry {
                batch,
                c_in,
                h,
                w,
                c_out,
                k: 3,
                stride: 1,
                pad,
            };
            let x = data(batch * c_in * h * w, 31, 113);
            let wt = data(c_out * c_in * 9, 17, 89);
            let dy = data(batch * c_out * g.h_out() * g.w_out(), 53, 97);
            for (what, ours, reference) in [
                (
                    "output",
                    conv2d(&x, &wt, &g),
                    cpu::im2col_conv2d(&x, &wt, &g),
                ),
                (
                    "dx",
                    conv2d_input_grad(&wt, &dy, &g),
                    cpu::im2col_conv2d_input_grad(&wt, &dy, &g),
                ),
                (
                    "dw",
                    conv2d_weight_grad(&x, &dy, &g),
                    cpu::im2col_conv2d_weight_grad(&x, &dy, &g),
                ),
            ] {
                let e = rel_err(&ours, &reference);
                assert!(e < 1e-5, "{g:?}: {what} differs by {e:e}");
            }
        }
    }

    /// The paper preset's 64 × 64, 32 × 32 and 16 × 16 layers run here, and
    /// the cpu preset's from 16 channels in; the 8 × 8 ones and the 2- and
    /// 8-channel inputs do not.
    #[test]
    fn applies_to_the_large_layers_only() {
        let layer = |c_in, size, c_out| ConvGeometry::square_3x3(8, c_in, size, c_out, 1);
        assert!(applies(&layer(64, 64, 128)));
        assert!(applies(&layer(128, 32, 256)));
        assert!(applies(&layer(256, 16, 512)));
        assert!(applies(&layer(16, 32, 32)));
        assert!(applies_to_input_grad(&layer(64, 64, 128)));
        assert!(!applies(&layer(2, 128, 64)));
        assert!(!applies(&layer(8, 32, 16)));
        assert!(!applies(&layer(512, 8, 1024)));
        assert!(!applies(&layer(64, 8, 128)));
        assert!(!applies(&ConvGeometry {
            stride: 2,
            ..layer(64, 64, 128)
        }));
    }
}
