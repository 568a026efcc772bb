//! The steerable kernel basis: a fixed set of filters spanning exactly the
//! equivariant kernels between two representations that e2cnn's defaults
//! span, sampled on the k × k pixel grid.
//!
//! A kernel K: ℝ² → ℝ^{c_out × c_in} is equivariant when
//! K(g·x) = ρ_out(g) K(x) ρ_in(g)⁻¹. Writing ρ = Q (⊕ψ) Q⁻¹, the solutions are
//! Q_out · (blocks per irrep pair) · Q_in⁻¹, and each irrep-pair block is a
//! product of a Gaussian ring in the radius and an angular harmonic
//! cos/sin(μφ + γ) (e2cnn's `R2DiscreteRotationsSolution` /
//! `R2FlipsDiscreteRotationsSolution`, Weiler & Cesa 2019, tables 11–12).
//! Everything is analytic: no numerical solve, so a whole network's bases
//! build in milliseconds.
//!
//! e2cnn defaults reproduced (`compute_basis_params` with `sigma=None,
//! frequencies_cutoff=None, rings=None, maximum_offset=None`):
//! rings at radii 0, 1, …, (k−1)/2; widths 0.6, the last 0.4, radius 0 →
//! 0.005; maximum angular frequency 0 at r = 0, min(2r, 2) on the outer ring
//! and min(2r, 2r − (r+1) mod 2) inside; aliased frequencies k + tN kept while
//! |k + tN| ≤ the ring's maximum; each element normalised to unit average
//! energy per output channel, and elements that vanish on the grid dropped.

use std::f64::consts::FRAC_PI_2;

use crate::error::{NnError, Result};
use crate::group::{Group, IrrepId};
use crate::repr::Representation;

/// Radial rings and band limits of the basis for one kernel size.
#[derive(Clone, Debug, PartialEq)]
pub struct RingParams {
    /// Side of the square filter (odd).
    pub kernel_size: usize,
    /// Ring radii in pixels.
    pub radii: Vec<f64>,
    /// Gaussian width of each ring.
    pub sigmas: Vec<f64>,
    /// Highest angular frequency allowed on each ring.
    pub max_frequencies: Vec<i64>,
}

impl RingParams {
    /// e2cnn's default rings for a `kernel_size × kernel_size` filter.
    pub fn e2cnn_default(kernel_size: usize) -> Result<Self> {
        if kernel_size == 0 || kernel_size.is_multiple_of(2) {
            return Err(NnError::InvalidArgument {
                context: "steerable basis".into(),
                name: "kernel_size".into(),
                value: kernel_size.to_string(),
                expected: "an odd size ≥ 1 (1, 3, 5, 7, …) so the filter has a centre pixel".into(),
            });
        }
        let outer = (kernel_size / 2) as i64;
        let radii: Vec<f64> = (0..=outer).map(|r| r as f64).collect();
        let mut sigmas = vec![0.6; radii.len()];
        *sigmas.last_mut().expect("at least one ring") = 0.4;
        sigmas[0] = 0.005;
        let max_frequencies = (0..=outer)
            .map(|r| {
                if r == 0 {
                    0
                } else if r == outer {
                    (2 * r).min(2)
                } else {
                    (2 * r).min(2 * r - (r + 1) % 2)
                }
            })
            .collect();
        Ok(Self {
            kernel_size,
            radii,
            sigmas,
            max_frequencies,
        })
    }

    /// The largest band limit over all rings: the angular solutions are
    /// enumerated up to it, then filtered per ring.
    pub fn max_frequency(&self) -> i64 {
        self.max_frequencies.iter().copied().max().unwrap_or(0)
    }
}

/// One angular solution between two irreps: cos/sin(μφ + γ), and for 2 × 2
/// blocks whether the block is the mirrored rotation ψ(x)·diag(1, −1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Harmonic {
    /// Angular frequency μ (may be negative for blocks involving 2-dim irreps).
    pub frequency: i64,
    /// Phase γ ∈ {0, π/2}.
    pub gamma: f64,
    /// For 2 × 2 blocks: the `s = 1` solutions.
    pub mirrored: bool,
}

