//! The crate's one error type.

use thiserror::Error;

/// Everything that can go wrong in the simulator, with the offending value and what was expected.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SimError {
    /// A task name that is not one of the three tasks.
    #[error("unknown task {name:?}: expected one of {valid}")]
    UnknownTask {
        /// The name that was given.
        name: String,
        /// The valid names, comma separated.
        valid: String,
    },
    /// A finger-model name that is not known.
    #[error("unknown finger model {name:?}: expected one of dynamic, kinematic")]
    UnknownFingerModel {
        /// The name that was given.
        name: String,
    },
    /// A configuration field outside its valid range.
    #[error("invalid config field `{field}` = {value}: expected {expected}")]
    InvalidConfig {
        /// The field name as in [`crate::EnvConfig`].
        field: &'static str,
        /// The rejected value, printed.
        value: String,
        /// What the field accepts.
        expected: &'static str,
    },
    /// A size or count beyond what this machine can hold or run, refused
    /// before anything is allocated (see [`crate::limits`]).
    #[error("{what}: {requested} requested, the limit is {limit}")]
    TooLarge {
        /// What was asked for, e.g. `threads`.
        what: String,
        /// The request, printed.
        requested: String,
        /// The limit and where it comes from.
        limit: String,
    },
    /// An action component that is NaN or infinite (out-of-range finite values are clamped instead).
    #[error("action component {index} ({name}) is {value}: expected a finite number in [-1, 1]")]
    NonFiniteAction {
        /// Index 0..5 in (p, dx, dy, dz, dθ).
        index: usize,
        /// The component name.
        name: &'static str,
        /// The rejected value.
        value: f32,
    },
    /// An action slice of the wrong length.
    #[error("action has {len} components: expected 5 (p, dx, dy, dz, dtheta)")]
    ActionLength {
        /// The length that was given.
        len: usize,
    },
    /// `step` was called before the first `reset`.
    #[error("step called before reset: call reset(seed) first")]
    NotReset,
    /// `step` was called after the episode terminated or was truncated.
    #[error("step called after the episode ended at step {step}: call reset first")]
    EpisodeOver {
        /// The step the episode ended at.
        step: u32,
    },
    /// A policy callback failed.
    #[error("policy failed: {0}")]
    Policy(String),
    /// A batch whose length does not match the number of environments.
    #[error("batch of {got} {what} for {expected} environments")]
    BatchSize {
        /// What the batch holds (actions, seeds).
        what: &'static str,
        /// The length that was given.
        got: usize,
        /// The number of environments.
        expected: usize,
    },
    /// A layout that does not belong to the environment's task, or holds non-finite numbers.
    #[error("invalid scene layout: {reason}")]
    InvalidLayout {
        /// What is wrong with it.
        reason: String,
    },
    /// The physics produced a non-finite state (should not happen; reported rather than hidden).
    #[error("physics diverged in task {task} at episode step {step}: {what}")]
    Diverged {
        /// The task name.
        task: String,
        /// The episode step.
        step: u32,
        /// Which quantity became non-finite.
        what: &'static str,
    },
}
