//! Field types (sequences of representations, one per feature field) and the
//! geometric tensor that carries a tensor together with its type, so every
//! layer can refuse an input of the wrong type instead of silently breaking
//! equivariance.

use std::fmt;
use std::ops::Add;
use std::sync::Arc;

use burn::tensor::{Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::error::{NnError, Result};
use crate::group::{Group, GroupElement, IrrepId};
use crate::gspace::GSpace;
use crate::repr::Representation;

/// The most copies one `NxNAME` term of [`FieldType::parse`] accepts: far
/// beyond any network's width, and refused before the copies are made.
pub const MAX_COPIES: usize = 65_536;

/// The type of a feature map: its channels split into fields, each
/// transforming by one representation. Cheap to clone (the list is shared).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FieldType {
    gspace: GSpace,
    reprs: Arc<Vec<Representation>>,
}

impl PartialEq for FieldType {
    fn eq(&self, other: &Self) -> bool {
        self.gspace == other.gspace
            && (Arc::ptr_eq(&self.reprs, &other.reprs) || self.reprs == other.reprs)
    }
}

impl FieldType {
    /// A field type from its representations, which must all belong to the
    /// gspace's group.
    pub fn new(gspace: GSpace, reprs: Vec<Representation>) -> Result<Self> {
        for r in &reprs {
            if r.group() != gspace.group() {
                return Err(NnError::GroupMismatch {
                    context: format!("field type with representation `{}`", r.name()),
                    expected: gspace.group().to_string(),
                    found: r.group().to_string(),
                });
            }
        }
        Ok(Self {
            gspace,
            reprs: Arc::new(reprs),
        })
    }

    /// `count` copies of one representation.
    pub fn repeated(gspace: GSpace, repr: Representation, count: usize) -> Result<Self> {
        Self::new(gspace, vec![repr; count])
    }

    /// `count` trivial (scalar) fields.
    pub fn trivial(gspace: GSpace, count: usize) -> Self {
        Self::repeated(gspace, gspace.trivial_repr(), count).expect("same group")
    }

    /// `count` regular fields.
    pub fn regular(gspace: GSpace, count: usize) -> Self {
        Self::repeated(gspace, gspace.regular_repr(), count).expect("same group")
    }

    /// Parses `NxNAME` terms joined by `+`, e.g. `64xregular+3xtrivial+1xirrep1`
    /// (a bare `NAME` means one field). Names: `trivial`, `regular`, and the
    /// irreps — `irrepK` (K = 0..=N/2) for C_N, `irrepJ,K` (J ∈ {0, 1}) for D_N,
    /// where `irrep1` / `irrep1,1` is the standard action on vectors (x, y).
    pub fn parse(gspace: GSpace, spec: &str) -> Result<Self> {
        let group = gspace.group();
        let fail = |reason: String| NnError::ParseFieldType {
            spec: spec.to_string(),
            group: group.to_string(),
            reason,
            valid: valid_names(group),
        };
        let mut reprs = Vec::new();
        if spec.trim().is_empty() {
            return Err(fail("the type is empty".into()));
        }
        for term in spec.split('+') {
            let term = term.trim();
            let (count, name) = match term.split_once(['x', 'X']) {
                Some((n, name))
                    if !n.is_empty() && n.trim().chars().all(|c| c.is_ascii_digit()) =>
                {
                    let count: usize = n
                        .trim()
                        .parse()
                        .map_err(|_| fail(format!("bad count in `{term}`")))?;
                    (count, name.trim())
                }
                _ => (1, term),
            };
            if count == 0 {
                return Err(fail(format!("zero copies in `{term}`")));
            }
            if count > MAX_COPIES {
                return Err(fail(format!(
                    "{count} copies in `{term}`, at most {MAX_COPIES}"
                )));
            }
            let repr = repr_by_name(gspace, name)
                .ok_or_else(|| fail(format!("unknown representation `{name}` in `{term}`")))?;
            reprs.extend(std::iter::repeat_n(repr, count));
        }
        Self::new(gspace, reprs)
    }

