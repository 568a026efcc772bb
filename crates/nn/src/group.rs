//! The finite symmetry groups of the plane that the layers are equivariant
//! to: the cyclic groups C_N (rotations by multiples of 2π/N) and the dihedral
//! groups D_N (those rotations plus mirror images), with their elements and
//! irreducible representations.
//!
//! Convention (docs/conventions.md §Equivariant layers): the element
//! `flip^f · rot^k` acts on the plane by first rotating counter-clockwise by
//! `2πk/N` and then, if `f`, mirroring left–right (x ↦ −x, columns reversed).

use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{NnError, Result};

/// A finite subgroup of O(2): C_N or D_N.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Group {
    /// C_N: the N rotations by multiples of 2π/N.
    Cyclic(usize),
    /// D_N: the N rotations of C_N and their compositions with a left–right
    /// mirror (2N elements).
    Dihedral(usize),
}

/// One element `flip^f · rot^k` of C_N or D_N (rotation applied first).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct GroupElement {
    /// Whether the element mirrors the plane (always `false` in C_N).
    pub flip: bool,
    /// Rotation index k ∈ 0..N: counter-clockwise rotation by 2πk/N.
    pub rotation: usize,
}

impl GroupElement {
    /// The identity element.
    pub const IDENTITY: GroupElement = GroupElement {
        flip: false,
        rotation: 0,
    };

    /// The pure rotation `rot^k`.
    pub fn rotation(k: usize) -> Self {
        Self {
            flip: false,
            rotation: k,
        }
    }

    /// The element `flip · rot^k`.
    pub fn flipped(k: usize) -> Self {
        Self {
            flip: true,
            rotation: k,
        }
    }
}

/// Identifies an irreducible representation: `flip` is the reflection
/// frequency j ∈ {0, 1} (always 0 for C_N) and `frequency` the rotation
/// frequency k ∈ 0..=N/2, as in e2cnn's `irrep(j, k)` / `irrep(k)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct IrrepId {
    /// Reflection frequency j ∈ {0, 1}; 0 for cyclic groups.
    pub flip: u8,
    /// Rotation frequency k.
    pub frequency: usize,
}

impl IrrepId {
    /// The trivial irrep (0, 0).
    pub const TRIVIAL: IrrepId = IrrepId {
        flip: 0,
        frequency: 0,
    };

    /// Irrep of C_N with rotation frequency `k`.
    pub fn cyclic(k: usize) -> Self {
        Self {
            flip: 0,
            frequency: k,
        }
    }

    /// Irrep of D_N with reflection frequency `j` and rotation frequency `k`.
    pub fn dihedral(j: u8, k: usize) -> Self {
        Self {
            flip: j,
            frequency: k,
        }
    }
}

impl Group {
    /// C_N for any N ≥ 1.
    pub fn cyclic(n: usize) -> Result<Self> {
        if n == 0 {
            return Err(NnError::InvalidGroup {
                spec: "C0".into(),
                reason: "the rotation order N must be at least 1".into(),
            });
        }
        Ok(Group::Cyclic(n))
    }

    /// D_N for any N ≥ 1.
    pub fn dihedral(n: usize) -> Result<Self> {
        if n == 0 {
            return Err(NnError::InvalidGroup {
                spec: "D0".into(),
                reason: "the rotation order N must be at least 1".into(),
            });
        }
        Ok(Group::Dihedral(n))
    }

    /// N, the number of rotations in the group.
    pub fn rotation_order(&self) -> usize {
        match *self {
            Group::Cyclic(n) | Group::Dihedral(n) => n,
        }
    }

    /// Whether the group contains reflections.
    pub fn has_flips(&self) -> bool {
        matches!(self, Group::Dihedral(_))
    }

    /// Number of elements: N for C_N, 2N for D_N.
    pub fn order(&self) -> usize {
        match *self {
            Group::Cyclic(n) => n,
            Group::Dihedral(n) => 2 * n,
        }
    }

