//! Pointwise layers: ReLU, max pooling over space, and group pooling (max
//! over each field's channels). They commute with the group action exactly
//! when every field's representation permutes channels (trivial and regular
//! fields), which their constructors check.

use burn::module::Module;
use burn::tensor::Tensor;
use burn::tensor::activation::relu;
use burn::tensor::module::max_pool2d;
use burn::tensor::ops::MaxPoolOptions;

use crate::error::{NnError, Result};
use crate::field::{FieldType, GeometricTensor};

/// ReLU applied channel by channel.
#[derive(Module, Debug)]
pub struct ReLU {
    #[module(skip)]
    ty: FieldType,
}

impl ReLU {
    /// A ReLU on fields of type `ty` (all trivial or regular).
    pub fn new(ty: FieldType) -> Result<Self> {
        ty.check_pointwise("ReLU")?;
        Ok(Self { ty })
    }

    /// Field type of input and output.
    pub fn field_type(&self) -> &FieldType {
        &self.ty
    }

    /// # Shapes
    /// - input, output: `[batch, ty.size(), H, W]`
    pub fn forward(&self, input: GeometricTensor) -> Result<GeometricTensor> {
        input.expect_type(&self.ty, "ReLU::forward")?;
        GeometricTensor::new(relu(input.into_tensor()), self.ty.clone())
    }
}

/// Spatial max pooling channel by channel (e2cnn's `PointwiseMaxPool`).
#[derive(Module, Debug)]
pub struct PointwiseMaxPool {
    #[module(skip)]
    ty: FieldType,
    kernel_size: usize,
    stride: usize,
    padding: usize,
}

impl PointwiseMaxPool {
    /// Max pooling with a `kernel × kernel` window, stride = kernel, no padding.
    pub fn new(ty: FieldType, kernel_size: usize) -> Result<Self> {
        Self::with_options(ty, kernel_size, kernel_size, 0)
    }

    /// Max pooling with explicit stride and padding.
    pub fn with_options(
        ty: FieldType,
        kernel_size: usize,
        stride: usize,
        padding: usize,
    ) -> Result<Self> {
        ty.check_pointwise("PointwiseMaxPool")?;
        for (name, v) in [("kernel_size", kernel_size), ("stride", stride)] {
            if v == 0 {
                return Err(NnError::InvalidArgument {
                    context: "PointwiseMaxPool".into(),
                    name: name.into(),
                    value: "0".into(),
                    expected: "a value ≥ 1".into(),
                });
            }
        }
        Ok(Self {
            ty,
            kernel_size,
            stride,
            padding,
        })
    }

    /// Field type of input and output.
    pub fn field_type(&self) -> &FieldType {
        &self.ty
    }

    /// Window side.
    pub fn kernel_size(&self) -> usize {
        self.kernel_size
    }

    /// Stride.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Zero padding.
    pub fn padding(&self) -> usize {
        self.padding
    }

    /// Spatial output size for an input of side `size`.
    pub fn output_size(&self, size: usize) -> usize {
        (size + 2 * self.padding - self.kernel_size) / self.stride + 1
    }

    /// # Shapes
    /// - input: `[batch, ty.size(), H, W]`
    /// - output: `[batch, ty.size(), (H + 2p − k)/s + 1, (W + 2p − k)/s + 1]`
    pub fn forward(&self, input: GeometricTensor) -> Result<GeometricTensor> {
        input.expect_type(&self.ty, "PointwiseMaxPool::forward")?;
        let [_, _, h, w] = input.tensor().dims();
        if h + 2 * self.padding < self.kernel_size || w + 2 * self.padding < self.kernel_size {
            return Err(NnError::Shape {
                context: "PointwiseMaxPool::forward".into(),
                shape: input.tensor().dims().to_vec(),
                expected: format!(
                    "a spatial size of at least {} for the pooling window",
                    self.kernel_size
                ),
            });
        }
        GeometricTensor::new(self.pool(input.into_tensor()), self.ty.clone())
    }

    /// The pooling on a plain tensor (shared with the exported form).
    pub(crate) fn pool(&self, x: Tensor<4>) -> Tensor<4> {
        if self.padding == 0 {
            return crate::kernels::max_pool2d(x, self.kernel_size, self.stride);
        }
        max_pool2d(
            x,
            MaxPoolOptions::new([self.kernel_size; 2])
                .with_stride([self.stride; 2])
                .with_padding([self.padding; 2]),
        )
    }
}