    /// The gspace.
    pub fn gspace(&self) -> GSpace {
        self.gspace
    }

    /// The fibre group.
    pub fn group(&self) -> Group {
        self.gspace.group()
    }

    /// The representations, one per field.
    pub fn reprs(&self) -> &[Representation] {
        &self.reprs
    }

    /// Number of fields.
    pub fn len(&self) -> usize {
        self.reprs.len()
    }

    /// Whether the type has no fields.
    pub fn is_empty(&self) -> bool {
        self.reprs.is_empty()
    }

    /// Total number of channels.
    pub fn size(&self) -> usize {
        self.reprs.iter().map(|r| r.size()).sum()
    }

    /// First channel of each field.
    pub fn offsets(&self) -> Vec<usize> {
        let mut off = 0;
        self.reprs
            .iter()
            .map(|r| {
                let o = off;
                off += r.size();
                o
            })
            .collect()
    }

    /// Number of trivial irreps over all fields.
    pub fn trivial_count(&self) -> usize {
        self.reprs.iter().map(|r| r.trivial_count()).sum()
    }

    /// The concatenation `self + other`, or an error on different groups.
    pub fn concat(&self, other: &FieldType) -> Result<FieldType> {
        if self.gspace != other.gspace {
            return Err(NnError::GroupMismatch {
                context: format!("concatenating field types {self} and {other}"),
                expected: self.group().to_string(),
                found: other.group().to_string(),
            });
        }
        let mut reprs = self.reprs.as_ref().clone();
        reprs.extend(other.reprs.iter().cloned());
        Ok(Self {
            gspace: self.gspace,
            reprs: Arc::new(reprs),
        })
    }

    /// Errors unless every field's representation permutes channels.
    pub fn check_pointwise(&self, context: &str) -> Result<()> {
        match self.reprs.iter().position(|r| !r.is_pointwise()) {
            None => Ok(()),
            Some(index) => Err(NnError::NotPointwise {
                context: context.to_string(),
                index,
                repr: self.reprs[index].name().to_string(),
            }),
        }
    }

    /// The block-diagonal matrix of `g` on all channels, row-major `size × size`.
    pub fn fibre_matrix(&self, g: GroupElement) -> Vec<f64> {
        let n = self.size();
        let mut out = vec![0.0; n * n];
        let mut off = 0;
        for r in self.reprs.iter() {
            let s = r.size();
            let m = r.matrix(g);
            for i in 0..s {
                for j in 0..s {
                    out[(off + i) * n + off + j] = m[i * s + j];
                }
            }
            off += s;
        }
        out
    }
}

/// `a + b` concatenates the fields of two types.
///
/// # Panics
/// If the types belong to different groups; use [`FieldType::concat`] to get
/// an error instead.
impl Add for FieldType {
    type Output = FieldType;

    fn add(self, rhs: FieldType) -> FieldType {
        self.concat(&rhs).unwrap_or_else(|e| panic!("{e}"))
    }
}

impl<'a> Add<&'a FieldType> for &'a FieldType {
    type Output = FieldType;

    fn add(self, rhs: &'a FieldType) -> FieldType {
        self.concat(rhs).unwrap_or_else(|e| panic!("{e}"))
    }
}

impl fmt::Display for FieldType {
    /// Run-length form, e.g. `8xregular+1xirrep1+3xtrivial`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.reprs.is_empty() {
            return f.write_str("(empty)");
        }
        let mut first = true;
        let mut i = 0;
        while i < self.reprs.len() {
            let mut j = i + 1;
            while j < self.reprs.len() && self.reprs[j] == self.reprs[i] {
                j += 1;
            }
            if !first {
                f.write_str("+")?;
            }
            write!(f, "{}x{}", j - i, self.reprs[i].name())?;
            first = false;
            i = j;
        }
        Ok(())
    }
}