    /// All elements: the rotations `rot^0 … rot^(N−1)`, then (D_N only)
    /// `flip·rot^0 … flip·rot^(N−1)`. This order indexes the channels of a
    /// regular field.
    pub fn elements(&self) -> Vec<GroupElement> {
        let n = self.rotation_order();
        let mut out: Vec<GroupElement> = (0..n).map(GroupElement::rotation).collect();
        if self.has_flips() {
            out.extend((0..n).map(GroupElement::flipped));
        }
        out
    }

    /// Position of `g` in [`Group::elements`].
    pub fn element_index(&self, g: GroupElement) -> usize {
        let n = self.rotation_order();
        usize::from(g.flip) * n + g.rotation % n
    }

    /// The elements equivariance is tested on: all of them (the groups are small).
    pub fn testing_elements(&self) -> Vec<GroupElement> {
        self.elements()
    }

    /// Whether `g` is an element of this group.
    pub fn contains(&self, g: GroupElement) -> bool {
        g.rotation < self.rotation_order() && (!g.flip || self.has_flips())
    }

    /// The product `a · b` (apply `b` first, then `a`).
    pub fn compose(&self, a: GroupElement, b: GroupElement) -> GroupElement {
        let n = self.rotation_order();
        // rot^r1 · flip = flip · rot^(−r1), so flip^f1 rot^r1 flip^f2 rot^r2 =
        // flip^(f1+f2) rot^(±r1 + r2).
        let r1 = if b.flip {
            (n - a.rotation % n) % n
        } else {
            a.rotation % n
        };
        GroupElement {
            flip: a.flip ^ b.flip,
            rotation: (r1 + b.rotation) % n,
        }
    }

    /// The inverse element.
    pub fn inverse(&self, g: GroupElement) -> GroupElement {
        let n = self.rotation_order();
        if g.flip {
            // (flip rot^k)^−1 = rot^−k flip = flip rot^k.
            g
        } else {
            GroupElement::rotation((n - g.rotation % n) % n)
        }
    }

    /// Rotation angle of `g` in radians, 2πk/N.
    pub fn angle(&self, g: GroupElement) -> f64 {
        2.0 * PI * g.rotation as f64 / self.rotation_order() as f64
    }

    /// Whether `g` maps a square pixel grid onto itself (rotation by a
    /// multiple of 90°, possibly mirrored), so that its action on images is an
    /// exact permutation of pixels rather than an interpolation.
    pub fn is_grid_exact(&self, g: GroupElement) -> bool {
        (4 * g.rotation).is_multiple_of(self.rotation_order())
    }

    /// The irreducible representations, in e2cnn's order: C_N: k = 0..=N/2;
    /// D_N: (0,0), (1,0), (1,1), …, (1,⌊N/2⌋), then (0,N/2) for even N.
    pub fn irreps(&self) -> Vec<IrrepId> {
        let n = self.rotation_order();
        match self {
            Group::Cyclic(_) => (0..=n / 2).map(IrrepId::cyclic).collect(),
            Group::Dihedral(_) => {
                let mut out = vec![IrrepId::TRIVIAL];
                out.extend((0..=n / 2).map(|k| IrrepId::dihedral(1, k)));
                if n.is_multiple_of(2) {
                    out.push(IrrepId::dihedral(0, n / 2));
                }
                out
            }
        }
    }

    /// Whether `id` is an irrep of this group.
    pub fn has_irrep(&self, id: IrrepId) -> bool {
        self.irreps().contains(&id)
    }

    /// Checks `id` and returns it, or an error listing the valid irreps.
    pub fn check_irrep(&self, id: IrrepId) -> Result<IrrepId> {
        if self.has_irrep(id) {
            Ok(id)
        } else {
            Err(NnError::InvalidIrrep {
                group: self.to_string(),
                irrep: format!("({}, {})", id.flip, id.frequency),
                valid: self
                    .irreps()
                    .iter()
                    .map(|i| self.irrep_name(*i))
                    .collect::<Vec<_>>()
                    .join(", "),
            })
        }
    }