/// What one basis element is, for initialisation and inspection.
#[derive(Clone, Debug, PartialEq)]
pub struct BasisElement {
    /// Position of the input irrep within the input representation.
    pub in_irrep_index: usize,
    /// Position of the output irrep within the output representation.
    pub out_irrep_index: usize,
    /// The input irrep.
    pub in_irrep: IrrepId,
    /// The output irrep.
    pub out_irrep: IrrepId,
    /// Ring radius.
    pub radius: f64,
    /// The angular part.
    pub harmonic: Harmonic,
}

/// The sampled basis of kernels from one representation to another.
#[derive(Clone, Debug)]
pub struct BlockBasis {
    /// Channels of the input representation.
    pub in_size: usize,
    /// Channels of the output representation.
    pub out_size: usize,
    /// Filter side.
    pub kernel_size: usize,
    /// Description of each element.
    pub elements: Vec<BasisElement>,
    /// Samples, row-major `[element, out, in, row, col]`.
    pub data: Vec<f64>,
}

impl BlockBasis {
    /// Number of basis elements (learnable coefficients per field pair).
    pub fn dim(&self) -> usize {
        self.elements.len()
    }

    /// Values of element `e` at `(out, in, row, col)`.
    pub fn element(&self, e: usize) -> &[f64] {
        let n = self.out_size * self.in_size * self.kernel_size * self.kernel_size;
        &self.data[e * n..(e + 1) * n]
    }
}

/// Integer offsets t with `lo ≤ base + tN ≤ hi`.
fn offsets(base: i64, n: i64, lo: i64, hi: i64) -> impl Iterator<Item = i64> {
    let t_min = (lo - base).div_euclid(n) + i64::from((lo - base).rem_euclid(n) != 0);
    let t_max = (hi - base).div_euclid(n);
    t_min..=t_max
}

/// The angular solutions between irreps `input → output` with |μ| ≤ `max_frequency`.
pub fn irrep_harmonics(
    group: Group,
    input: IrrepId,
    output: IrrepId,
    max_frequency: i64,
) -> Vec<Harmonic> {
    let n = group.rotation_order() as i64;
    let (fi, ni) = (input.flip, input.frequency as i64);
    let (fo, mo) = (output.flip, output.frequency as i64);
    let (si, so) = (group.irrep_size(input), group.irrep_size(output));
    let mf = max_frequency;
    let mut out = Vec::new();
    let push_all =
        |base: i64, gamma: f64, mirrored: bool, non_negative: bool, out: &mut Vec<Harmonic>| {
            let lo = if non_negative { 0 } else { -mf };
            for t in offsets(base, n, lo, mf) {
                let mu = base + t * n;
                // sin(0·φ) vanishes everywhere: only scalar blocks can produce it.
                if si == 1 && so == 1 && mu == 0 && gamma != 0.0 {
                    continue;
                }
                out.push(Harmonic {
                    frequency: mu,
                    gamma,
                    mirrored,
                });
            }
        };
    match group {
        Group::Cyclic(_) => {
            for gamma in [0.0, FRAC_PI_2] {
                match (so, si) {
                    (2, 2) => {
                        for mirrored in [false, true] {
                            let base = if mirrored { mo + ni } else { mo - ni };
                            push_all(base, gamma, mirrored, false, &mut out);
                        }
                    }
                    (1, 1) => push_all(mo - ni, gamma, false, true, &mut out),
                    _ => push_all(mo + ni, gamma, false, false, &mut out),
                }
            }
        }
        Group::Dihedral(_) => match (so, si) {
            (2, 2) => {
                for mirrored in [false, true] {
                    let base = if mirrored { mo + ni } else { mo - ni };
                    push_all(base, 0.0, mirrored, false, &mut out);
                }
            }
            (1, 2) => push_all(mo + ni, f64::from(fo) * FRAC_PI_2, false, false, &mut out),
            (2, 1) => push_all(mo + ni, f64::from(fi) * FRAC_PI_2, false, false, &mut out),
            _ => push_all(
                mo - ni,
                f64::from((fi + fo) % 2) * FRAC_PI_2,
                false,
                true,
                &mut out,
            ),
        },
    }
    out
}

