//! Steerable equivariant CNN layers for the groups C_N and D_N on burn, in the
//! style and function space of e2cnn (Weiler & Cesa, 2019).
//!
//! - [`group`], [`repr`]: C_N, D_N, their irreps, regular representations,
//!   direct sums and changes of basis.
//! - [`gspace`], [`field`]: the plane acted on by a group, field types and
//!   geometric tensors that carry their type.
//! - [`basis`], [`conv`]: the steerable kernel basis (e2cnn's defaults) and
//!   `R2Conv`, with export to plain convolutions.
//! - [`pointwise`], [`sequential`]: ReLU, max pooling, group pooling, stacks.
//! - [`check`]: `check_equivariance` for any crate's tests.
//! - [`bench`]: the paper's reference encoder/actor and their timings.
//!
//! Nothing here depends on a particular backend: tensors are `Tensor<D>` on
//! any `burn::tensor::Device`.
pub mod basis;
pub mod bench;
pub mod check;
pub mod conv;
pub mod error;
pub mod field;
pub mod group;
pub mod gspace;
pub mod pointwise;
pub mod repr;
mod rng;
pub mod sequential;

pub use check::{CheckOptions, EquivarianceReport, InputSpec, check_equivariance, check_equivariance_multi};
pub use conv::{R2Conv, R2ConvConfig};
pub use error::{NnError, Result};
pub use field::{FieldType, GeometricTensor};
pub use group::{Group, GroupElement, IrrepId};
pub use gspace::GSpace;
pub use pointwise::{GroupPooling, PointwiseMaxPool, ReLU};
pub use repr::Representation;
pub use sequential::{EquivariantLayer, ExportedSequential, SequentialModule};
