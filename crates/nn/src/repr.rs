//! Representations of C_N and D_N: how a group element acts on the channels
//! of one feature field.
//!
//! Every representation is stored as e2cnn stores it: a list of irreps and a
//! change of basis Q with ρ(g) = Q · (⊕ᵢ ψᵢ(g)) · Q⁻¹. The steerable basis is
//! solved per irrep pair and mapped through Q, so any representation built
//! here (trivial, irreps, regular, direct sums, changes of basis) can be the
//! input or output of a convolution.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::error::{NnError, Result};
use crate::group::{Group, GroupElement, IrrepId};

/// A real representation ρ(g) = Q (⊕ ψᵢ(g)) Q⁻¹ of C_N or D_N.
///
/// Equality compares the change of basis to 1e-9, so that a representation
/// read back from a JSON config (which may round the last digit) still equals
/// the one it was written from.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Representation {
    name: String,
    group: Group,
    irreps: Vec<IrrepId>,
    size: usize,
    /// Q, row-major `size × size`.
    change_of_basis: Vec<f64>,
    /// Q⁻¹, row-major `size × size`.
    change_of_basis_inv: Vec<f64>,
    /// Whether every ρ(g) is a permutation matrix, so that pointwise
    /// non-linearities and max pooling commute with the group action.
    pointwise: bool,
}

impl Representation {
    /// The trivial representation: one invariant channel.
    pub fn trivial(group: Group) -> Self {
        Self::irrep(group, IrrepId::TRIVIAL).expect("every group has the trivial irrep")
    }

    /// The irreducible representation `id`.
    pub fn irrep(group: Group, id: IrrepId) -> Result<Self> {
        group.check_irrep(id)?;
        let size = group.irrep_size(id);
        // the trivial irrep keeps one name however it was asked for, so that
        // `irrep0` and `trivial` fields are the same representation.
        let name = if id == IrrepId::TRIVIAL {
            "trivial".to_string()
        } else {
            group.irrep_name(id)
        };
        Self::build(name, group, vec![id], identity(size), identity(size))
    }

    /// The regular representation: one channel per group element (in the
    /// order of [`Group::elements`]), with `ρ(h) e_g = e_{hg}`, so a rotation
    /// moves the channel of element g to that of h·g.
    ///
    /// Q is e2cnn's analytic decomposition: row g of Q is
    /// `(⊕ψ(g)) v / √|G|`, where v holds √dim at the first column of each copy
    /// of each irrep. Q is orthogonal, so Q⁻¹ = Qᵀ.
    pub fn regular(group: Group) -> Self {
        let elements = group.elements();
        let order = elements.len();
        let mut irreps = Vec::new();
        for id in group.irreps() {
            let s = group.irrep_size(id);
            let multiplicity = if group.irrep_is_complex(id) { 1 } else { s };
            irreps.extend(std::iter::repeat_n(id, multiplicity));
        }
        let mut q = vec![0.0; order * order];
        let norm = (order as f64).sqrt();
        for (row, &g) in elements.iter().enumerate() {
            let mut col = 0;
            let mut copy = 0;
            for (pos, &id) in irreps.iter().enumerate() {
                // copies of one irrep are consecutive; `copy` numbers them.
                copy = if pos > 0 && irreps[pos - 1] == id {
                    copy + 1
                } else {
                    0
                };
                let s = group.irrep_size(id);
                let m = group.irrep_matrix(id, g);
                let scale = (s as f64).sqrt() / norm;
                for i in 0..s {
                    q[row * order + col + i] = m[i * s + copy] * scale;
                }
                col += s;
            }
        }
        let q_inv = transpose(&q, order);
        Self::build("regular".into(), group, irreps, q, q_inv)
            .expect("the regular decomposition is orthogonal")
    }

    /// The direct sum ρ₁ ⊕ ρ₂ ⊕ … (block-diagonal), named `name`.
    pub fn direct_sum(name: impl Into<String>, parts: &[Representation]) -> Result<Self> {
        let name = name.into();
        let first = parts.first().ok_or_else(|| NnError::InvalidArgument {
            context: "Representation::direct_sum".into(),
            name: "parts".into(),
            value: "[]".into(),
            expected: "at least one representation".into(),
        })?;
        let group = first.group;
        let size: usize = parts.iter().map(|p| p.size).sum();
        let mut q = vec![0.0; size * size];
        let mut q_inv = vec![0.0; size * size];
        let mut irreps = Vec::new();
        let mut off = 0;
        for p in parts {
            if p.group != group {
                return Err(NnError::GroupMismatch {
                    context: format!("direct sum `{name}`"),
                    expected: group.to_string(),
                    found: p.group.to_string(),
                });
            }
            for i in 0..p.size {
                for j in 0..p.size {
                    q[(off + i) * size + off + j] = p.change_of_basis[i * p.size + j];
                    q_inv[(off + i) * size + off + j] = p.change_of_basis_inv[i * p.size + j];
                }
            }
            irreps.extend_from_slice(&p.irreps);
            off += p.size;
        }
        Self::build(name, group, irreps, q, q_inv)
    }