fn repr_by_name(gspace: GSpace, name: &str) -> Option<Representation> {
    let group = gspace.group();
    match name {
        "trivial" => return Some(gspace.trivial_repr()),
        "regular" => return Some(gspace.regular_repr()),
        _ => {}
    }
    group
        .irreps()
        .into_iter()
        .find(|&id| group.irrep_name(id) == name)
        .map(|id| gspace.irrep(id).expect("listed irrep"))
}

fn valid_names(group: Group) -> String {
    let mut names = vec!["trivial".to_string(), "regular".to_string()];
    names.extend(
        group
            .irreps()
            .into_iter()
            .map(|id: IrrepId| group.irrep_name(id)),
    );
    names.join(", ")
}

/// A `[batch, channels, H, W]` tensor together with the field type of its
/// channels.
#[derive(Clone, Debug)]
pub struct GeometricTensor {
    tensor: Tensor<4>,
    ty: FieldType,
}

impl GeometricTensor {
    /// Wraps `tensor`, checking that its channel count equals `ty.size()`.
    pub fn new(tensor: Tensor<4>, ty: FieldType) -> Result<Self> {
        let dims = tensor.dims();
        if dims[1] != ty.size() {
            return Err(NnError::Shape {
                context: "GeometricTensor::new".into(),
                shape: dims.to_vec(),
                expected: format!("{} channels for field type {ty}", ty.size()),
            });
        }
        Ok(Self { tensor, ty })
    }

    /// The underlying tensor.
    pub fn tensor(&self) -> &Tensor<4> {
        &self.tensor
    }

    /// The underlying tensor, by value.
    pub fn into_tensor(self) -> Tensor<4> {
        self.tensor
    }

    /// The field type.
    pub fn ty(&self) -> &FieldType {
        &self.ty
    }

    /// Errors unless this tensor has field type `expected`.
    pub fn expect_type(&self, expected: &FieldType, context: &str) -> Result<()> {
        if &self.ty == expected {
            Ok(())
        } else {
            Err(NnError::TypeMismatch {
                context: context.to_string(),
                expected: expected.to_string(),
                found: self.ty.to_string(),
            })
        }
    }

    /// The transformed field `(g·f)(p) = ρ(g) f(g⁻¹ p)`: images moved by `g`
    /// (see [`GSpace::transform_images`]), channels mixed by the fibre
    /// representation.
    pub fn transform(&self, g: GroupElement) -> Result<Self> {
        let moved = self.ty.gspace().transform_images(self.tensor.clone(), g)?;
        let tensor = apply_fibre(moved, &self.ty.fibre_matrix(g), self.ty.size());
        Ok(Self {
            tensor,
            ty: self.ty.clone(),
        })
    }

    /// The direct sum: channels concatenated, types concatenated.
    pub fn directsum(parts: Vec<GeometricTensor>) -> Result<Self> {
        let mut iter = parts.iter();
        let first = iter.next().ok_or_else(|| NnError::InvalidArgument {
            context: "GeometricTensor::directsum".into(),
            name: "parts".into(),
            value: "[]".into(),
            expected: "at least one tensor".into(),
        })?;
        let mut ty = first.ty.clone();
        for p in iter {
            ty = ty.concat(&p.ty)?;
        }
        let tensor = Tensor::cat(parts.into_iter().map(|p| p.tensor).collect(), 1);
        Self::new(tensor, ty)
    }
}

