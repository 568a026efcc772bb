//! Steerable equivariant CNN layers for the groups C_N and D_N on burn, in the
//! style and function space of e2cnn (Weiler & Cesa, 2019).
//! Depends on no other equirl crate: it knows nothing of tasks or RL.
//!
//! - [`group`], [`repr`]: C_N, D_N, their irreps, regular representations,
//!   direct sums and changes of basis.
//! - [`gspace`], [`field`]: the plane acted on by a group, field types and
//!   geometric tensors that carry their type.
//! - [`basis`], [`conv`]: the steerable kernel basis (e2cnn's defaults) and
//!   `R2Conv`, with export to plain convolutions.
//! - [`pointwise`], [`sequential`]: ReLU, max pooling, group pooling, stacks.
//! - [`check`]: `check_equivariance` for any crate's tests.
//! - [`kernels`]: our own im2col + GEMM convolution and max-pooling on Flex
//!   (burn backend extensions, burn's own ops elsewhere and as reference).
//! - [`bench`]: the paper's reference encoder/actor and their timings.
//!
//! Nothing here depends on a particular backend: tensors are `Tensor<D>` on
//! any `burn::tensor::Device`.
//!
//! # Example
//!
//! ```
//! use burn::tensor::{Device, Distribution, Tensor};
//! use equirl_nn::{CheckOptions, GSpace, GeometricTensor, R2ConvConfig, check_equivariance};
//!
//! let device = Device::flex();
//! let c8 = GSpace::rot2d_on_r2(8)?;
//! let conv = R2ConvConfig::new(c8.parse_type("2xtrivial")?, c8.parse_type("8xregular")?, 3)
//!     .with_padding(1)
//!     .init(&device)?;
//! assert_eq!(conv.param_count(), 104); // e2cnn 0.2.3 gives the same
//! let x = Tensor::<4>::random([1, 2, 16, 16], Distribution::Normal(0.0, 1.0), &device);
//! let y = conv.forward(GeometricTensor::new(x, conv.in_type().clone())?)?;
//! assert_eq!(y.tensor().dims(), [1, 64, 16, 16]);
//! let report = check_equivariance(|x| conv.forward(x), conv.in_type(), &CheckOptions::default(), &device)?;
//! assert!(report.max_exact_rel() < 1e-4);
//! # Ok::<(), equirl_nn::NnError>(())
//! ```
#![warn(missing_docs)]
pub mod basis;
pub mod bench;
pub mod check;
pub mod conv;
pub mod error;
pub mod field;
pub mod group;
pub mod gspace;
pub mod kernels;
pub mod pointwise;
pub mod repr;
mod rng;
pub mod sequential;

pub use check::{
    CheckOptions, EquivarianceReport, InputSpec, check_equivariance, check_equivariance_multi,
};
pub use conv::{R2Conv, R2ConvConfig};
pub use error::{NnError, Result};
pub use field::{FieldType, GeometricTensor};
pub use group::{Group, GroupElement, IrrepId};
pub use gspace::GSpace;
pub use pointwise::{GroupPooling, PointwiseMaxPool, ReLU};
pub use repr::Representation;
pub use sequential::{EquivariantLayer, ExportedSequential, SequentialModule};