    /// The representation `P ρ(g) P⁻¹` for an invertible `size × size`
    /// matrix `p` (row-major), named `name`.
    pub fn change_basis(&self, name: impl Into<String>, p: &[f64]) -> Result<Self> {
        let name = name.into();
        let n = self.size;
        if p.len() != n * n {
            return Err(NnError::InvalidChangeOfBasis {
                name,
                reason: format!(
                    "expected a {n}x{n} matrix ({} entries), got {}",
                    n * n,
                    p.len()
                ),
            });
        }
        let p_inv = invert(p, n).ok_or_else(|| NnError::InvalidChangeOfBasis {
            name: name.clone(),
            reason: "the matrix is singular".into(),
        })?;
        let q = matmul(p, &self.change_of_basis, n, n, n);
        let q_inv = matmul(&self.change_of_basis_inv, &p_inv, n, n, n);
        Self::build(name, self.group, self.irreps.clone(), q, q_inv)
    }

    fn build(
        name: String,
        group: Group,
        irreps: Vec<IrrepId>,
        change_of_basis: Vec<f64>,
        change_of_basis_inv: Vec<f64>,
    ) -> Result<Self> {
        let size: usize = irreps.iter().map(|&i| group.irrep_size(i)).sum();
        let mut rep = Self {
            name,
            group,
            irreps,
            size,
            change_of_basis,
            change_of_basis_inv,
            pointwise: false,
        };
        rep.pointwise = group
            .elements()
            .iter()
            .all(|&g| is_permutation(&rep.matrix(g), size));
        Ok(rep)
    }

    /// Name used in field-type descriptions and error messages.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The group this is a representation of.
    pub fn group(&self) -> Group {
        self.group
    }

    /// Number of channels.
    pub fn size(&self) -> usize {
        self.size
    }

    /// The irreps of the decomposition, in block order.
    pub fn irreps(&self) -> &[IrrepId] {
        &self.irreps
    }

    /// Q of ρ(g) = Q (⊕ψ(g)) Q⁻¹, row-major.
    pub fn change_of_basis(&self) -> &[f64] {
        &self.change_of_basis
    }

    /// Q⁻¹, row-major.
    pub fn change_of_basis_inv(&self) -> &[f64] {
        &self.change_of_basis_inv
    }

    /// Whether each ρ(g) permutes channels (trivial and regular
    /// representations): ReLU, max pooling and group pooling are equivariant
    /// only on such fields.
    pub fn is_pointwise(&self) -> bool {
        self.pointwise
    }

    /// Whether this is the one-channel trivial representation.
    pub fn is_trivial(&self) -> bool {
        self.size == 1 && self.irreps == [IrrepId::TRIVIAL]
    }

    /// How many trivial irreps the decomposition contains (= number of
    /// learnable biases a convolution gives a field of this type).
    pub fn trivial_count(&self) -> usize {
        self.irreps
            .iter()
            .filter(|&&i| i == IrrepId::TRIVIAL)
            .count()
    }

    /// ρ(g), row-major `size × size`.
    pub fn matrix(&self, g: GroupElement) -> Vec<f64> {
        let n = self.size;
        let mut block = vec![0.0; n * n];
        let mut off = 0;
        for &id in &self.irreps {
            let s = self.group.irrep_size(id);
            let m = self.group.irrep_matrix(id, g);
            for i in 0..s {
                for j in 0..s {
                    block[(off + i) * n + off + j] = m[i * s + j];
                }
            }
            off += s;
        }
        let tmp = matmul(&self.change_of_basis, &block, n, n, n);
        matmul(&tmp, &self.change_of_basis_inv, n, n, n)
    }
}

impl PartialEq for Representation {
    fn eq(&self, other: &Self) -> bool {
        let close = |a: &[f64], b: &[f64]| {
            a.len() == b.len()
                && a.iter()
                    .zip(b)
                    .all(|(x, y)| (x - y).abs() <= 1e-9 * x.abs().max(1.0))
        };
        self.name == other.name
            && self.group == other.group
            && self.irreps == other.irreps
            && self.pointwise == other.pointwise
            && close(&self.change_of_basis, &other.change_of_basis)
            && close(&self.change_of_basis_inv, &other.change_of_basis_inv)
    }
}

impl fmt::Display for Representation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name)
    }
}

/// Row-major identity.
pub(crate) fn identity(n: usize) -> Vec<f64> {
    let mut m = vec![0.0; n * n];
    for i in 0..n {
        m[i * n + i] = 1.0;
    }
    m
}

/// Row-major `(r × k) · (k × c)`.
pub(crate) fn matmul(a: &[f64], b: &[f64], r: usize, k: usize, c: usize) -> Vec<f64> {
    let mut out = vec![0.0; r * c];
    for i in 0..r {
        for l in 0..k {
            let x = a[i * k + l];
            if x == 0.0 {
                continue;
            }
            for j in 0..c {
                out[i * c + j] += x * b[l * c + j];
            }
        }
    }
    out
}