/// `out[:, i] = Σ_j m[i][j] x[:, j]` over the channel axis.
fn apply_fibre(x: Tensor<4>, m: &[f64], c: usize) -> Tensor<4> {
    let is_identity =
        (0..c).all(|i| (0..c).all(|j| m[i * c + j] == if i == j { 1.0 } else { 0.0 }));
    if is_identity {
        return x;
    }
    let [b, _, h, w] = x.dims();
    let mut mt = vec![0f32; c * c];
    for i in 0..c {
        for j in 0..c {
            mt[j * c + i] = m[i * c + j] as f32;
        }
    }
    let mt = Tensor::<2>::from_data(TensorData::new(mt, [c, c]), &x.device());
    x.permute([0, 2, 3, 1])
        .reshape([b * h * w, c])
        .matmul(mt)
        .reshape([b, h, w, c])
        .permute([0, 3, 1, 2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    fn c8() -> GSpace {
        GSpace::rot2d_on_r2(8).unwrap()
    }

    #[test]
    fn parses_and_prints_types() {
        let gs = c8();
        let t = FieldType::parse(gs, "64xregular+3xtrivial+1xirrep1").unwrap();
        assert_eq!(t.len(), 68);
        assert_eq!(t.size(), 64 * 8 + 3 + 2);
        assert_eq!(t.to_string(), "64xregular+3xtrivial+1xirrep1");
        assert_eq!(FieldType::parse(gs, "trivial").unwrap().size(), 1);
        let d4 = GSpace::flip_rot2d_on_r2(4).unwrap();
        let t = FieldType::parse(d4, "2xirrep1,1+regular").unwrap();
        assert_eq!(t.size(), 2 * 2 + 8);
    }

    #[test]
    fn parse_errors_list_valid_names() {
        let err = FieldType::parse(c8(), "2xtrivial+4xvector")
            .unwrap_err()
            .to_string();
        assert!(err.contains("vector"), "{err}");
        assert!(err.contains("irrep4") && err.contains("regular"), "{err}");
        assert!(FieldType::parse(c8(), "0xtrivial").is_err());
        assert!(FieldType::parse(c8(), "irrep5").is_err());
        assert!(FieldType::parse(c8(), "").is_err());
    }

    #[test]
    fn concatenation_and_mismatch() {
        let gs = c8();
        let a = FieldType::regular(gs, 2);
        let b = FieldType::trivial(gs, 3);
        let ab = &a + &b;
        assert_eq!(ab.size(), 19);
        assert_eq!(ab.offsets(), vec![0, 8, 16, 17, 18]);
        let other = FieldType::trivial(GSpace::rot2d_on_r2(4).unwrap(), 1);
        assert!(a.concat(&other).is_err());
    }

    #[test]
    fn geometric_tensor_checks_channels_and_type() {
        let device = Device::flex();
        let gs = c8();
        let ty = FieldType::regular(gs, 2);
        let x = Tensor::<4>::zeros([1, 15, 4, 4], &device);
        let err = GeometricTensor::new(x, ty.clone()).unwrap_err().to_string();
        assert!(err.contains("16 channels"), "{err}");
        let x = GeometricTensor::new(Tensor::<4>::zeros([1, 16, 4, 4], &device), ty).unwrap();
        let err = x
            .expect_type(&FieldType::trivial(gs, 16), "test")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("expected 16xtrivial, found 2xregular"),
            "{err}"
        );
    }

    #[test]
    fn transform_is_a_group_action() {
        let device = Device::flex();
        let gs = GSpace::flip_rot2d_on_r2(4).unwrap();
        let ty = FieldType::parse(gs, "regular+irrep1,1+irrep1,0").unwrap();
        let n = ty.size();
        let data: Vec<f32> = (0..2 * n * 16)
            .map(|i| ((i * 37 % 11) as f32) - 5.0)
            .collect();
        let x = GeometricTensor::new(
            Tensor::from_data(TensorData::new(data, [2, n, 4, 4]), &device),
            ty,
        )
        .unwrap();
        let group = gs.group();
        for a in group.elements() {
            for b in group.elements() {
                let ab = x.transform(b).unwrap().transform(a).unwrap();
                let direct = x.transform(group.compose(a, b)).unwrap();
                let diff = (ab.into_tensor() - direct.into_tensor())
                    .abs()
                    .max()
                    .into_scalar::<f32>();
                assert!(diff < 1e-5, "{a} {b}: {diff}");
            }
        }
    }
}