/// The `so × si` block of harmonic `h` at polar angle `phi` (row-major), in
/// the irreps' own frame; `None` for the origin with μ ≠ 0 (only constant
/// harmonics exist at the centre).
fn harmonic_block(h: Harmonic, phi: Option<f64>, so: usize, si: usize) -> Option<[f64; 4]> {
    let phi = match phi {
        Some(p) => p,
        None if h.frequency == 0 => 0.0,
        None => return None,
    };
    let x = h.frequency as f64 * phi + h.gamma;
    let (s, c) = x.sin_cos();
    Some(match (so, si) {
        (2, 2) => {
            let m = if h.mirrored { -1.0 } else { 1.0 };
            [c, -m * s, s, m * c]
        }
        (1, 2) => [c, s, 0.0, 0.0],
        (2, 1) => [c, s, 0.0, 0.0],
        _ => [c, 0.0, 0.0, 0.0],
    })
}

/// e2cnn solves D_N with the mirror axis at π/2 (x ↦ −x) but represents the
/// mirror as diag(1, −1) on 2-dim irreps, i.e. in a frame rotated by 90°;
/// our irreps use diag(−1, 1) so that (1,1) acts on (x, y) directly. Both
/// are conjugate by R = rot(π/2) on each 2-dim irrep, and so are the kernels:
/// K_ours = R_out · K_e2cnn · R_inᵀ. Angles are measured from the axis.
const DIHEDRAL_AXIS: f64 = FRAC_PI_2;

/// Converts a block from e2cnn's dihedral frame to ours (see [`DIHEDRAL_AXIS`]).
fn dihedral_frame(block: [f64; 4], so: usize, si: usize) -> [f64; 4] {
    // R = [[0, −1], [1, 0]]:  R·v = (−v1, v0);  w·Rᵀ = (−w1, w0) per row.
    match (so, si) {
        (2, 2) => {
            let [a, b, c, d] = block;
            // R [[a, b], [c, d]] = [[−c, −d], [a, b]]; then · Rᵀ: row (p, q) ↦ (−q, p).
            let (r0, r1) = ([-c, -d], [a, b]);
            [-r0[1], r0[0], -r1[1], r1[0]]
        }
        (1, 2) => [-block[1], block[0], 0.0, 0.0],
        (2, 1) => [-block[1], block[0], 0.0, 0.0],
        _ => block,
    }
}

