//! The one error type of the crate: every fallible call names what it got and
//! what it expected, so a wrong field type deep inside an agent's network is
//! diagnosed from the message alone.

/// Errors raised while building or running equivariant layers.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// A group was asked for with an order it cannot have or a name that does
    /// not parse (`C8`, `D4`, …).
    #[error("invalid group `{spec}`: {reason}")]
    InvalidGroup {
        /// The offending group description.
        spec: String,
        /// What was expected.
        reason: String,
    },

    /// An irreducible representation that the group does not have.
    #[error("group {group} has no irrep {irrep}; valid irreps: {valid}")]
    InvalidIrrep {
        /// Name of the group.
        group: String,
        /// The requested irrep, as `(flip frequency, rotation frequency)`.
        irrep: String,
        /// The irreps the group does have.
        valid: String,
    },

    /// A field-type description (`8xregular+1xirrep1`) that does not parse.
    #[error("cannot parse field type `{spec}` for group {group}: {reason}; valid names: {valid}")]
    ParseFieldType {
        /// The full description as given.
        spec: String,
        /// Name of the group the type is for.
        group: String,
        /// What went wrong.
        reason: String,
        /// The representation names accepted for this group.
        valid: String,
    },

    /// Two objects that must live on the same group do not.
    #[error("{context}: group mismatch, expected {expected}, found {found}")]
    GroupMismatch {
        /// The operation that was attempted.
        context: String,
        /// The group that was expected.
        expected: String,
        /// The group that was found.
        found: String,
    },

    /// A geometric tensor or layer of the wrong field type.
    #[error("{context}: field type mismatch, expected {expected}, found {found}")]
    TypeMismatch {
        /// The operation that was attempted.
        context: String,
        /// The field type that was expected.
        expected: String,
        /// The field type that was found.
        found: String,
    },

    /// A tensor whose shape does not fit its field type or the operation.
    #[error("{context}: tensor of shape {shape:?} does not fit: {expected}")]
    Shape {
        /// The operation that was attempted.
        context: String,
        /// The shape that was found.
        shape: Vec<usize>,
        /// What was expected.
        expected: String,
    },

    /// A pointwise operation (ReLU, max pooling, group pooling) on a field whose
    /// representation does not permute channels, which would break equivariance.
    #[error(
        "{context}: field {index} has representation `{repr}`, which does not act by permuting channels; pointwise operations need trivial or regular fields"
    )]
    NotPointwise {
        /// The operation that was attempted.
        context: String,
        /// Position of the field in its type.
        index: usize,
        /// Name of the field's representation.
        repr: String,
    },

    /// A matrix that should be an invertible change of basis is not.
    #[error("invalid change of basis for representation `{name}`: {reason}")]
    InvalidChangeOfBasis {
        /// Name of the representation being built.
        name: String,
        /// What is wrong with the matrix.
        reason: String,
    },

    /// A layer hyper-parameter outside its domain.
    #[error("{context}: invalid {name} = {value}: {expected}")]
    InvalidArgument {
        /// The layer or function.
        context: String,
        /// Name of the parameter.
        name: String,
        /// The value given.
        value: String,
        /// What was expected.
        expected: String,
    },

    /// The backend failed to execute queued work.
    #[error("{context}: device error: {message}")]
    Device {
        /// The operation that was attempted.
        context: String,
        /// The backend's message.
        message: String,
    },

    /// The steerable basis between two field types is empty, so the layer
    /// would have no parameters and always output zero.
    #[error(
        "no equivariant {kernel}x{kernel} kernel maps {in_type} to {out_type}: the steerable basis is empty"
    )]
    EmptyBasis {
        /// Input field type.
        in_type: String,
        /// Output field type.
        out_type: String,
        /// Kernel size.
        kernel: usize,
    },
}

/// Result alias used throughout the crate.
pub type Result<T> = std::result::Result<T, NnError>;
