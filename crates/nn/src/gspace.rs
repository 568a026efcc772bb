//! The space the features live on: the pixel plane ℝ² acted on by C_N or D_N
//! (e2cnn's `GSpace`), and that action on images.
//!
//! Image convention (docs/conventions.md §Images): pixel (row, col), row 0 at
//! the top; the plane point of a pixel is (x, y) = (col − c, c − row) with c
//! the image centre, so "rotate by θ" is counter-clockwise as displayed and
//! 90° is exactly `numpy.rot90(k=1)` on the last two axes. The mirror reverses
//! columns.

use burn::tensor::ops::{GridSampleOptions, GridSamplePaddingMode, InterpolateMode};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::error::{NnError, Result};
use crate::field::FieldType;
use crate::group::{Group, GroupElement, IrrepId};
use crate::repr::Representation;

/// The plane with the rotations (and mirrors) of a finite group acting on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct GSpace {
    group: Group,
}

impl GSpace {
    /// ℝ² with the rotations C_N (e2cnn's `Rot2dOnR2(N)`), N ≥ 1.
    pub fn rot2d_on_r2(n: usize) -> Result<Self> {
        Ok(Self {
            group: Group::cyclic(n)?,
        })
    }

    /// ℝ² with rotations and left–right mirrors D_N (e2cnn's
    /// `FlipRot2dOnR2(N)` with its default vertical mirror axis), N ≥ 1.
    ///
    /// The mirror is the reflection in the line at angle π/2 (x ↦ −x), which
    /// on images reverses the columns, exactly as e2cnn's default
    /// `axis = π/2` does. One difference of frame, invisible in parameter
    /// counts and field types: e2cnn's 2-dim irreps represent that mirror by
    /// diag(1, −1) (their first coordinate lies along the axis), ours by
    /// diag(−1, 1), so that irrep (1, 1) acts on plane vectors (x, y) as
    /// they are; the two are conjugate by a quarter turn, and [`crate::basis`]
    /// maps e2cnn's kernels through it. A plane vector handed to e2cnn's
    /// `irrep(1, 1)` must therefore be written (y, −x).
    pub fn flip_rot2d_on_r2(n: usize) -> Result<Self> {
        Ok(Self {
            group: Group::dihedral(n)?,
        })
    }

    /// The gspace of an existing group.
    pub fn new(group: Group) -> Self {
        Self { group }
    }

    /// The fibre group.
    pub fn group(&self) -> Group {
        self.group
    }

    /// The trivial representation (a scalar field).
    pub fn trivial_repr(&self) -> Representation {
        Representation::trivial(self.group)
    }

    /// The regular representation (one channel per group element).
    pub fn regular_repr(&self) -> Representation {
        Representation::regular(self.group)
    }

    /// An irrep by id.
    pub fn irrep(&self, id: IrrepId) -> Result<Representation> {
        Representation::irrep(self.group, id)
    }

    /// The standard action on vectors (x, y): irrep 1 of C_N (N ≥ 3) or
    /// (1, 1) of D_N (N ≥ 3). This is how an action's (dx, dy) transforms.
    pub fn standard_repr(&self) -> Result<Representation> {
        let id = match self.group {
            Group::Cyclic(_) => IrrepId::cyclic(1),
            Group::Dihedral(_) => IrrepId::dihedral(1, 1),
        };
        self.irrep(id)
    }

    /// The determinant representation g ↦ det g ∈ {±1}: a pseudo-scalar,
    /// invariant under rotations and negated by mirrors. It is how a turn
    /// about the axis normal to the plane transforms (an action's dθ): a
    /// mirrored scene turns the other way. For C_N (no mirrors) it is the
    /// trivial representation itself, so a C_N field type that uses it is
    /// the same type as one written with `trivial`; for D_N it is irrep
    /// (1, 0) (e2cnn's `irrep(1, 0)`: rotations act trivially, the mirror
    /// by −1).
    pub fn pseudoscalar_repr(&self) -> Representation {
        match self.group {
            Group::Cyclic(_) => self.trivial_repr(),
            Group::Dihedral(_) => self
                .irrep(IrrepId::dihedral(1, 0))
                .expect("every D_N has irrep (1, 0)"),
        }
    }