    /// Dimension of the irrep (1 or 2).
    pub fn irrep_size(&self, id: IrrepId) -> usize {
        let n = self.rotation_order();
        let one_dim = id.frequency == 0 || (n.is_multiple_of(2) && id.frequency == n / 2);
        if one_dim { 1 } else { 2 }
    }

    /// Whether a 2-dimensional real irrep is of complex type (its commutant
    /// contains the rotations): true for the 2-dim irreps of C_N, false for
    /// those of D_N. It decides how often the irrep occurs in the regular
    /// representation (once if complex, twice if real).
    pub fn irrep_is_complex(&self, id: IrrepId) -> bool {
        matches!(self, Group::Cyclic(_)) && self.irrep_size(id) == 2
    }

    /// Name used in field-type descriptions: `irrepK` for C_N, `irrepJ,K` for D_N.
    pub fn irrep_name(&self, id: IrrepId) -> String {
        match self {
            Group::Cyclic(_) => format!("irrep{}", id.frequency),
            Group::Dihedral(_) => format!("irrep{},{}", id.flip, id.frequency),
        }
    }

    /// The matrix of irrep `id` at `g`, row-major `size × size`.
    ///
    /// C_N: frequency k maps `rot^r` to the rotation by k·2πr/N (2-dim) or to
    /// cos(k·2πr/N) (1-dim). D_N: the same on rotations; the mirror acts as −1
    /// on the 1-dim irreps with j = 1 and as diag(−1, 1) on the 2-dim ones,
    /// i.e. as x ↦ −x on the first coordinate, matching the mirror of the
    /// plane so that (1,1) is the standard action on vectors (x, y).
    pub fn irrep_matrix(&self, id: IrrepId, g: GroupElement) -> Vec<f64> {
        let n = self.rotation_order() as f64;
        let theta = 2.0 * PI * (id.frequency * g.rotation) as f64 / n;
        let mirror = if g.flip && id.flip == 1 { -1.0 } else { 1.0 };
        if self.irrep_size(id) == 1 {
            // cos(kθ) is ±1 on 1-dim irreps; round away float noise.
            let c = if id.frequency == 0 {
                1.0
            } else {
                theta.cos().round()
            };
            vec![mirror * c]
        } else {
            let (s, c) = theta.sin_cos();
            // diag(mirror, 1) · rot(θ)
            vec![mirror * c, -mirror * s, s, c]
        }
    }
}

impl fmt::Display for Group {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Group::Cyclic(n) => write!(f, "C{n}"),
            Group::Dihedral(n) => write!(f, "D{n}"),
        }
    }
}

impl fmt::Display for GroupElement {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.flip {
            write!(f, "flip·rot{}", self.rotation)
        } else {
            write!(f, "rot{}", self.rotation)
        }
    }
}

impl FromStr for Group {
    type Err = NnError;

