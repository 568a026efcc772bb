//! The one error type of the crate.
//!
//! Every variant that concerns a file names it, so a user handed a broken
//! dataset learns which file to look at and what was wrong with it.

use std::path::PathBuf;

use arrow_schema::ArrowError;
use equirl_sim::{ObsView, TaskKind};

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
        /// The decoder's error, on one line.
        #[source]
        source: ArrowMessage,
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
    /// An episode file's observations are of another camera view than the
    /// dataset's metadata says (their list length is another view's `C·H·H`).
    #[error(
        "{path}: observations are lists of {found} values ({} channels of {obs_size}×{obs_size} \
         px), but the dataset metadata says the {view} view: {} channels ({}), lists of {} values",
        found / (obs_size * obs_size).max(1),
        view.channels(),
        view.channel_names().join(", "),
        view.channels() * obs_size * obs_size
    )]
    ViewMismatch {
        /// The episode file.
        path: PathBuf,
        /// The view the dataset metadata records (`equirl.view`).
        view: ObsView,
        /// The observation side the metadata records.
        obs_size: usize,
        /// The list length found in the file.
        found: usize,
    },
    /// Augmentation was asked to rotate side-view observations without being
    /// forced to (see [`crate::augment`] for why it refuses).
    #[error(
        "SO(2) rotation of a side-view image is not a symmetry of the scene: the fixed camera \
         sees a rotated scene from another angle and in perspective, not as a rotated image, so \
         {what} would train on images no state of the task produces (and pair them with \
         rotated actions they do not match); augment top-down data, turn augmentation off for \
         side-view data, or force it explicitly (Augmenter::force_side_view, \
         SideViewRotation::Force) to study exactly that"
    )]
    SideViewAugmentation {
        /// What was asked for (`"a rotation"`, `"a random rotation"`, `"a C_N expansion"`).
        what: &'static str,
    },
    /// Refused to replace an existing dataset without being told to.
    #[error("{path} already exists; refusing to overwrite it (use --force to replace it)")]
    AlreadyExists {
        /// The existing path.
        path: PathBuf,
    },
    /// Another process writes the same output (it holds the lock file).
    #[error(
        "{path} is being written by {holder}: wait for it to finish or stop it (an output \
         has one writer at a time; --force does not override one)"
    )]
    Locked {
        /// What is being written.
        path: PathBuf,
        /// Who holds the lock, e.g. `process 1234`.
        holder: String,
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

/// An Arrow error's message folded onto one line: the IPC reader's
/// flatbuffer verifier reports a corrupt footer as a multi-line trace, which
/// would otherwise fill the terminal with one error.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ArrowMessage(String);

impl From<ArrowError> for ArrowMessage {
    fn from(e: ArrowError) -> Self {
        let text = e.to_string();
        let lines: Vec<&str> = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .collect();
        Self(lines.join("; "))
    }
}

impl std::fmt::Display for ArrowMessage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ArrowMessage {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_arrow_message_is_one_line() {
        let e = ArrowError::ParseError("footer:\n  error A\n\n  while verifying B\n".into());
        let m = ArrowMessage::from(e).to_string();
        assert!(!m.contains('\n'), "{m}");
        assert!(m.contains("error A; while verifying B"), "{m}");
    }
}
