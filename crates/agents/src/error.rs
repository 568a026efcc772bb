//! Typed errors of the agents crate.
//!
//! Every message names what was being done, the offending value and what was
//! expected, so a failed run can be diagnosed from the message alone (the
//! `cli` prints the chain once).

use std::path::PathBuf;

/// Errors raised while resolving a run configuration (preset, file, overrides).
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A preset name that is not one of the embedded presets.
    #[error("unknown preset `{name}`: expected one of {known} or a path to a .toml file")]
    UnknownPreset {
        /// The name that was asked for.
        name: String,
        /// The embedded preset names, comma separated.
        known: String,
    },
    /// The configuration file could not be read.
    #[error("cannot read config file {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The TOML text is malformed or does not match the schema (unknown key,
    /// wrong type, missing key); toml's message names the key and the line.
    #[error("invalid config {origin}: {message}")]
    Parse {
        /// `preset paper`, or the file path.
        origin: String,
        /// toml/serde's description, naming the key.
        message: String,
    },
    /// An override that is not of the form `dotted.key=value`.
    #[error("override `{text}` is not of the form `dotted.key=value`")]
    OverrideSyntax {
        /// The override as given.
        text: String,
    },
    /// An override whose key is unknown or whose value has the wrong type.
    #[error("override `{key}={value}` rejected: {message}")]
    Override {
        /// The dotted key.
        key: String,
        /// The value as given.
        value: String,
        /// Why it was rejected (serde's message names the field).
        message: String,
    },
    /// A value that parses but is outside its allowed range.
    #[error("config key `{key}` = {value} is invalid: expected {expected}")]
    Invalid {
        /// The dotted key.
        key: &'static str,
        /// The value found.
        value: String,
        /// What the value must satisfy.
        expected: String,
    },
    /// The resolved configuration could not be written as JSON.
    #[error("cannot serialise the resolved config to JSON: {0}")]
    Json(#[from] serde_json::Error),
}

/// Errors raised by networks, algorithms, checkpoints and metrics.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A configuration problem.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A configuration asks for something this build does not provide yet.
    #[error("{what} is not available: {hint}")]
    Unsupported {
        /// What was asked for.
        what: String,
        /// How to get a working configuration.
        hint: String,
    },
    /// A steerable network could not be built (an unsupported group order,
    /// width or field type); `equirl-nn`'s message names the layer and value.
    #[error("{what}")]
    Network {
        /// Which network or layer was being built.
        what: String,
        /// The nn crate's error (boxed: it is large, and rare).
        #[source]
        source: Box<equirl_nn::NnError>,
    },
    /// Input data of the wrong size or shape.
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        /// Which input.
        what: String,
        /// The expected size or shape.
        expected: String,
        /// The size or shape found.
        got: String,
    },
    /// A loss became NaN or infinite; the update was not applied.
    #[error(
        "loss `{loss}` is not finite ({value}) at update {step}; the networks were left as they \
         were after update {previous}, the last checkpoint is untouched"
    )]
    NonFiniteLoss {
        /// Namespaced loss name, e.g. `losses/critic`.
        loss: &'static str,
        /// The offending value.
        value: f64,
        /// The update that failed (1-based).
        step: u64,
        /// The last update that was applied.
        previous: u64,
    },
    /// A file or directory operation failed.
    #[error("{action} {path}")]
    Io {
        /// What was being done ("write", "rename", ...).
        action: &'static str,
        /// The path involved.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Saving or loading network weights or optimizer state failed.
    #[error("{action} {path}: {message}")]
    Store {
        /// What was being done.
        action: &'static str,
        /// The file involved.
        path: PathBuf,
        /// burn's description.
        message: String,
    },
    /// A JSON file of a run directory could not be written or parsed.
    #[error("{action} {path}")]
    Json {
        /// What was being done.
        action: &'static str,
        /// The file involved.
        path: PathBuf,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },
    /// A checkpoint or metrics file is inconsistent with what is being loaded.
    #[error("{path}: {message}")]
    Corrupt {
        /// The file or directory involved.
        path: PathBuf,
        /// What does not match.
        message: String,
    },
    /// A metric name that is not one of the writer's columns.
    #[error("metric `{name}` is not a column of {path} (columns: {columns})")]
    UnknownMetric {
        /// The metric name.
        name: String,
        /// The CSV file.
        path: PathBuf,
        /// The declared columns, comma separated.
        columns: String,
    },
}

impl AgentError {
    /// Wraps an I/O error with the action and path it concerns.
    pub fn io(action: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        AgentError::Io {
            action,
            path: path.into(),
            source,
        }
    }

    /// Wraps a burn store error with the action and path it concerns.
    pub(crate) fn store(
        action: &'static str,
        path: impl Into<PathBuf>,
        message: impl std::fmt::Display,
    ) -> Self {
        AgentError::Store {
            action,
            path: path.into(),
            message: message.to_string(),
        }
    }
}

/// An error and its sources on one line, `a: b: c` — what the binary
/// prints. Messages name their own subject and leave the cause to the
/// source, so each part appears once.
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}
