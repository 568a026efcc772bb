//! Stacks of equivariant layers (e2cnn's `SequentialModule`) whose types are
//! checked to chain at construction, and their export to plain burn layers
//! for fast inference.

use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::nn::pool::MaxPool2d;
use burn::nn::{PaddingConfig2d, Relu};
use burn::tensor::Tensor;

use crate::conv::R2Conv;
use crate::error::{NnError, Result};
use crate::field::{FieldType, GeometricTensor};
use crate::pointwise::{GroupPooling, PointwiseMaxPool, ReLU, group_max};

/// One layer of a [`SequentialModule`].
#[derive(Module, Debug)]
#[expect(
    clippy::large_enum_variant,
    reason = "burn's Module derive has no Box<T> impl, and a stack holds only a handful of layers"
)]
pub enum EquivariantLayer {
    /// Steerable convolution.
    Conv(R2Conv),
    /// Pointwise ReLU.
    Relu(ReLU),
    /// Spatial max pooling.
    MaxPool(PointwiseMaxPool),
    /// Max over each field's channels.
    GroupPool(GroupPooling),
}

impl EquivariantLayer {
    /// Input field type.
    pub fn in_type(&self) -> &FieldType {
        match self {
            Self::Conv(l) => l.in_type(),
            Self::Relu(l) => l.field_type(),
            Self::MaxPool(l) => l.field_type(),
            Self::GroupPool(l) => l.in_type(),
        }
    }

    /// Output field type.
    pub fn out_type(&self) -> &FieldType {
        match self {
            Self::Conv(l) => l.out_type(),
            Self::Relu(l) => l.field_type(),
            Self::MaxPool(l) => l.field_type(),
            Self::GroupPool(l) => l.out_type(),
        }
    }

    /// Applies the layer.
    ///
    /// # Shapes
    /// - input: `[batch, in_type.size(), H, W]`
    /// - output: `[batch, out_type.size(), H', W']` (see each layer)
    pub fn forward(&self, x: GeometricTensor) -> Result<GeometricTensor> {
        match self {
            Self::Conv(l) => l.forward(x),
            Self::Relu(l) => l.forward(x),
            Self::MaxPool(l) => l.forward(x),
            Self::GroupPool(l) => l.forward(x),
        }
    }

    /// Spatial output size for an input of side `size`.
    pub fn output_size(&self, size: usize) -> usize {
        match self {
            Self::Conv(l) => l.output_size(size),
            Self::MaxPool(l) => l.output_size(size),
            Self::Relu(_) | Self::GroupPool(_) => size,
        }
    }

    /// The same map as a plain layer on tensors.
    pub fn export(&self) -> PlainLayer {
        match self {
            Self::Conv(l) => PlainLayer::Conv(l.export()),
            Self::Relu(_) => PlainLayer::Relu(Relu::new()),
            Self::MaxPool(l) => PlainLayer::MaxPool(MaxPool2d {
                stride: [l.stride(); 2],
                kernel_size: [l.kernel_size(); 2],
                padding: PaddingConfig2d::Explicit(
                    l.padding(),
                    l.padding(),
                    l.padding(),
                    l.padding(),
                ),
                dilation: [1, 1],
                ceil_mode: false,
            }),
            Self::GroupPool(l) => PlainLayer::GroupMax(GroupMax {
                runs: l.runs().to_vec(),
            }),
        }
    }
}

impl From<R2Conv> for EquivariantLayer {
    fn from(l: R2Conv) -> Self {
        Self::Conv(l)
    }
}

impl From<ReLU> for EquivariantLayer {
    fn from(l: ReLU) -> Self {
        Self::Relu(l)
    }
}

impl From<PointwiseMaxPool> for EquivariantLayer {
    fn from(l: PointwiseMaxPool) -> Self {
        Self::MaxPool(l)
    }
}

impl From<GroupPooling> for EquivariantLayer {
    fn from(l: GroupPooling) -> Self {
        Self::GroupPool(l)
    }
}

/// Layers applied in order; each one's output type is the next one's input type.
#[derive(Module, Debug)]
pub struct SequentialModule {
    /// The layers, in order.
    pub layers: Vec<EquivariantLayer>,
}

