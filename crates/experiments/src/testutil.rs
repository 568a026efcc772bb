//! Shared fixtures of the sweep tests: a tiny sweep spec and scratch
//! folders. Compiled for this crate's tests and, behind the
//! `testutil` feature, for the binary's; not part of the API.

use std::path::{Path, PathBuf};

/// A fresh path for a test's files under the system's temporary folder
/// (`equirl-<tag>-<pid>`, removed if a previous run left it; not created).
pub fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("equirl-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The `[[variants]]` of the library's tiny grid: CNN BC, and CNN IQL with
/// β = 1.
pub const TINY_VARIANTS: &str = r#"
[[variants]]
name = "bc"
label = "BC"
algo = "bc"
actor = "cnn"
critic = "cnn"

[[variants]]
name = "iql"
label = "Non-Equi IQL"
algo = "iql"
actor = "cnn"
critic = "cnn"
set = ["iql.beta=1.0"]
"#;

/// A tiny sweep spec with its output under `root`: 1 task × 1 expert dataset
/// (2 episodes) × the `[[variants]]` of `variants` × 2 seeds, tiny preset, 6
/// updates with evaluations at 3 and 6 on 2 episodes, a checkpoint every 2.
pub fn tiny_sweep_spec(root: &Path, variants: &str) -> String {
    format!(
        r#"
preset = "tiny"
root = "{}"
tasks = ["block_in_bowl"]
seeds = [0, 1]
updates = 6
eval_every = 3
eval_episodes = 2
set = ["train.checkpoint_every=2"]

[[datasets]]
kind = "expert"
episodes = [2]
{variants}"#,
        root.display()
    )
}
