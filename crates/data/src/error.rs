//! The one error type of the crate.
//!
//! Every variant that concerns a file names it, so a user handed a broken
//! dataset learns which file to look at and what was wrong with it.

use std::path::PathBuf;

use arrow_schema::ArrowError;
use equirl_sim::TaskKind;

/// Everything that can go wrong while building, reading, writing, sampling or
/// augmenting datasets.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file or directory could not be read, written, created or renamed.
    #[error("{action} {path}")]
    Io {
        /// What was being done ("cannot read", "cannot rename … to", …).
        action: &'static str,
        /// The file or directory concerned.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file is not valid JSON, or not of the expected structure.
    #[error("{path}: not a valid metadata file")]
    Json {
        /// The JSON file.
        path: PathBuf,
        /// The parser's error (line and column included).
        #[source]
        source: serde_json::Error,
    },
    /// An Arrow IPC file could not be decoded (truncated, corrupt, not Arrow).
    #[error("{path}: not a readable Arrow IPC file")]
    Arrow {
        /// The Arrow file.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: ArrowError,
    },
    /// A file was readable but its content contradicts the format or the
    /// dataset's own metadata (wrong schema, shape, length, value range …).
    #[error("{path}: {problem}")]
    Invalid {
        /// The file (or directory) whose content is wrong.
        path: PathBuf,
        /// What was found and what was expected.
        problem: String,
    },
    /// The dataset is valid but was collected for another task than the
    /// caller asked for.
    #[error("{path}: dataset holds task {found}, expected {expected}")]
    TaskMismatch {
        /// The dataset metadata file.
        path: PathBuf,
        /// The task recorded in the dataset.
        found: TaskKind,
        /// The task the caller expected.
        expected: TaskKind,
    },
    /// The dataset's observations have another size than the caller asked for.
    #[error("{path}: observations are {found}×{found} px, expected {expected}×{expected}")]
    ObsSizeMismatch {
        /// The dataset metadata file.
        path: PathBuf,
        /// The observation size recorded in the dataset.
        found: usize,
        /// The size the caller expected.
        expected: usize,
    },
    /// Refused to replace an existing dataset without being told to.
    #[error("{path} already exists; refusing to overwrite it (use --force to replace it)")]
    AlreadyExists {
        /// The existing path.
        path: PathBuf,
    },
    /// An in-memory episode, transition or dataset breaks an invariant
    /// (inconsistent lengths, out-of-range values, …).
    #[error("invalid episode data: {0}")]
    Episode(String),
    /// A buffer, batch or augmentation was used with incompatible arguments.
    #[error("{0}")]
    Usage(String),
    /// The simulator failed while collecting episodes.
    #[error("the simulator failed while collecting episodes")]
    Sim(#[from] equirl_sim::SimError),
}

impl DataError {
    /// Shorthand for [`DataError::Invalid`].
    pub(crate) fn invalid(path: impl Into<PathBuf>, problem: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.into(),
            problem: problem.into(),
        }
    }

    /// Shorthand for [`DataError::Io`].
    pub(crate) fn io(
        action: &'static str,
        path: impl Into<PathBuf>,
        source: std::io::Error,
    ) -> Self {
        Self::Io {
            action,
            path: path.into(),
            source,
        }
    }
}

/// Result alias of the crate.
pub type Result<T, E = DataError> = std::result::Result<T, E>;