    /// Parses `C8`, `c4`, `D4`, … .
    fn from_str(s: &str) -> Result<Self> {
        let t = s.trim();
        let bad = |reason: &str| NnError::InvalidGroup {
            spec: s.to_string(),
            reason: reason.to_string(),
        };
        let mut chars = t.chars();
        let kind = chars
            .next()
            .ok_or_else(|| bad("empty; expected C<N> or D<N>"))?;
        let n: usize = chars
            .as_str()
            .parse()
            .map_err(|_| bad("expected C<N> or D<N> with a positive integer N, e.g. C8 or D4"))?;
        match kind {
            'C' | 'c' => Group::cyclic(n).map_err(|_| bad("N must be at least 1")),
            'D' | 'd' => Group::dihedral(n).map_err(|_| bad("N must be at least 1")),
            _ => Err(bad("expected C<N> or D<N>, e.g. C8 or D4")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn matmul(a: &[f64], b: &[f64], n: usize) -> Vec<f64> {
        let mut out = vec![0.0; n * n];
        for i in 0..n {
            for k in 0..n {
                for j in 0..n {
                    out[i * n + j] += a[i * n + k] * b[k * n + j];
                }
            }
        }
        out
    }

    #[test]
    fn group_axioms_hold() {
        for g in [
            Group::Cyclic(1),
            Group::Cyclic(4),
            Group::Cyclic(8),
            Group::Dihedral(1),
            Group::Dihedral(4),
            Group::Dihedral(5),
        ] {
            let els = g.elements();
            assert_eq!(els.len(), g.order());
            for (i, &a) in els.iter().enumerate() {
                assert_eq!(g.element_index(a), i);
                assert_eq!(g.compose(a, g.inverse(a)), GroupElement::IDENTITY);
                assert_eq!(g.compose(GroupElement::IDENTITY, a), a);
                for &b in &els {
                    for &c in &els {
                        assert_eq!(
                            g.compose(g.compose(a, b), c),
                            g.compose(a, g.compose(b, c)),
                            "associativity in {g}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn irreps_are_homomorphisms_and_orthogonal() {
        for g in [
            Group::Cyclic(1),
            Group::Cyclic(2),
            Group::Cyclic(7),
            Group::Cyclic(8),
            Group::Dihedral(1),
            Group::Dihedral(4),
            Group::Dihedral(5),
        ] {
            for id in g.irreps() {
                let s = g.irrep_size(id);
                for a in g.elements() {
                    let ma = g.irrep_matrix(id, a);
                    // orthogonal: M Mᵀ = I
                    let mut mt = vec![0.0; s * s];
                    for i in 0..s {
                        for j in 0..s {
                            mt[j * s + i] = ma[i * s + j];
                        }
                    }
                    let id_m = matmul(&ma, &mt, s);
                    for i in 0..s {
                        for j in 0..s {
                            let e = if i == j { 1.0 } else { 0.0 };
                            assert!((id_m[i * s + j] - e).abs() < 1e-12);
                        }
                    }
                    for b in g.elements() {
                        let lhs = g.irrep_matrix(id, g.compose(a, b));
                        let rhs = matmul(&ma, &g.irrep_matrix(id, b), s);
                        for (x, y) in lhs.iter().zip(&rhs) {
                            assert!((x - y).abs() < 1e-12, "{g} {id:?} {a} {b}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn irrep_counts_match_group_order() {
        // Σ dim² over irreps, weighting complex-type ones by 1/2, is |G|.
        for g in [
            Group::Cyclic(1),
            Group::Cyclic(6),
            Group::Cyclic(7),
            Group::Dihedral(4),
            Group::Dihedral(7),
        ] {
            let total: usize = g
                .irreps()
                .iter()
                .map(|&i| {
                    let s = g.irrep_size(i);
                    if g.irrep_is_complex(i) { s } else { s * s }
                })
                .sum();
            assert_eq!(total, g.order(), "{g}");
        }
    }

    #[test]
    fn standard_irrep_matches_conventions() {
        // ρ1(90°) maps (1, 0) to (0, 1): CCW rotation of (u, v) = (x, y).
        let c4 = Group::Cyclic(4);
        let m = c4.irrep_matrix(IrrepId::cyclic(1), GroupElement::rotation(1));
        assert!((m[0]).abs() < 1e-12 && (m[2] - 1.0).abs() < 1e-12);
        // D_N mirror negates x.
        let d4 = Group::Dihedral(4);
        let f = d4.irrep_matrix(IrrepId::dihedral(1, 1), GroupElement::flipped(0));
        assert_eq!(f, vec![-1.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn parses_group_names() {
        assert_eq!("C8".parse::<Group>().unwrap(), Group::Cyclic(8));
        assert_eq!("d4".parse::<Group>().unwrap(), Group::Dihedral(4));
        let err = "X3".parse::<Group>().unwrap_err().to_string();
        assert!(err.contains("X3") && err.contains("C<N>"), "{err}");
        assert!("C0".parse::<Group>().is_err());
    }

    #[test]
    fn grid_exactness() {
        let c8 = Group::Cyclic(8);
        assert!(c8.is_grid_exact(GroupElement::rotation(2)));
        assert!(!c8.is_grid_exact(GroupElement::rotation(1)));
        assert!(Group::Dihedral(4).is_grid_exact(GroupElement::flipped(3)));
    }
}