/// Samples the basis of equivariant `k × k` kernels from `input` to `output`.
/// Returns `None` when no kernel other than zero is equivariant.
pub fn block_basis(
    input: &Representation,
    output: &Representation,
    rings: &RingParams,
) -> Option<BlockBasis> {
    let group = input.group();
    assert_eq!(
        group,
        output.group(),
        "block_basis: representations of different groups"
    );
    let k = rings.kernel_size;
    let (ci, co) = (input.size(), output.size());
    let centre = (k as f64 - 1.0) / 2.0;
    // polar coordinates of the pixel centres, row-major; x right, y up.
    let points: Vec<(f64, Option<f64>)> = (0..k * k)
        .map(|p| {
            let (row, col) = ((p / k) as f64, (p % k) as f64);
            let (x, y) = (col - centre, centre - row);
            let r = x.hypot(y);
            let phi = if r < 1e-9 { None } else { Some(y.atan2(x)) };
            (r, phi)
        })
        .collect();
    let axis = if group.has_flips() {
        DIHEDRAL_AXIS
    } else {
        0.0
    };
    let max_f = rings.max_frequency();

    // offsets of each irrep inside the two representations
    let offsets_of = |r: &Representation| -> Vec<usize> {
        let mut off = 0;
        r.irreps()
            .iter()
            .map(|&i| {
                let o = off;
                off += group.irrep_size(i);
                o
            })
            .collect()
    };
    let (in_off, out_off) = (offsets_of(input), offsets_of(output));
    let q_out = output.change_of_basis();
    let q_in_inv = input.change_of_basis_inv();

    let per_element = co * ci * k * k;
    let mut elements = Vec::new();
    let mut data = Vec::new();
    let mut sample = vec![0.0; per_element];
    for ((&radius, &sigma), &ring_max) in rings
        .radii
        .iter()
        .zip(&rings.sigmas)
        .zip(&rings.max_frequencies)
    {
        let radial: Vec<f64> = points
            .iter()
            .map(|&(r, _)| (-0.5 * (radius - r).powi(2) / (sigma * sigma)).exp())
            .collect();
        for (ii, &in_irrep) in input.irreps().iter().enumerate() {
            let si = group.irrep_size(in_irrep);
            for (oo, &out_irrep) in output.irreps().iter().enumerate() {
                let so = group.irrep_size(out_irrep);
                for h in irrep_harmonics(group, in_irrep, out_irrep, max_f) {
                    if h.frequency.abs() > ring_max {
                        continue;
                    }
                    sample.iter_mut().for_each(|v| *v = 0.0);
                    for (p, &(_, phi)) in points.iter().enumerate() {
                        let Some(block) = harmonic_block(h, phi.map(|a| a - axis), so, si) else {
                            continue;
                        };
                        let block = if group.has_flips() {
                            dihedral_frame(block, so, si)
                        } else {
                            block
                        };
                        let w = radial[p];
                        if w == 0.0 {
                            continue;
                        }
                        // Q_out[:, oo-block] · block · Q_in⁻¹[ii-block, :]
                        for a in 0..co {
                            for b in 0..ci {
                                let mut v = 0.0;
                                for i in 0..so {
                                    let qa = q_out[a * co + out_off[oo] + i];
                                    if qa == 0.0 {
                                        continue;
                                    }
                                    for j in 0..si {
                                        v += qa
                                            * block[i * si + j]
                                            * q_in_inv[(in_off[ii] + j) * ci + b];
                                    }
                                }
                                sample[(a * ci + b) * k * k + p] = w * v;
                            }
                        }
                    }
                    // e2cnn's normalisation: unit energy per output channel of
                    // the irrep block; elements that vanish on the grid go.
                    let energy: f64 = sample.iter().map(|v| v * v).sum::<f64>() / so as f64;
                    if energy < 1e-12 {
                        continue;
                    }
                    let scale = energy.sqrt().recip();
                    data.extend(sample.iter().map(|v| v * scale));
                    elements.push(BasisElement {
                        in_irrep_index: ii,
                        out_irrep_index: oo,
                        in_irrep,
                        out_irrep,
                        radius,
                        harmonic: h,
                    });
                }
            }
        }
    }
    if elements.is_empty() {
        return None;
    }
    Some(BlockBasis {
        in_size: ci,
        out_size: co,
        kernel_size: k,
        elements,
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::repr::matmul;

    #[test]
    fn default_rings_match_e2cnn() {
        let r3 = RingParams::e2cnn_default(3).unwrap();
        assert_eq!(r3.radii, vec![0.0, 1.0]);
        assert_eq!(r3.sigmas, vec![0.005, 0.4]);
        assert_eq!(r3.max_frequencies, vec![0, 2]);
        let r7 = RingParams::e2cnn_default(7).unwrap();
        assert_eq!(r7.sigmas, vec![0.005, 0.6, 0.6, 0.4]);
        assert_eq!(r7.max_frequencies, vec![0, 2, 3, 2]);
        let r1 = RingParams::e2cnn_default(1).unwrap();
        assert_eq!(
            (r1.radii.clone(), r1.sigmas.clone()),
            (vec![0.0], vec![0.005])
        );
        assert!(RingParams::e2cnn_default(4).is_err());
    }

    #[test]
    fn offsets_enumerate_aliases() {
        let v: Vec<i64> = offsets(1, 8, -2, 2).collect();
        assert_eq!(v, vec![0]);
        let v: Vec<i64> = offsets(3, 4, -3, 3).map(|t| 3 + 4 * t).collect();
        assert_eq!(v, vec![-1, 3]);
        let v: Vec<i64> = offsets(-4, 8, 0, 9).map(|t| -4 + 8 * t).collect();
        assert_eq!(v, vec![4]);
    }

    /// Every harmonic satisfies the kernel constraint at arbitrary points:
    /// K(g·x) = ρ_out(g) K(x) ρ_in(g)⁻¹, with the group acting on the plane
    /// as in `GSpace::act_on_point`.
    #[test]
    fn harmonics_satisfy_the_kernel_constraint() {
        for group in [
            Group::Cyclic(1),
            Group::Cyclic(2),
            Group::Cyclic(4),
            Group::Cyclic(5),
            Group::Cyclic(8),
            Group::Dihedral(1),
            Group::Dihedral(4),
            Group::Dihedral(3),
            Group::Dihedral(8),
        ] {
            let gs = crate::gspace::GSpace::new(group);
            let axis = if group.has_flips() {
                DIHEDRAL_AXIS
            } else {
                0.0
            };
            for input in group.irreps() {
                for output in group.irreps() {
                    let (si, so) = (group.irrep_size(input), group.irrep_size(output));
                    for h in irrep_harmonics(group, input, output, 9) {
                        for &(x, y) in &[(0.7, 0.2), (-0.3, 1.1), (0.0, -0.5)] {
                            let k_at = |x: f64, y: f64| {
                                let b = harmonic_block(h, Some(f64::atan2(y, x) - axis), so, si)
                                    .unwrap();
                                let b = if group.has_flips() {
                                    dihedral_frame(b, so, si)
                                } else {
                                    b
                                };
                                b[..so * si].to_vec()
                            };
                            for g in group.elements() {
                                let (gx, gy) = gs.act_on_point(g, x, y);
                                let lhs = k_at(gx, gy);
                                let rho_in_inv = group.irrep_matrix(input, group.inverse(g));
                                let rhs = matmul(
                                    &matmul(
                                        &group.irrep_matrix(output, g),
                                        &k_at(x, y),
                                        so,
                                        so,
                                        si,
                                    ),
                                    &rho_in_inv,
                                    so,
                                    si,
                                    si,
                                );
                                for (a, b) in lhs.iter().zip(&rhs) {
                                    assert!(
                                        (a - b).abs() < 1e-9,
                                        "{group} {input:?}->{output:?} {h:?} at {g}: {lhs:?} vs {rhs:?}"
                                    );
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// The sampled basis of a representation pair obeys the constraint exactly
    /// under the 90° rotations (and mirrors) that map the grid onto itself.
    #[test]
    fn sampled_basis_is_equivariant_on_the_grid() {
        for group in [Group::Cyclic(4), Group::Cyclic(8), Group::Dihedral(4)] {
            let reg = Representation::regular(group);
            let std_id = if group.has_flips() {
                IrrepId::dihedral(1, 1)
            } else {
                IrrepId::cyclic(1)
            };
            let rho = Representation::irrep(group, std_id).unwrap();
            let mixed = Representation::direct_sum("mixed", &[rho, Representation::trivial(group)])
                .unwrap();
            for k in [1, 3, 5] {
                let rings = RingParams::e2cnn_default(k).unwrap();
                for (inp, out) in [(&reg, &mixed), (&mixed, &reg), (&reg, &reg)] {
                    let basis = block_basis(inp, out, &rings).unwrap();
                    let (ci, co) = (inp.size(), out.size());
                    let gs = crate::gspace::GSpace::new(group);
                    let c = (k as f64 - 1.0) / 2.0;
                    for g in group
                        .elements()
                        .into_iter()
                        .filter(|&g| group.is_grid_exact(g))
                    {
                        let ro = out.matrix(g);
                        let ri_inv = inp.matrix(group.inverse(g));
                        for e in 0..basis.dim() {
                            let el = basis.element(e);
                            let at = |p: usize| -> Vec<f64> {
                                (0..co * ci).map(|ab| el[ab * k * k + p]).collect()
                            };
                            for p in 0..k * k {
                                let (row, col) = ((p / k) as f64, (p % k) as f64);
                                let (gx, gy) = gs.act_on_point(g, col - c, c - row);
                                let q = ((c - gy).round() as usize) * k + (gx + c).round() as usize;
                                let rhs =
                                    matmul(&matmul(&ro, &at(p), co, co, ci), &ri_inv, co, ci, ci);
                                for (a, b) in at(q).iter().zip(&rhs) {
                                    assert!((a - b).abs() < 1e-9, "{group} k{k} e{e}");
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn regular_to_regular_dimensions() {
        // e2cnn 0.2.3: C8 regular→regular 3x3 has 48 elements, trivial→regular 6
        // (from the paper encoder's parameter counts, tools/e2cnn_param_counts.py).
        let c8 = Group::Cyclic(8);
        let rings = RingParams::e2cnn_default(3).unwrap();
        let reg = Representation::regular(c8);
        let triv = Representation::trivial(c8);
        assert_eq!(block_basis(&reg, &reg, &rings).unwrap().dim(), 48);
        assert_eq!(block_basis(&triv, &reg, &rings).unwrap().dim(), 6);
        // a sign field cannot feed an invariant 1x1 kernel
        let sign = Representation::irrep(c8, IrrepId::cyclic(4)).unwrap();
        let r1 = RingParams::e2cnn_default(1).unwrap();
        assert!(block_basis(&sign, &triv, &r1).is_none());
    }
}