/// Row-major transpose of a square matrix.
pub(crate) fn transpose(a: &[f64], n: usize) -> Vec<f64> {
    let mut out = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            out[j * n + i] = a[i * n + j];
        }
    }
    out
}

/// Gauss–Jordan inverse with partial pivoting; `None` if singular.
fn invert(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut m = a.to_vec();
    let mut inv = identity(n);
    let scale = a
        .iter()
        .fold(0.0f64, |s, x| s.max(x.abs()))
        .max(f64::MIN_POSITIVE);
    for col in 0..n {
        let pivot =
            (col..n).max_by(|&i, &j| m[i * n + col].abs().total_cmp(&m[j * n + col].abs()))?;
        if m[pivot * n + col].abs() <= 1e-12 * scale {
            return None;
        }
        if pivot != col {
            for j in 0..n {
                m.swap(pivot * n + j, col * n + j);
                inv.swap(pivot * n + j, col * n + j);
            }
        }
        let d = m[col * n + col];
        for j in 0..n {
            m[col * n + j] /= d;
            inv[col * n + j] /= d;
        }
        for i in 0..n {
            if i != col {
                let f = m[i * n + col];
                if f != 0.0 {
                    for j in 0..n {
                        m[i * n + j] -= f * m[col * n + j];
                        inv[i * n + j] -= f * inv[col * n + j];
                    }
                }
            }
        }
    }
    Some(inv)
}

fn is_permutation(m: &[f64], n: usize) -> bool {
    const TOL: f64 = 1e-9;
    let mut col_hits = vec![0usize; n];
    for i in 0..n {
        let mut row_hits = 0;
        for j in 0..n {
            let x = m[i * n + j];
            if (x - 1.0).abs() < TOL {
                row_hits += 1;
                col_hits[j] += 1;
            } else if x.abs() >= TOL {
                return false;
            }
        }
        if row_hits != 1 {
            return false;
        }
    }
    col_hits.iter().all(|&c| c == 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }

    #[test]
    fn regular_representation_permutes_channels() {
        for group in [
            Group::Cyclic(1),
            Group::Cyclic(4),
            Group::Cyclic(8),
            Group::Cyclic(5),
            Group::Dihedral(4),
            Group::Dihedral(3),
        ] {
            let reg = Representation::regular(group);
            assert_eq!(reg.size(), group.order());
            assert!(reg.is_pointwise(), "{group}");
            assert_eq!(reg.trivial_count(), 1);
            let n = reg.size();
            // Q is orthogonal.
            let qqt = matmul(reg.change_of_basis(), reg.change_of_basis_inv(), n, n, n);
            assert!(close(&qqt, &identity(n), 1e-12), "{group}");
            for h in group.elements() {
                let m = reg.matrix(h);
                for g in group.elements() {
                    let from = group.element_index(g);
                    let to = group.element_index(group.compose(h, g));
                    assert!((m[to * n + from] - 1.0).abs() < 1e-9, "{group} {h} {g}");
                }
            }
        }
    }

    #[test]
    fn representations_are_homomorphisms() {
        let d4 = Group::Dihedral(4);
        let reg = Representation::regular(d4);
        let rho = Representation::irrep(d4, IrrepId::dihedral(1, 1)).unwrap();
        let sum =
            Representation::direct_sum("mix", &[reg, rho.clone(), Representation::trivial(d4)])
                .unwrap();
        assert_eq!(sum.size(), 8 + 2 + 1);
        assert!(!sum.is_pointwise());
        let n = sum.size();
        for a in d4.elements() {
            for b in d4.elements() {
                let lhs = sum.matrix(d4.compose(a, b));
                let rhs = matmul(&sum.matrix(a), &sum.matrix(b), n, n, n);
                assert!(close(&lhs, &rhs, 1e-9));
            }
        }
        // a change of basis conjugates every matrix.
        let p = vec![2.0, 1.0, 0.0, 1.0];
        let conj = rho.change_basis("skewed", &p).unwrap();
        let g = GroupElement::rotation(1);
        let p_inv = invert(&p, 2).unwrap();
        let expect = matmul(&matmul(&p, &rho.matrix(g), 2, 2, 2), &p_inv, 2, 2, 2);
        assert!(close(&conj.matrix(g), &expect, 1e-12));
        let err = rho.change_basis("bad", &[1.0, 2.0, 2.0, 4.0]).unwrap_err();
        assert!(err.to_string().contains("singular"), "{err}");
    }

    #[test]
    fn trivial_and_sign_irreps() {
        let c8 = Group::Cyclic(8);
        assert!(Representation::trivial(c8).is_trivial());
        assert!(Representation::trivial(c8).is_pointwise());
        let sign = Representation::irrep(c8, IrrepId::cyclic(4)).unwrap();
        assert!(!sign.is_pointwise());
        assert!(Representation::irrep(c8, IrrepId::cyclic(5)).is_err());
    }
}