impl SequentialModule {
    /// Chains `layers`, checking that consecutive types match.
    pub fn new(layers: Vec<EquivariantLayer>) -> Result<Self> {
        if layers.is_empty() {
            return Err(NnError::InvalidArgument {
                context: "SequentialModule::new".into(),
                name: "layers".into(),
                value: "[]".into(),
                expected: "at least one layer".into(),
            });
        }
        for (i, pair) in layers.windows(2).enumerate() {
            if pair[0].out_type() != pair[1].in_type() {
                return Err(NnError::TypeMismatch {
                    context: format!("SequentialModule::new: input of layer {}", i + 1),
                    expected: pair[0].out_type().to_string(),
                    found: pair[1].in_type().to_string(),
                });
            }
        }
        Ok(Self { layers })
    }

    /// Input field type of the first layer.
    pub fn in_type(&self) -> &FieldType {
        self.layers[0].in_type()
    }

    /// Output field type of the last layer.
    pub fn out_type(&self) -> &FieldType {
        self.layers[self.layers.len() - 1].out_type()
    }

    /// Spatial output size for an input of side `size`.
    pub fn output_size(&self, size: usize) -> usize {
        self.layers.iter().fold(size, |s, l| l.output_size(s))
    }

    /// Applies the layers in order.
    ///
    /// # Shapes
    /// - input: `[batch, in_type.size(), H, W]`
    /// - output: `[batch, out_type.size(), output_size(H), output_size(W)]`
    pub fn forward(&self, x: GeometricTensor) -> Result<GeometricTensor> {
        self.layers.iter().try_fold(x, |x, l| l.forward(x))
    }

    /// Forward FLOPs (multiply–add = 2) of the convolutions for `batch`
    /// square inputs of side `size`.
    pub fn forward_flops(&self, batch: usize, size: usize) -> f64 {
        let mut s = size;
        let mut total = 0.0;
        for l in &self.layers {
            if let EquivariantLayer::Conv(c) = l {
                total += c.forward_flops(batch, s);
            }
            s = l.output_size(s);
        }
        total
    }

    /// The same network as plain burn layers (expanded filters, no type
    /// checks, no basis expansion): for inference after training.
    pub fn export(&self) -> ExportedSequential {
        ExportedSequential {
            layers: self.layers.iter().map(|l| l.export()).collect(),
        }
    }
}

/// Max over the channels of each field on a plain tensor: exported
/// [`GroupPooling`].
#[derive(Module, Debug)]
pub struct GroupMax {
    /// `(first channel, number of fields, channels per field)` runs.
    #[module(skip)]
    pub runs: Vec<(usize, usize, usize)>,
}

impl GroupMax {
    /// # Shapes
    /// - input: `[batch, Σ fields·size, H, W]`
    /// - output: `[batch, Σ fields, H, W]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        group_max(x, &self.runs)
    }
}

/// An exported layer.
#[derive(Module, Debug)]
pub enum PlainLayer {
    /// Convolution with the expanded filter.
    Conv(Conv2d),
    /// ReLU.
    Relu(Relu),
    /// Max pooling.
    MaxPool(MaxPool2d),
    /// Max over field channels.
    GroupMax(GroupMax),
}

impl PlainLayer {
    /// # Shapes
    /// - input: `[batch, C, H, W]`, output: `[batch, C', H', W']`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            Self::Conv(l) => l.forward(x),
            Self::Relu(l) => l.forward(x),
            Self::MaxPool(l) => l.forward(x),
            Self::GroupMax(l) => l.forward(x),
        }
    }
}

/// A [`SequentialModule`] exported to plain burn layers.
#[derive(Module, Debug)]
pub struct ExportedSequential {
    /// The layers, in order.
    pub layers: Vec<PlainLayer>,
}

impl ExportedSequential {
    /// # Shapes
    /// - input: `[batch, C_in, H, W]`, output: `[batch, C_out, H', W']`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.layers.iter().fold(x, |x, l| l.forward(x))
    }
}