    /// Parses a field type such as `8xregular+3xtrivial+1xirrep1`
    /// (see [`FieldType::parse`]).
    pub fn parse_type(&self, spec: &str) -> Result<FieldType> {
        FieldType::parse(*self, spec)
    }

    /// The image of the plane point (x, y) under `g`.
    pub fn act_on_point(&self, g: GroupElement, x: f64, y: f64) -> (f64, f64) {
        let (s, c) = self.group.angle(g).sin_cos();
        let (xr, yr) = (c * x - s * y, s * x + c * y);
        if g.flip { (-xr, yr) } else { (xr, yr) }
    }

    /// Moves every channel image of `images` (`[batch, channels, H, W]`,
    /// H = W) by `g`: `out(p) = in(g⁻¹ p)`. Rotations by multiples of 90° and
    /// mirrors permute pixels exactly; other angles resample bilinearly about
    /// the image centre with zeros outside.
    pub fn transform_images(&self, images: Tensor<4>, g: GroupElement) -> Result<Tensor<4>> {
        let [b, _c, h, w] = images.dims();
        if h != w {
            return Err(NnError::Shape {
                context: format!("GSpace({})::transform_images", self.group),
                shape: images.dims().to_vec(),
                expected: "square images (H = W) so that rotations map the grid onto itself".into(),
            });
        }
        if !self.group.contains(g) {
            return Err(NnError::InvalidArgument {
                context: "GSpace::transform_images".into(),
                name: "element".into(),
                value: g.to_string(),
                expected: format!("an element of {}", self.group),
            });
        }
        let rotated = if self.group.is_grid_exact(g) {
            let quarter_turns = 4 * g.rotation / self.group.rotation_order();
            (0..quarter_turns).fold(images, |t, _| rot90(t))
        } else {
            let angle = self.group.angle(g);
            rotate_bilinear(images, angle, b, h)
        };
        Ok(if g.flip { rotated.flip([3]) } else { rotated })
    }
}

/// One counter-clockwise quarter turn as displayed: `out[r][c] = in[c][H−1−r]`.
pub(crate) fn rot90(t: Tensor<4>) -> Tensor<4> {
    t.flip([3]).swap_dims(2, 3)
}

/// Counter-clockwise rotation by `angle` about the image centre, bilinear,
/// zeros outside the source image.
pub fn rotate_bilinear(images: Tensor<4>, angle: f64, batch: usize, size: usize) -> Tensor<4> {
    let device = images.device();
    let grid = rotation_grid(angle, size, &device);
    let grid = grid.expand([batch, size, size, 2]);
    images.grid_sample_2d(
        grid,
        GridSampleOptions::new(InterpolateMode::Bilinear)
            .with_padding_mode(GridSamplePaddingMode::Zeros)
            .with_align_corners(false),
    )
}