/// Max over the channels of each field: a regular field becomes one
/// invariant (trivial) channel, a trivial field stays as it is.
#[derive(Module, Debug)]
pub struct GroupPooling {
    #[module(skip)]
    in_type: FieldType,
    #[module(skip)]
    out_type: FieldType,
    /// `(first channel, number of fields, channels per field)` runs of equal size.
    #[module(skip)]
    runs: Vec<(usize, usize, usize)>,
}

impl GroupPooling {
    /// Group pooling of fields of type `in_type` (all trivial or regular).
    pub fn new(in_type: FieldType) -> Result<Self> {
        in_type.check_pointwise("GroupPooling")?;
        let out_type = FieldType::trivial(in_type.gspace(), in_type.len());
        Ok(Self {
            runs: field_runs(&in_type),
            in_type,
            out_type,
        })
    }

    /// Input field type.
    pub fn in_type(&self) -> &FieldType {
        &self.in_type
    }

    /// Output field type: one trivial field per input field.
    pub fn out_type(&self) -> &FieldType {
        &self.out_type
    }

    /// # Shapes
    /// - input: `[batch, in_type.size(), H, W]`
    /// - output: `[batch, in_type.len(), H, W]`
    pub fn forward(&self, input: GeometricTensor) -> Result<GeometricTensor> {
        input.expect_type(&self.in_type, "GroupPooling::forward")?;
        GeometricTensor::new(
            group_max(input.into_tensor(), &self.runs),
            self.out_type.clone(),
        )
    }

    /// The runs of equal-size fields (shared with the exported form).
    pub(crate) fn runs(&self) -> &[(usize, usize, usize)] {
        &self.runs
    }
}

/// Consecutive fields of equal size, as `(first channel, fields, size)`.
fn field_runs(ty: &FieldType) -> Vec<(usize, usize, usize)> {
    let mut runs: Vec<(usize, usize, usize)> = Vec::new();
    let mut channel = 0;
    for r in ty.reprs() {
        match runs.last_mut() {
            Some((_, n, s)) if *s == r.size() => *n += 1,
            _ => runs.push((channel, 1, r.size())),
        }
        channel += r.size();
    }
    runs
}

/// Max over the channels of each field; `runs` as in [`field_runs`].
pub(crate) fn group_max(x: Tensor<4>, runs: &[(usize, usize, usize)]) -> Tensor<4> {
    let [b, _, h, w] = x.dims();
    let parts: Vec<Tensor<4>> = runs
        .iter()
        .map(|&(start, fields, size)| {
            let run = x.clone().narrow(1, start, fields * size);
            if size == 1 {
                run
            } else {
                run.reshape([b, fields, size, h * w])
                    .max_dim(2)
                    .reshape([b, fields, h, w])
            }
        })
        .collect();
    if parts.len() == 1 {
        parts.into_iter().next().expect("one run")
    } else {
        Tensor::cat(parts, 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gspace::GSpace;
    use burn::tensor::{Device, TensorData};

    #[test]
    fn pointwise_layers_reject_irrep_fields() {
        let gs = GSpace::rot2d_on_r2(8).unwrap();
        let ty = FieldType::parse(gs, "2xregular+1xirrep1").unwrap();
        let err = ReLU::new(ty.clone()).unwrap_err().to_string();
        assert!(err.contains("field 2") && err.contains("irrep1"), "{err}");
        assert!(PointwiseMaxPool::new(ty.clone(), 2).is_err());
        assert!(GroupPooling::new(ty).is_err());
    }

    #[test]
    fn group_pooling_takes_the_max_of_each_field() {
        let device = Device::flex();
        let gs = GSpace::rot2d_on_r2(4).unwrap();
        let ty = FieldType::parse(gs, "regular+trivial+regular").unwrap();
        let vals: Vec<f32> = vec![1., 5., 2., 0., 7., -1., -2., -3., -0.5];
        let x = Tensor::<4>::from_data(TensorData::new(vals, [1, 9, 1, 1]), &device);
        let pool = GroupPooling::new(ty.clone()).unwrap();
        let y = pool.forward(GeometricTensor::new(x, ty).unwrap()).unwrap();
        assert_eq!(y.ty().to_string(), "3xtrivial");
        assert_eq!(
            y.into_tensor()
                .into_data()
                .try_into_vec_as::<f32>()
                .unwrap(),
            vec![5., 7., -0.5]
        );
    }
}