/// The sampling grid (`[1, H, W, 2]`, normalised, x then y) that pulls each
/// output pixel from its pre-image under a rotation by `angle`.
fn rotation_grid(angle: f64, size: usize, device: &Device) -> Tensor<4> {
    let m = (size as f64 - 1.0) / 2.0;
    let (s, c) = angle.sin_cos();
    let mut data = Vec::with_capacity(size * size * 2);
    for row in 0..size {
        for col in 0..size {
            let (x, y) = (col as f64 - m, m - row as f64);
            // pre-image: rotate by −angle
            let (xs, ys) = (c * x + s * y, -s * x + c * y);
            let (col_s, row_s) = (xs + m, m - ys);
            data.push(((2.0 * col_s + 1.0) / size as f64 - 1.0) as f32);
            data.push(((2.0 * row_s + 1.0) / size as f64 - 1.0) as f32);
        }
    }
    Tensor::from_data(TensorData::new(data, [1, size, size, 2]), device)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_tensor(h: usize, device: &Device) -> Tensor<4> {
        let data: Vec<f32> = (0..h * h).map(|i| i as f32).collect();
        Tensor::from_data(TensorData::new(data, [1, 1, h, h]), device)
    }

    fn values(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_into_vec_as::<f32>().unwrap()
    }

    #[test]
    fn quarter_turn_is_numpy_rot90() {
        let device = Device::flex();
        let h = 5;
        let out = values(rot90(grid_tensor(h, &device)));
        for r in 0..h {
            for c in 0..h {
                assert_eq!(out[r * h + c], (c * h + (h - 1 - r)) as f32);
            }
        }
    }

    #[test]
    fn bilinear_quarter_turn_matches_exact_one() {
        let device = Device::flex();
        let h = 6;
        let exact = values(rot90(grid_tensor(h, &device)));
        let interp = values(rotate_bilinear(
            grid_tensor(h, &device),
            std::f64::consts::FRAC_PI_2,
            1,
            h,
        ));
        for (a, b) in exact.iter().zip(&interp) {
            assert!((a - b).abs() < 1e-3, "{a} vs {b}");
        }
    }

    #[test]
    fn mirror_reverses_columns_and_composes_after_rotation() {
        let device = Device::flex();
        let gs = GSpace::flip_rot2d_on_r2(4).unwrap();
        let h = 4;
        let g = GroupElement::flipped(1);
        let out = values(gs.transform_images(grid_tensor(h, &device), g).unwrap());
        let rot = values(rot90(grid_tensor(h, &device)));
        for r in 0..h {
            for c in 0..h {
                assert_eq!(out[r * h + c], rot[r * h + (h - 1 - c)]);
            }
        }
        // pixel action agrees with the point action
        let (x, y) = gs.act_on_point(g, 1.0, 0.0);
        assert!((x - 0.0).abs() < 1e-12 && (y - 1.0).abs() < 1e-12);
        let (x, y) = gs.act_on_point(GroupElement::flipped(0), 1.0, 2.0);
        assert_eq!((x, y), (-1.0, 2.0));
    }

    /// The pseudo-scalar acts by the determinant of each element's action on
    /// the plane (−1 exactly for the mirrors), and is the trivial
    /// representation itself for the cyclic groups.
    #[test]
    fn pseudoscalar_is_the_determinant_of_the_plane_action() {
        for group in [
            Group::Cyclic(4),
            Group::Cyclic(8),
            Group::Dihedral(1),
            Group::Dihedral(4),
            Group::Dihedral(8),
        ] {
            let gs = GSpace::new(group);
            let rep = gs.pseudoscalar_repr();
            assert_eq!(rep.size(), 1);
            assert_eq!(rep.is_trivial(), !group.has_flips(), "{group}");
            for g in group.elements() {
                let (a, c) = gs.act_on_point(g, 1.0, 0.0);
                let (b, d) = gs.act_on_point(g, 0.0, 1.0);
                let det = a * d - b * c;
                assert!((rep.matrix(g)[0] - det).abs() < 1e-12, "{group} {g}");
                assert_eq!(det < 0.0, g.flip);
            }
        }
        let d4 = GSpace::flip_rot2d_on_r2(4).unwrap();
        assert_eq!(d4.pseudoscalar_repr().name(), "irrep1,0");
        let c8 = GSpace::rot2d_on_r2(8).unwrap();
        assert_eq!(c8.pseudoscalar_repr(), c8.trivial_repr());
    }

    /// Mirrors of images follow e2cnn's `FlipRot2dOnR2(N)` with its default
    /// axis π/2: e2cnn reverses the rows and rotates by 2·axis = π, which is
    /// the column reversal here (x ↦ −x, the mirror in the vertical axis).
    #[test]
    fn mirror_of_an_image_is_e2cnns_default_axis() {
        let device = Device::flex();
        let gs = GSpace::flip_rot2d_on_r2(4).unwrap();
        let h = 3;
        let x = grid_tensor(h, &device);
        let mirrored = values(
            gs.transform_images(x.clone(), GroupElement::flipped(0))
                .unwrap(),
        );
        // e2cnn: rows reversed, then rotated by π (= rows and columns reversed).
        let e2cnn = values(x.flip([2]).flip([2, 3]));
        assert_eq!(mirrored, e2cnn);
        assert_eq!(mirrored, vec![2., 1., 0., 5., 4., 3., 8., 7., 6.]);
    }
}
