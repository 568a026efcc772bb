//! Sweeps: the paper's experiments as grids of training runs.
//!
//! A sweep spec (TOML, see `experiments/README.md`) names a preset, the
//! tasks, the datasets (expert datasets the sweep collects itself, or
//! directories made elsewhere, such as the sub-optimal ones), the algorithm
//! variants (the tables' columns: Equi-CQL, CQL, the ablations, the 8×
//! C8-expanded baseline…) and the seeds. [`Grid::new`] expands it into one
//! [`Cell`] per task × dataset × variant × seed — in that nesting order, so a
//! cell's index is stable for a given spec and a cluster array task can name
//! its cell by index alone — and checks every cell's configuration before
//! anything runs.
//!
//! # Layout
//!
//! ```text
//! ROOT/
//!   sweep.json                       the grid (Manifest): labels, order, cells
//!   datasets/<task>/expert-<n>/      expert datasets the sweep collected: n whole episodes,
//!   datasets/<task>/expert-authors-<n>/  n demos by the authors' protocol (SPEC §5),
//!   datasets/<task>/expert-<m>t/     or m transitions
//!   <task>/<dataset>/<variant>/seed-<s>/   one run directory per cell
//!                                    (layout: `equirl_agents::run`)
//!   logs/                            worker logs, one file per cell
//! ```
//!
//! # Resuming
//!
//! A cell's [`CellStatus`] comes from its run directory: `complete` cells
//! (summary says complete, at the updates the spec asks for) are skipped,
//! `partial` ones (interrupted, killed, or complete at fewer updates than the
//! spec now asks) resume from their latest checkpoint ([`StartMode::Resume`]:
//! bitwise the uninterrupted run), and a directory with files but no
//! checkpoint yet (killed before the first one) is replaced. Diverged cells
//! are left as they are: a resume would meet the same non-finite loss.
//!
//! # Workers and threads
//!
//! [`run_pool`] runs cells on K workers, each training one run at a time
//! with T threads (see [`pool_size`]: by default T = 1 and K = cores when
//! there are several cells). How a worker runs a cell is the caller's
//! choice: [`run_cell`] trains in this process (the training loop installs
//! its own rayon pool of T threads, so burn-flex's kernels and gemm use
//! exactly T threads, and the evaluation environments get T simulator
//! threads); [`exec::execute`] can run each cell in a child process of the
//! `equirl` binary instead, which isolates crashes and process-wide state
//! (burn's autodiff graph lock, allocator) between runs. [`slurm`] writes the
//! same grid as a cluster array job.

pub mod exec;
pub mod slurm;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

use burn::tensor::Device;
use equirl_data::DataError;
use equirl_data::collect::{
    AUTHORS_ENVS, CollectConfig, Collection, Limit, Protocol, collect_expert,
};
use equirl_data::lock::lock_dataset_output;
use equirl_data::minari::{Expect, read_dataset, write_dataset};
use serde::{Deserialize, Serialize};

use crate::suboptimal::{Level, RecordSpec, record_suboptimal};
use equirl_agents::checkpoint::Checkpoints;
use equirl_agents::config::{AlgoKind, GroupKind, NetKind, RunConfig, TaskKind, load_config};
use equirl_agents::device::DeviceSpec;
use equirl_agents::error::{AgentError, ConfigError};
use equirl_agents::eval::sim_env_config;
use equirl_agents::lock::DirLock;
use equirl_agents::run::{RunError, RunStatus, RunSummary, read_json};
use equirl_agents::train::online::{
    OnlinePlan, OnlineProgress, OnlineSpec, OnlineStatus, branch_run, train_online,
};
use equirl_agents::train::{
    KEEP_CHECKPOINTS, Phase, RunSpec, StartMode, TrainPlan, TrainProgress, train,
};

/// The grid file a sweep writes into its root.
pub const MANIFEST_FILE: &str = "sweep.json";
/// Where a sweep collects its expert datasets, under the root (default).
pub const DATASETS_DIR: &str = "datasets";
/// Where worker logs go, under the root.
pub const LOGS_DIR: &str = "logs";
/// The header of the tables' dataset column when every row is an expert
/// demo count (the paper's); other grids get [`DATASET_COLUMN`].
pub const DEMOS_COLUMN: &str = "Num. Demos";
/// The header of the dataset column of any other grid.
pub const DATASET_COLUMN: &str = "Dataset";

/// Errors of sweeps.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// The spec file could not be read.
    #[error("cannot read the sweep spec {path}")]
    Read {
        /// The spec file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The spec is malformed or inconsistent; the message names the key.
    #[error("sweep spec {origin}: {message}")]
    Spec {
        /// The spec file (or `inline`).
        origin: String,
        /// What is wrong, naming the key and the value.
        message: String,
    },
    /// A cell's configuration does not resolve.
    #[error("sweep spec {origin}: run {cell}")]
    Config {
        /// The spec file.
        origin: String,
        /// The cell, `task/dataset/variant/seed-s`.
        cell: String,
        /// The configuration error (names the key).
        #[source]
        source: ConfigError,
    },
    /// A dataset referred to by path is absent.
    #[error(
        "dataset `{name}` for {task}: {path} does not exist; create it first (for sub-optimal \
         data: `equirl collect suboptimal --task {task} … --out {path}`) or fix `path` in the spec"
    )]
    MissingDataset {
        /// The dataset's name in the spec.
        name: String,
        /// The task.
        task: String,
        /// The expected directory.
        path: PathBuf,
    },
    /// Collecting, writing or reading a dataset failed.
    #[error("dataset {path}")]
    Data {
        /// The dataset directory.
        path: PathBuf,
        /// The data crate's error.
        #[source]
        source: DataError,
    },
    /// A dataset already on disk is not the one the spec describes.
    #[error(
        "dataset {path} holds {found} but the sweep expects {expected}; move it away or point \
         `datasets_dir` elsewhere"
    )]
    DatasetMismatch {
        /// The dataset directory.
        path: PathBuf,
        /// What it holds.
        found: String,
        /// What the spec asks for.
        expected: String,
    },
    /// A training run failed.
    #[error("run {run_dir}")]
    Run {
        /// The run directory.
        run_dir: PathBuf,
        /// The training error.
        #[source]
        source: Box<RunError>,
    },
    /// Reading or writing sweep files failed.
    #[error(transparent)]
    Agent(#[from] AgentError),
    /// `--only-index` outside the grid.
    #[error("run index {index} is outside the grid of {len} runs (0 to {last})")]
    NoSuchCell {
        /// The index asked for.
        index: usize,
        /// Number of cells.
        len: usize,
        /// The last valid index.
        last: usize,
    },
    /// A cell's run directory could not be read to decide what to do with it.
    #[error("reading the state of {cell}")]
    CellState {
        /// The cell, `task/dataset/variant/seed-s`.
        cell: String,
        /// Why.
        #[source]
        source: Box<SweepError>,
    },
    /// Training one cell failed.
    #[error("run {cell}")]
    Cell {
        /// The cell, `task/dataset/variant/seed-s`.
        cell: String,
        /// Why.
        #[source]
        source: Box<SweepError>,
    },
    /// A folder of the sweep (its root, the logs) could not be created.
    #[error("creating {}", path.display())]
    CreateDir {
        /// The folder.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The spec could not be written back as TOML for the root's copy.
    #[error("serialising the sweep spec")]
    SerialiseSpec(#[source] toml::ser::Error),
    /// The current directory (where a Slurm script starts) is unreadable.
    #[error("reading the current directory")]
    CurrentDir(#[source] std::io::Error),
}

/// What datasets a spec entry stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetKind {
    /// Scripted-expert data, collected by the sweep when missing.
    Expert,
    /// A dataset directory made elsewhere (e.g. `equirl collect suboptimal`).
    Path,
    /// Sub-optimal data (SPEC §5), made by the sweep when missing: SACfD
    /// trained online until its evaluation return exceeds the level's
    /// threshold, then recording greedily.
    Suboptimal,
}

/// One `[[datasets]]` entry of a spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSpec {
    /// `expert` or `path`.
    pub kind: DatasetKind,
    /// expert: one dataset per entry, of this many whole episodes (e.g. `[1, 5, 10]`).
    #[serde(default)]
    pub episodes: Vec<usize>,
    /// expert: one dataset per entry, of exactly this many transitions (e.g. `[1000]`).
    #[serde(default)]
    pub transitions: Vec<usize>,
    /// expert, suboptimal: base collection seed; episode i resets with seed + i
    /// (default: 0); for suboptimal also the SACfD run's seed.
    #[serde(default)]
    pub seed: u64,
    /// suboptimal: `near-random` (return threshold 0.2) or `medium` (0.4).
    pub level: Option<Level>,
    /// suboptimal: another return threshold instead of a level.
    pub threshold: Option<f64>,
    /// suboptimal: overrides of the SACfD run (e.g. `online.max_env_steps=...`),
    /// after the preset and the task's environment.
    #[serde(default)]
    pub set: Vec<String>,
    /// expert: which steps an `episodes` dataset keeps: `whole_episodes`
    /// (default; rows `expert-<n>`) or `authors`, the paper authors' 5
    /// lock-step environments until n episodes finished (rows
    /// `expert-authors-<n>`); not with `transitions`.
    pub protocol: Option<Protocol>,
    /// path: the row's name, also its directory name in the run layout.
    pub name: Option<String>,
    /// path: the dataset directory; `{task}` is replaced by the task name.
    pub path: Option<String>,
    /// Row label in tables (default: the episode count, `M transitions`, or the name).
    pub label: Option<String>,
}

/// One `[[variants]]` entry of a spec: a column of the tables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariantSpec {
    /// Directory name, e.g. `equi_cql`.
    pub name: String,
    /// Column title, e.g. `Equi CQL` (default: the name).
    pub label: Option<String>,
    /// Algorithm.
    pub algo: AlgoKind,
    /// Actor kind.
    pub actor: NetKind,
    /// Critic kind (CQL and IQL).
    pub critic: NetKind,
    /// IQL value-network kind (default: the critic's).
    pub value: Option<NetKind>,
    /// Gradient updates of this variant (default: the spec's `updates`, else the preset's).
    pub updates: Option<u64>,
    /// Extra `dotted.key=value` overrides, applied last (e.g. `augment.expand_cn=true`).
    #[serde(default)]
    pub set: Vec<String>,
}

/// A sweep spec file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    /// Name of the sweep (default: the spec file's stem).
    pub name: Option<String>,
    /// Caption of the report's tables.
    pub title: Option<String>,
    /// Header of the tables' dataset column (default: `Num. Demos` when every
    /// dataset is an expert episode count, else `Dataset`).
    pub dataset_column: Option<String>,
    /// Preset name (`paper`, `cpu`, `tiny`) or path to a TOML config.
    pub preset: String,
    /// Output root (relative paths: to the current directory).
    pub root: PathBuf,
    /// Where expert datasets are collected (default: `ROOT/datasets`).
    pub datasets_dir: Option<PathBuf>,
    /// Tasks (rows, outer).
    pub tasks: Vec<TaskKind>,
    /// Training seeds of every cell.
    pub seeds: Vec<u64>,
    /// Gradient updates of every run (default: the preset's).
    pub updates: Option<u64>,
    /// Evaluate every this many updates (default: the preset's).
    pub eval_every: Option<u64>,
    /// Episodes per evaluation (default: the preset's).
    pub eval_episodes: Option<usize>,
    /// `dotted.key=value` overrides of every run, applied first.
    #[serde(default)]
    pub set: Vec<String>,
    /// Worker processes (default: cores / threads).
    pub workers: Option<usize>,
    /// Threads per run (default: 1 when several workers run).
    pub threads: Option<usize>,
    /// Datasets (rows, inner).
    pub datasets: Vec<DatasetSpec>,
    /// Algorithm variants (columns).
    pub variants: Vec<VariantSpec>,
}

impl SweepSpec {
    /// Reads a spec file.
    pub fn from_file(path: &Path) -> Result<Self, SweepError> {
        let text = std::fs::read_to_string(path).map_err(|e| SweepError::Read {
            path: path.to_path_buf(),
            source: e,
        })?;
        let mut spec = Self::from_toml_str(&text, &path.display().to_string())?;
        if spec.name.is_none() {
            spec.name = path.file_stem().map(|s| s.to_string_lossy().into_owned());
        }
        Ok(spec)
    }

    /// Parses a spec; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, SweepError> {
        toml::from_str(text).map_err(|e| SweepError::Spec {
            origin: origin.to_string(),
            message: e.to_string().trim().to_string(),
        })
    }
}

/// The table column of a run outside a sweep, from its configuration:
/// (directory-style name, the paper's label). Fully equivariant runs are
/// `equi_<algo>` ("Equi CQL"), CNN runs `<algo>` ("Non-Equi CQL"), the
/// ablations `equi_<algo>_cnn_actor` ("Equi CQL w/ Non-Equi Actor") and
/// `equi_<algo>_cnn_critic` ("Equi CQL w/ Non-Invar Critic"); equivariant
/// nets over D_N add `_d<N>` (" (D4)"), the C_N-expanded batch baseline
/// `_<N>x`, no augmentation `_noaug`.
pub fn infer_variant(config: &RunConfig) -> (String, String) {
    let algo = config.algo.name();
    let upper = algo.to_uppercase();
    let nets = &config.nets;
    let equi = |k: NetKind| k == NetKind::Equivariant;
    let (mut name, mut label) = match (config.algo, equi(nets.actor), equi(nets.critic)) {
        (AlgoKind::Bc, true, _) | (_, true, true) => {
            (format!("equi_{algo}"), format!("Equi {upper}"))
        }
        (AlgoKind::Bc, false, _) | (_, false, false) => {
            (algo.to_string(), format!("Non-Equi {upper}"))
        }
        (_, false, true) => (
            format!("equi_{algo}_cnn_actor"),
            format!("Equi {upper} w/ Non-Equi Actor"),
        ),
        (_, true, false) => (
            format!("equi_{algo}_cnn_critic"),
            format!("Equi {upper} w/ Non-Invar Critic"),
        ),
    };
    // A D_N run (the side-view experiment's D4) is a column of its own; C_N
    // runs keep the names they always had.
    let any_equi = equi(nets.actor)
        || (config.algo != AlgoKind::Bc && equi(nets.critic))
        || (config.algo == AlgoKind::Iql && equi(nets.value));
    if nets.group == GroupKind::Dihedral && any_equi {
        let g = nets.group();
        name.push_str(&format!("_{}", g.to_string().to_lowercase()));
        label.push_str(&format!(" ({g})"));
    }
    if config.augment.expand_cn {
        let n = nets.group_order;
        name.push_str(&format!("_{n}x"));
        label.push_str(&format!(" ({n}× C{n} batch)"));
    }
    if !config.augment.enabled {
        name.push_str("_noaug");
        label.push_str(" (no aug.)");
    }
    (name, label)
}

/// The snake_case name of a task (directory names, `{task}` in paths).
pub fn task_str(task: TaskKind) -> &'static str {
    task.name()
}

/// The paper's row label of a task.
pub fn task_label(task: TaskKind) -> &'static str {
    match task {
        TaskKind::DrawerOpening => "Drawer-Opening",
        TaskKind::BlockInBowl => "Block-in-Bowl",
        TaskKind::BlockStacking => "Block-Stacking",
    }
}

/// Where a cell's dataset comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DatasetSource {
    /// Expert episodes, collected when missing.
    ExpertEpisodes {
        /// Episodes: whole ones, or the demos of the authors' protocol.
        episodes: usize,
        /// Base seed.
        seed: u64,
        /// Whole episodes or the authors' lock-step collection.
        #[serde(default)]
        protocol: Protocol,
    },
    /// Exactly this many expert transitions, collected when missing.
    ExpertTransitions {
        /// Transitions.
        transitions: usize,
        /// Base seed.
        seed: u64,
    },
    /// Recorded by a SACfD policy that exceeded a return threshold, made
    /// when missing: one SACfD run per task, seed and threshold, a higher
    /// threshold's run continued from a copy of the lower one's (as
    /// `collect suboptimal --from-run` does).
    Suboptimal {
        /// The mean discounted evaluation return the policy must exceed.
        threshold: f64,
        /// Whole episodes to record (or `transitions`).
        episodes: Option<usize>,
        /// Transitions to record.
        transitions: Option<usize>,
        /// The SACfD run's seed and the recording's base seed.
        seed: u64,
        /// Overrides of the SACfD run.
        set: Vec<String>,
    },
    /// A directory that must exist.
    Given,
}

impl DatasetSource {
    /// The SACfD run directory that makes a sub-optimal dataset at `path`:
    /// `sacfd-seed-<seed>-r<threshold>` beside it, shared by the datasets of
    /// that threshold.
    pub fn suboptimal_run_dir(&self, path: &Path) -> Option<PathBuf> {
        match self {
            DatasetSource::Suboptimal {
                seed, threshold, ..
            } => Some(
                path.parent()
                    .unwrap_or_else(|| Path::new("."))
                    .join(format!("{}{threshold}", sacfd_prefix(*seed))),
            ),
            _ => None,
        }
    }
}

/// The name stem of the SACfD runs of a seed: `sacfd-seed-<seed>-r`.
fn sacfd_prefix(seed: u64) -> String {
    format!("sacfd-seed-{seed}-r")
}

/// The SACfD run beside `run_dir` of the same seed that reached the highest
/// threshold below `threshold`, if any: a higher threshold's run starts as a
/// copy of it.
fn lower_reached_run(run_dir: &Path, seed: u64, threshold: f64) -> Option<PathBuf> {
    let prefix = sacfd_prefix(seed);
    let entries = std::fs::read_dir(run_dir.parent()?).ok()?;
    entries
        .flatten()
        .filter_map(|e| {
            let t: f64 = e
                .file_name()
                .to_str()?
                .strip_prefix(&prefix)?
                .parse()
                .ok()?;
            let reached = equirl_agents::train::online::OnlineSummary::read(&e.path())
                .is_ok_and(|s| s.status == OnlineStatus::Reached && s.threshold == Some(t));
            (t < threshold && reached).then(|| (t, e.path()))
        })
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, path)| path)
}

/// A dataset row of the grid (independent of the task).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetRow {
    /// Directory name in the run layout (`expert-5`, `expert-authors-5`, `medium-10`).
    pub name: String,
    /// Row label in tables.
    pub label: String,
    /// Where it comes from.
    pub source: DatasetSource,
    /// For `Given`: the path template (`{task}` replaced per task).
    pub path: Option<String>,
}

/// A variant column of the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariantColumn {
    /// Directory name.
    pub name: String,
    /// Column title.
    pub label: String,
}

/// One training run of the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Position in the grid (task, dataset, variant, seed nesting).
    pub index: usize,
    /// Task.
    pub task: TaskKind,
    /// Dataset row name.
    pub dataset: String,
    /// Variant column name.
    pub variant: String,
    /// Training seed.
    pub seed: u64,
    /// Dataset directory.
    pub dataset_path: PathBuf,
    /// Run directory.
    pub run_dir: PathBuf,
    /// Overrides of the preset, in order.
    pub overrides: Vec<String>,
    /// Gradient updates the run is configured for.
    pub updates: u64,
}

impl Cell {
    /// `task/dataset/variant/seed-s`, the cell's name in messages.
    pub fn name(&self) -> String {
        format!(
            "{}/{}/{}/seed-{}",
            task_str(self.task),
            self.dataset,
            self.variant,
            self.seed
        )
    }

    /// The cell's worker log file under the sweep root.
    pub fn log_path(&self, root: &Path) -> PathBuf {
        root.join(LOGS_DIR).join(format!(
            "{:04}-{}.log",
            self.index,
            self.name().replace('/', "__")
        ))
    }
}

/// A sweep expanded into cells, validated.
#[derive(Debug, Clone)]
pub struct Grid {
    /// The spec it came from.
    pub spec: SweepSpec,
    /// `spec.name` or `sweep`.
    pub name: String,
    /// Output root.
    pub root: PathBuf,
    /// Dataset rows, in spec order.
    pub datasets: Vec<DatasetRow>,
    /// Variant columns, in spec order.
    pub variants: Vec<VariantColumn>,
    /// Every run, by index.
    pub cells: Vec<Cell>,
    /// The resolved configuration of the first cell of each task (its
    /// environment is what expert datasets are collected with).
    env_configs: Vec<(TaskKind, RunConfig)>,
    /// Where every run and SACfD collection trains (`--device`; `cpu` unless
    /// [`Grid::with_device`] says otherwise). Not part of the spec: the same
    /// grid may run on a laptop or a GPU node.
    pub device: DeviceSpec,
}

/// A directory-safe name: ASCII letters, digits, `-`, `_`, `.`, not starting with `.`.
fn check_name(origin: &str, key: &str, name: &str) -> Result<(), SweepError> {
    let ok = !name.is_empty()
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if ok {
        Ok(())
    } else {
        Err(SweepError::Spec {
            origin: origin.into(),
            message: format!(
                "{key} = {name:?}: expected a directory name of ASCII letters, digits, `-`, `_` \
                 or `.`"
            ),
        })
    }
}

fn kind_name(kind: NetKind) -> &'static str {
    match kind {
        NetKind::Equivariant => "equivariant",
        NetKind::Cnn => "cnn",
    }
}

impl Grid {
    /// Expands and validates a spec: names, duplicates, dataset entries, and
    /// every cell's configuration (preset + overrides).
    pub fn new(spec: SweepSpec, origin: &str) -> Result<Self, SweepError> {
        let bad = |message: String| SweepError::Spec {
            origin: origin.into(),
            message,
        };
        let name = spec.name.clone().unwrap_or_else(|| "sweep".into());
        if spec.tasks.is_empty() {
            return Err(bad("tasks = []: expected at least one task".into()));
        }
        if spec.seeds.is_empty() {
            return Err(bad("seeds = []: expected at least one seed".into()));
        }
        if spec.variants.is_empty() {
            return Err(bad("no [[variants]]: expected at least one".into()));
        }
        for (key, list) in [
            (
                "tasks",
                spec.tasks
                    .iter()
                    .map(|t| task_str(*t).to_string())
                    .collect::<Vec<_>>(),
            ),
            ("seeds", spec.seeds.iter().map(u64::to_string).collect()),
        ] {
            let unique: BTreeSet<&String> = list.iter().collect();
            if unique.len() != list.len() {
                return Err(bad(format!(
                    "{key} = [{}]: duplicate entries",
                    list.join(", ")
                )));
            }
        }
        if matches!(spec.workers, Some(0)) || matches!(spec.threads, Some(0)) {
            return Err(bad(
                "workers and threads must be at least 1 when given".into()
            ));
        }
        let datasets = dataset_rows(&spec, origin)?;
        if datasets.is_empty() {
            return Err(bad("no [[datasets]]: expected at least one".into()));
        }
        let mut variants = Vec::new();
        for (i, v) in spec.variants.iter().enumerate() {
            check_name(origin, &format!("variants[{i}].name"), &v.name)?;
            variants.push(VariantColumn {
                name: v.name.clone(),
                label: v.label.clone().unwrap_or_else(|| v.name.clone()),
            });
        }
        let unique = |names: Vec<&String>, key: &str| -> Result<(), SweepError> {
            let mut seen = BTreeSet::new();
            for n in names {
                if !seen.insert(n) {
                    return Err(bad(format!("{key} name `{n}` appears twice")));
                }
            }
            Ok(())
        };
        unique(variants.iter().map(|v| &v.name).collect(), "variant")?;
        unique(datasets.iter().map(|d| &d.name).collect(), "dataset")?;

        let datasets_dir = spec
            .datasets_dir
            .clone()
            .unwrap_or_else(|| spec.root.join(DATASETS_DIR));
        let mut cells = Vec::new();
        let mut env_configs: Vec<(TaskKind, RunConfig)> = Vec::new();
        for &task in &spec.tasks {
            for row in &datasets {
                let dataset_path = match &row.path {
                    Some(template) => PathBuf::from(template.replace("{task}", task_str(task))),
                    None => datasets_dir.join(task_str(task)).join(&row.name),
                };
                for (v, column) in spec.variants.iter().zip(&variants) {
                    for &seed in &spec.seeds {
                        let overrides = cell_overrides(&spec, task, v, seed);
                        let run_dir = spec
                            .root
                            .join(task_str(task))
                            .join(&row.name)
                            .join(&column.name)
                            .join(format!("seed-{seed}"));
                        let mut cell = Cell {
                            index: cells.len(),
                            task,
                            dataset: row.name.clone(),
                            variant: column.name.clone(),
                            seed,
                            dataset_path: dataset_path.clone(),
                            run_dir,
                            overrides,
                            updates: 0,
                        };
                        let config = load_config(&spec.preset, &cell.overrides).map_err(|e| {
                            SweepError::Config {
                                origin: origin.into(),
                                cell: cell.name(),
                                source: e,
                            }
                        })?;
                        cell.updates = config.train.updates;
                        match env_configs.iter().find(|(t, _)| *t == task) {
                            None => env_configs.push((task, config)),
                            Some((_, first)) if first.env != config.env => {
                                return Err(bad(format!(
                                    "variant `{}` changes the environment of {} ({:?} vs {:?}); \
                                     every variant must train and evaluate on the same datasets \
                                     and scenes",
                                    v.name,
                                    task_str(task),
                                    config.env,
                                    first.env
                                )));
                            }
                            Some(_) => {}
                        }
                        cells.push(cell);
                    }
                }
            }
        }
        Ok(Self {
            root: spec.root.clone(),
            spec,
            name,
            datasets,
            variants,
            cells,
            env_configs,
            device: DeviceSpec::Cpu,
        })
    }

    /// Reads and expands a spec file.
    pub fn from_file(path: &Path) -> Result<Self, SweepError> {
        Self::new(SweepSpec::from_file(path)?, &path.display().to_string())
    }

    /// The cell of an index.
    pub fn cell(&self, index: usize) -> Result<&Cell, SweepError> {
        self.cells.get(index).ok_or(SweepError::NoSuchCell {
            index,
            len: self.cells.len(),
            last: self.cells.len().saturating_sub(1),
        })
    }

    /// The grid's description for reports.
    pub fn manifest(&self) -> Manifest {
        let all_demos = self
            .datasets
            .iter()
            .all(|d| matches!(d.source, DatasetSource::ExpertEpisodes { .. }));
        let default_column = if all_demos {
            DEMOS_COLUMN
        } else {
            DATASET_COLUMN
        };
        Manifest {
            name: self.name.clone(),
            title: self.spec.title.clone(),
            dataset_column: self
                .spec
                .dataset_column
                .clone()
                .unwrap_or_else(|| default_column.to_string()),
            preset: self.spec.preset.clone(),
            tasks: self.spec.tasks.clone(),
            datasets: self
                .datasets
                .iter()
                .map(|d| Label {
                    name: d.name.clone(),
                    label: d.label.clone(),
                })
                .collect(),
            variants: self
                .variants
                .iter()
                .map(|v| Label {
                    name: v.name.clone(),
                    label: v.label.clone(),
                })
                .collect(),
            seeds: self.spec.seeds.clone(),
            cells: self
                .cells
                .iter()
                .map(|c| ManifestCell {
                    index: c.index,
                    task: c.task,
                    dataset: c.dataset.clone(),
                    variant: c.variant.clone(),
                    seed: c.seed,
                    run_dir: c
                        .run_dir
                        .strip_prefix(&self.root)
                        .unwrap_or(&c.run_dir)
                        .to_path_buf(),
                    updates: c.updates,
                })
                .collect(),
        }
    }

    /// Writes `ROOT/sweep.json` atomically, through a temporary file of this
    /// process's own: cluster array tasks starting together all write it
    /// (the same content), and must not rename each other's half-written file.
    pub fn write_manifest(&self) -> Result<(), SweepError> {
        std::fs::create_dir_all(&self.root).map_err(|e| AgentError::io("create", &self.root, e))?;
        let path = self.root.join(MANIFEST_FILE);
        let mut json =
            serde_json::to_vec_pretty(&self.manifest()).map_err(|e| AgentError::Json {
                action: "serialise",
                path: path.clone(),
                source: e,
            })?;
        json.push(b'\n');
        let tmp = self
            .root
            .join(format!("{MANIFEST_FILE}.tmp-{}", std::process::id()));
        std::fs::write(&tmp, &json).map_err(|e| AgentError::io("write", &tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| AgentError::io("rename into place", &path, e))?;
        Ok(())
    }

    /// The datasets the grid needs, one per task × dataset row, in grid order.
    pub fn needed_datasets(&self) -> Vec<NeededDataset> {
        let mut out: Vec<NeededDataset> = Vec::new();
        for cell in &self.cells {
            if out.iter().any(|d| d.path == cell.dataset_path) {
                continue;
            }
            let row = self
                .datasets
                .iter()
                .find(|d| d.name == cell.dataset)
                .expect("cells name grid rows");
            out.push(NeededDataset {
                task: cell.task,
                name: row.name.clone(),
                source: row.source.clone(),
                path: cell.dataset_path.clone(),
            });
        }
        // A SACfD run serves its thresholds in increasing order (it can be
        // continued to a higher one, not taken back to a lower).
        out.sort_by(|a, b| {
            let key = |d: &NeededDataset| match d.source {
                DatasetSource::Suboptimal { threshold, .. } => threshold,
                _ => f64::NEG_INFINITY,
            };
            key(a).total_cmp(&key(b))
        });
        out
    }

    /// Locks the sweep root for this process: one local sweep of a root at
    /// a time (a second one would resume the runs the first is training).
    /// Cluster array tasks (`--only-index`) do not take it; the lock of
    /// each run directory keeps them apart.
    pub fn lock_root(&self) -> Result<DirLock, SweepError> {
        DirLock::acquire(&self.spec.root).map_err(|e| SweepError::Run {
            run_dir: self.spec.root.clone(),
            source: Box::new(e),
        })
    }

    /// Makes sure one needed dataset exists: expert datasets are collected
    /// (with the environment of the task's resolved configuration, on
    /// `threads` parallel environments) and written atomically when absent,
    /// and checked against the spec when present; given ones must exist.
    /// Returns whether it was collected now.
    pub fn ensure_dataset(
        &self,
        needed: &NeededDataset,
        threads: usize,
        stop: Option<Arc<AtomicBool>>,
        progress: impl FnMut(usize, usize) + Send,
    ) -> Result<bool, SweepError> {
        let path = &needed.path;
        let limit = match needed.source {
            DatasetSource::Suboptimal { .. } => {
                return self.ensure_suboptimal(needed, threads, stop, progress);
            }
            DatasetSource::Given => {
                if path.exists() {
                    return Ok(false);
                }
                return Err(SweepError::MissingDataset {
                    name: needed.name.clone(),
                    task: task_str(needed.task).into(),
                    path: path.clone(),
                });
            }
            DatasetSource::ExpertEpisodes { episodes, .. } => Limit::Episodes(episodes),
            DatasetSource::ExpertTransitions { transitions, .. } => Limit::Transitions(transitions),
        };
        let protocol = match needed.source {
            DatasetSource::ExpertEpisodes { protocol, .. } => protocol,
            _ => Protocol::WholeEpisodes,
        };
        // The spec refuses the authors' protocol with a transition budget.
        let collection = Collection::of(protocol, limit).map_err(|e| SweepError::Data {
            path: path.clone(),
            source: e,
        })?;
        let seed = match needed.source {
            DatasetSource::ExpertEpisodes { seed, .. }
            | DatasetSource::ExpertTransitions { seed, .. } => seed,
            DatasetSource::Given | DatasetSource::Suboptimal { .. } => {
                unreachable!("returned above")
            }
        };
        let (_, config) = self
            .env_configs
            .iter()
            .find(|(t, _)| *t == needed.task)
            .expect("every task of the grid has a config");
        let env = sim_env_config(&config.env);
        let check = |dataset: &equirl_data::Dataset| -> Result<(), SweepError> {
            let meta = dataset.meta();
            let (n_eps, n_steps) = (dataset.episodes().len(), dataset.total_steps());
            // An authors' dataset of n demos holds more than n episodes,
            // at least n of them finished; its metadata names n.
            let finished = dataset
                .episodes()
                .iter()
                .filter(|e| e.truncation() != Some(equirl_data::Truncation::Budget))
                .count();
            let count_ok = match (limit, collection) {
                (Limit::Episodes(n), Collection::Authors { .. }) => finished >= n,
                (Limit::Transitions(_), Collection::Authors { .. }) => false,
                (Limit::Episodes(n), _) => n_eps == n,
                (Limit::Transitions(m), _) => n_steps == m,
            };
            if count_ok
                && meta.collection == collection
                && meta.task == env.task
                && meta.obs_size == env.obs_size
                && meta.view == env.view
                && meta.seed == seed
                && meta.policy == "expert"
            {
                Ok(())
            } else {
                Err(SweepError::DatasetMismatch {
                    path: path.clone(),
                    found: format!(
                        "{n_eps} {} episodes ({n_steps} transitions) of {} at {} px ({} view), \
                         seed {}, collected as {}",
                        meta.policy,
                        meta.task,
                        meta.obs_size,
                        meta.view.name(),
                        meta.seed,
                        meta.collection
                    ),
                    expected: format!(
                        "{limit:?} of expert {} at {} px ({} view), seed {seed}, collected as \
                         {collection}",
                        env.task,
                        env.obs_size,
                        env.view.name()
                    ),
                })
            }
        };
        let read = || {
            read_dataset(path, &Expect::default()).map_err(|e| SweepError::Data {
                path: path.clone(),
                source: e,
            })
        };
        // Cluster array tasks needing the same dataset wait for the first
        // to collect it, rather than all collecting it.
        let (_lock, _) = lock_dataset_output(path, true).map_err(|e| SweepError::Data {
            path: path.clone(),
            source: e,
        })?;
        if path.exists() {
            check(&read()?)?;
            return Ok(false);
        }
        let what = match (limit, collection) {
            (Limit::Episodes(n), Collection::WholeEpisodes) => format!("{n} expert episodes"),
            (Limit::Episodes(n), _) => format!(
                "{n} expert demos by the authors' protocol ({AUTHORS_ENVS} lock-step environments \
                 until {n} episodes finished)"
            ),
            (Limit::Transitions(m), _) => format!("{m} expert transitions"),
        };
        let collect = CollectConfig {
            env: env.clone(),
            limit,
            protocol,
            seed,
            threads: threads.max(1),
            dataset_id: None,
            description: format!(
                "{what} of {} at {} px, seed {seed}, collected by `equirl sweep`",
                env.task, env.obs_size
            ),
        };
        let dataset = collect_expert(&collect, progress).map_err(|e| SweepError::Data {
            path: path.clone(),
            source: e,
        })?;
        write_dataset(path, &dataset, false).map_err(|e| SweepError::Data {
            path: path.clone(),
            source: e,
        })?;
        Ok(true)
    }
}

impl Grid {
    /// The same grid, trained on `device`.
    pub fn with_device(mut self, device: DeviceSpec) -> Self {
        self.device = device;
        self
    }

    /// The burn device of [`Grid::device`].
    pub fn burn_device(&self) -> Result<Device, SweepError> {
        self.device.device().map_err(|e| SweepError::Spec {
            origin: "--device".into(),
            message: e.to_string(),
        })
    }
}

impl Grid {
    /// [`Grid::ensure_dataset`] for a sub-optimal dataset: trains (or
    /// resumes) the task's SACfD run of the dataset's seed until its
    /// evaluation return exceeds the threshold, then records greedily.
    /// `progress` counts environment steps of the training, then the
    /// episodes (or transitions) recorded. A present dataset is checked
    /// against the spec (task, size, threshold).
    fn ensure_suboptimal(
        &self,
        needed: &NeededDataset,
        threads: usize,
        stop: Option<Arc<AtomicBool>>,
        mut progress: impl FnMut(usize, usize) + Send,
    ) -> Result<bool, SweepError> {
        let DatasetSource::Suboptimal {
            threshold,
            episodes,
            transitions,
            seed,
            set,
        } = &needed.source
        else {
            unreachable!("called for sub-optimal datasets")
        };
        let path = &needed.path;
        let data_err = |e: DataError| SweepError::Data {
            path: path.clone(),
            source: e,
        };
        let limit = match (episodes, transitions) {
            (Some(n), _) => Limit::Episodes(*n),
            (None, Some(m)) => Limit::Transitions(*m),
            (None, None) => unreachable!("every row has a size"),
        };
        let (_, config) = self
            .env_configs
            .iter()
            .find(|(t, _)| *t == needed.task)
            .expect("every task of the grid has a config");
        let env = &config.env;
        // Array tasks needing the same dataset wait for the first to make it.
        let (_lock, _) = lock_dataset_output(path, true).map_err(data_err)?;
        if path.exists() {
            let dataset = read_dataset(path, &Expect::default()).map_err(data_err)?;
            let meta = dataset.meta();
            let found_threshold = meta.provenance.get("threshold").and_then(|t| t.as_f64());
            let size_ok = match limit {
                Limit::Episodes(n) => dataset.episodes().len() == n,
                Limit::Transitions(m) => dataset.total_steps() == m,
            };
            let sim = sim_env_config(env);
            if size_ok
                && found_threshold == Some(*threshold)
                && meta.task == sim.task
                && meta.obs_size == sim.obs_size
            {
                return Ok(false);
            }
            return Err(SweepError::DatasetMismatch {
                path: path.clone(),
                found: format!(
                    "{} episodes ({} transitions) of {} at {} px by policy {}, threshold {:?}",
                    dataset.episodes().len(),
                    dataset.total_steps(),
                    meta.task,
                    meta.obs_size,
                    meta.policy,
                    found_threshold
                ),
                expected: format!(
                    "{limit:?} of {} at {} px by SACfD past return {threshold}",
                    sim.task, sim.obs_size
                ),
            });
        }
        let run_dir = needed
            .source
            .suboptimal_run_dir(path)
            .expect("a sub-optimal source");
        let run_err = |e: RunError| SweepError::Run {
            run_dir: run_dir.clone(),
            source: Box::new(e),
        };
        let resumable = Checkpoints::new(&run_dir, KEEP_CHECKPOINTS)
            .latest()
            .map_err(|e| run_err(e.into()))?
            .is_some();
        let device = self.burn_device()?;
        let lower = (!resumable)
            .then(|| lower_reached_run(&run_dir, *seed, *threshold))
            .flatten();
        let spec = if resumable {
            let mut spec = OnlineSpec::of_run_dir(&run_dir).map_err(run_err)?;
            spec.threads = threads;
            spec.threshold = Some(*threshold);
            spec
        } else if let Some(from) = lower {
            // Continue the lower threshold's run in a copy (it keeps serving
            // its own datasets).
            let mut spec = OnlineSpec::of_run_dir(&from).map_err(run_err)?;
            spec.threads = threads;
            spec.threshold = Some(*threshold);
            OnlinePlan::new(spec.clone(), device.clone()).map_err(run_err)?;
            if run_dir.exists() {
                // Left by a copy or a start killed before its first checkpoint.
                std::fs::remove_dir_all(&run_dir)
                    .map_err(|e| run_err(AgentError::io("remove", &run_dir, e).into()))?;
            }
            branch_run(&from, &run_dir).map_err(run_err)?;
            spec.run_dir = run_dir.clone();
            spec
        } else {
            let mut overrides = vec![
                "algo=sacfd".to_string(),
                format!("env.task={}", task_str(needed.task)),
                format!("env.obs_size={}", env.obs_size),
                format!("env.drot={}", env.drot),
                format!("env.max_steps={}", env.max_steps),
                format!("seed={seed}"),
            ];
            overrides.extend(set.iter().cloned());
            OnlineSpec {
                source: self.spec.preset.clone(),
                overrides,
                start: if dir_has_entries(&run_dir) {
                    StartMode::Replace
                } else {
                    StartMode::Fresh
                },
                run_dir: run_dir.clone(),
                threads,
                threshold: Some(*threshold),
            }
        };
        let mut plan = OnlinePlan::new(spec, device.clone()).map_err(run_err)?;
        if let Some(flag) = stop {
            plan = plan.with_stop(flag);
        }
        let summary = train_online(&plan, &mut |p: &OnlineProgress| {
            progress(p.env_steps as usize, p.max_env_steps as usize)
        })
        .map_err(run_err)?;
        match summary.status {
            OnlineStatus::Reached => {}
            OnlineStatus::Interrupted => {
                return Err(run_err(RunError::Usage(format!(
                    "interrupted while training SACfD for {} (checkpointed at {} env steps): \
                     rerun the sweep to continue",
                    path.display(),
                    summary.env_steps
                ))));
            }
            status => {
                return Err(run_err(RunError::ThresholdNotReached {
                    run_dir: run_dir.clone(),
                    threshold: *threshold,
                    env_steps: summary.env_steps,
                    best: format!(
                        "{:?} ({status:?})",
                        summary.best_eval.map(|e| e.mean_return)
                    ),
                }));
            }
        }
        let record = RecordSpec {
            limit,
            seed: *seed,
            out: path.clone(),
            overwrite: false,
            dataset_id: None,
            threads: threads.max(1),
        };
        record_suboptimal(&run_dir, &record, &device, progress).map_err(run_err)?;
        Ok(true)
    }
}

/// A dataset the grid trains on.
#[derive(Debug, Clone, PartialEq)]
pub struct NeededDataset {
    /// Task.
    pub task: TaskKind,
    /// Row name.
    pub name: String,
    /// Where it comes from.
    pub source: DatasetSource,
    /// Directory.
    pub path: PathBuf,
}

/// The dataset rows of a spec, validated.
fn dataset_rows(spec: &SweepSpec, origin: &str) -> Result<Vec<DatasetRow>, SweepError> {
    let bad = |message: String| SweepError::Spec {
        origin: origin.into(),
        message,
    };
    let mut rows = Vec::new();
    // Rows of the authors' protocol whose label is the default demo count.
    let mut authors_defaults = Vec::new();
    for (i, d) in spec.datasets.iter().enumerate() {
        let key = format!("datasets[{i}]");
        match d.kind {
            DatasetKind::Expert | DatasetKind::Path
                if d.level.is_some() || d.threshold.is_some() || !d.set.is_empty() =>
            {
                return Err(bad(format!(
                    "{key}: `level`, `threshold` and `set` are for kind = \"suboptimal\""
                )));
            }
            DatasetKind::Expert => {
                let protocol = d.protocol.unwrap_or_default();
                if protocol == Protocol::Authors && !d.transitions.is_empty() {
                    return Err(bad(format!(
                        "{key}: protocol = \"authors\" stops after a number of finished \
                         episodes; give `episodes = [...]`, and `transitions` in an entry of \
                         its own"
                    )));
                }
                if d.name.is_some() || d.path.is_some() {
                    return Err(bad(format!(
                        "{key}: `name` and `path` are for kind = \"path\"; an expert entry is \
                         named by its episodes or transitions"
                    )));
                }
                if d.episodes.is_empty() && d.transitions.is_empty() {
                    return Err(bad(format!(
                        "{key}: kind = \"expert\" needs `episodes = [...]` or `transitions = [...]`"
                    )));
                }
                if d.label.is_some() && d.episodes.len() + d.transitions.len() > 1 {
                    return Err(bad(format!(
                        "{key}.label: one label for {} datasets; split the entry",
                        d.episodes.len() + d.transitions.len()
                    )));
                }
                for &n in &d.episodes {
                    if n == 0 {
                        return Err(bad(format!("{key}.episodes: 0 is not a dataset size")));
                    }
                    let name = match protocol {
                        Protocol::WholeEpisodes => format!("expert-{n}"),
                        Protocol::Authors => format!("expert-authors-{n}"),
                    };
                    if protocol == Protocol::Authors && d.label.is_none() {
                        authors_defaults.push(rows.len());
                    }
                    rows.push(DatasetRow {
                        name,
                        label: d.label.clone().unwrap_or_else(|| n.to_string()),
                        source: DatasetSource::ExpertEpisodes {
                            episodes: n,
                            seed: d.seed,
                            protocol,
                        },
                        path: None,
                    });
                }
                for &m in &d.transitions {
                    if m == 0 {
                        return Err(bad(format!("{key}.transitions: 0 is not a dataset size")));
                    }
                    rows.push(DatasetRow {
                        name: format!("expert-{m}t"),
                        label: d
                            .label
                            .clone()
                            .unwrap_or_else(|| format!("{m} transitions")),
                        source: DatasetSource::ExpertTransitions {
                            transitions: m,
                            seed: d.seed,
                        },
                        path: None,
                    });
                }
            }
            DatasetKind::Suboptimal => {
                let threshold = match (d.level, d.threshold) {
                    (Some(level), None) => level.threshold(),
                    (None, Some(t)) if t.is_finite() => t,
                    _ => {
                        return Err(bad(format!(
                            "{key}: kind = \"suboptimal\" needs one of `level = \"near-random\" | \
                             \"medium\"` and `threshold = R` (a finite return)"
                        )));
                    }
                };
                if d.name.is_some() || d.path.is_some() || d.protocol.is_some() {
                    return Err(bad(format!(
                        "{key}: `name`, `path` and `protocol` are not for kind = \"suboptimal\""
                    )));
                }
                let sizes = d.episodes.len() + d.transitions.len();
                if sizes == 0 {
                    return Err(bad(format!(
                        "{key}: kind = \"suboptimal\" needs `episodes = [...]` or `transitions = [...]`"
                    )));
                }
                if d.label.is_some() && sizes > 1 {
                    return Err(bad(format!(
                        "{key}.label: one label for {sizes} datasets; split the entry"
                    )));
                }
                let (stem, title) = match Level::of_threshold(threshold) {
                    Some(Level::NearRandom) => ("near-random".to_string(), "Near-Random"),
                    Some(Level::Medium) => ("medium".to_string(), "Medium"),
                    None => (format!("r{threshold}"), "Return >"),
                };
                let sized = d
                    .episodes
                    .iter()
                    .map(|&n| (Some(n), None, format!("{stem}-{n}"), format!("{n}")))
                    .chain(d.transitions.iter().map(|&m| {
                        (
                            None,
                            Some(m),
                            format!("{stem}-{m}t"),
                            format!("{m} transitions"),
                        )
                    }));
                for (episodes, transitions, name, size) in sized {
                    if episodes == Some(0) || transitions == Some(0) {
                        return Err(bad(format!("{key}: 0 is not a dataset size")));
                    }
                    let default_label = match (Level::of_threshold(threshold), sizes) {
                        (Some(_), 1) => title.to_string(),
                        (Some(_), _) => format!("{title}, {size}"),
                        (None, _) => format!("{title} {threshold}, {size}"),
                    };
                    rows.push(DatasetRow {
                        name,
                        label: d.label.clone().unwrap_or(default_label),
                        source: DatasetSource::Suboptimal {
                            threshold,
                            episodes,
                            transitions,
                            seed: d.seed,
                            set: d.set.clone(),
                        },
                        path: None,
                    });
                }
            }
            DatasetKind::Path => {
                let (Some(name), Some(path)) = (&d.name, &d.path) else {
                    return Err(bad(format!(
                        "{key}: kind = \"path\" needs `name` and `path` (`{{task}}` in the path is \
                         replaced by the task name)"
                    )));
                };
                if !d.episodes.is_empty() || !d.transitions.is_empty() || d.protocol.is_some() {
                    return Err(bad(format!(
                        "{key}: `episodes`/`transitions`/`protocol` are for kind = \"expert\""
                    )));
                }
                check_name(origin, &format!("{key}.name"), name)?;
                rows.push(DatasetRow {
                    name: name.clone(),
                    label: d.label.clone().unwrap_or_else(|| name.clone()),
                    source: DatasetSource::Given,
                    path: Some(path.clone()),
                });
            }
        }
    }
    // Both protocols at the same count would share a label: mark the authors'.
    for i in authors_defaults {
        if rows.iter().filter(|r| r.label == rows[i].label).count() > 1 {
            rows[i].label.push_str(" (authors')");
        }
    }
    Ok(rows)
}

/// The overrides of one cell, in the order applied: the spec's `set`, then
/// task, algorithm, network kinds, updates, evaluation, seed, and the
/// variant's own `set` last.
fn cell_overrides(spec: &SweepSpec, task: TaskKind, v: &VariantSpec, seed: u64) -> Vec<String> {
    let mut o = spec.set.clone();
    o.push(format!("env.task={}", task_str(task)));
    o.push(format!("algo={}", v.algo.name()));
    o.push(format!("nets.actor={}", kind_name(v.actor)));
    o.push(format!("nets.critic={}", kind_name(v.critic)));
    o.push(format!(
        "nets.value={}",
        kind_name(v.value.unwrap_or(v.critic))
    ));
    if let Some(n) = v.updates.or(spec.updates) {
        o.push(format!("train.updates={n}"));
    }
    if let Some(k) = spec.eval_every {
        o.push(format!("eval.every={k}"));
    }
    if let Some(n) = spec.eval_episodes {
        o.push(format!("eval.episodes={n}"));
    }
    o.push(format!("seed={seed}"));
    o.extend(v.set.iter().cloned());
    o
}

/// A row or column name with its label.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Label {
    /// Directory name.
    pub name: String,
    /// Table label.
    pub label: String,
}

/// A cell as recorded in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestCell {
    /// Grid index.
    pub index: usize,
    /// Task.
    pub task: TaskKind,
    /// Dataset row name.
    pub dataset: String,
    /// Variant column name.
    pub variant: String,
    /// Training seed.
    pub seed: u64,
    /// Run directory, relative to the sweep root.
    pub run_dir: PathBuf,
    /// Updates the run is configured for.
    pub updates: u64,
}

/// `ROOT/sweep.json`: what a report needs to lay out a sweep's tables
/// (row and column order and labels, the expected seeds) without the spec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Sweep name.
    pub name: String,
    /// Table caption.
    pub title: Option<String>,
    /// Header of the dataset column.
    pub dataset_column: String,
    /// Preset.
    pub preset: String,
    /// Tasks, in row order.
    pub tasks: Vec<TaskKind>,
    /// Dataset rows, in order.
    pub datasets: Vec<Label>,
    /// Variant columns, in order.
    pub variants: Vec<Label>,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Every cell.
    pub cells: Vec<ManifestCell>,
}

impl Manifest {
    /// Reads `ROOT/sweep.json`, if there is one.
    pub fn read(root: &Path) -> Result<Option<Self>, AgentError> {
        let path = root.join(MANIFEST_FILE);
        if path.is_file() {
            read_json(&path).map(Some)
        } else {
            Ok(None)
        }
    }
}

/// Where a cell stands, from its run directory.
#[derive(Debug, Clone, PartialEq)]
pub enum CellStatus {
    /// Nothing run yet (or killed before its first checkpoint).
    Pending,
    /// Started and not finished: resumes from the checkpoint at `step`.
    Partial {
        /// Updates done (latest checkpoint).
        step: u64,
    },
    /// Being trained now by another process (it holds the run's lock): a
    /// sweep leaves it alone.
    Running {
        /// Updates done (latest checkpoint; 0 before the first).
        step: u64,
    },
    /// Its summary says `running` but no process holds its lock: the
    /// process died (kill -9, power loss). Resumes from `step` like
    /// [`CellStatus::Partial`].
    Stale {
        /// Updates done (latest checkpoint).
        step: u64,
    },
    /// Finished at the updates the spec asks for.
    Complete {
        /// The run's summary.
        summary: Box<RunSummary>,
    },
    /// Stopped by a non-finite loss; not retried.
    Diverged {
        /// The update the last good checkpoint holds.
        step: u64,
        /// The error recorded in the summary.
        error: String,
    },
}

impl CellStatus {
    /// A short word for listings.
    pub fn word(&self) -> String {
        match self {
            CellStatus::Pending => "pending".into(),
            CellStatus::Partial { step } => format!("partial@{step}"),
            CellStatus::Running { step } => format!("running@{step}"),
            CellStatus::Stale { step } => format!("stale@{step}"),
            CellStatus::Complete { .. } => "complete".into(),
            CellStatus::Diverged { step, .. } => format!("diverged@{step}"),
        }
    }

    /// Whether a sweep runs this cell (pending, partial or stale).
    pub fn runnable(&self) -> bool {
        matches!(
            self,
            CellStatus::Pending | CellStatus::Partial { .. } | CellStatus::Stale { .. }
        )
    }
}

/// The status of a cell, read from its run directory.
pub fn cell_status(cell: &Cell) -> Result<CellStatus, SweepError> {
    let latest = Checkpoints::new(&cell.run_dir, KEEP_CHECKPOINTS).latest()?;
    let checkpoint_step = || -> Option<u64> {
        latest
            .as_ref()?
            .file_name()?
            .to_str()?
            .strip_prefix("step-")?
            .parse()
            .ok()
    };
    let summary = match RunSummary::read(&cell.run_dir) {
        Ok(s) => Some(s),
        Err(_) if !cell.run_dir.join(equirl_agents::run::SUMMARY_FILE).exists() => None,
        Err(e) => return Err(e.into()),
    };
    if DirLock::is_held(&cell.run_dir) {
        return Ok(CellStatus::Running {
            step: checkpoint_step().unwrap_or(0),
        });
    }
    Ok(match summary {
        Some(s) if s.status == RunStatus::Complete && s.step >= cell.updates => {
            CellStatus::Complete {
                summary: Box::new(s),
            }
        }
        Some(s) if s.status == RunStatus::Diverged => CellStatus::Diverged {
            step: checkpoint_step().unwrap_or(0),
            error: s.error.unwrap_or_default(),
        },
        Some(s) if s.status == RunStatus::Running && checkpoint_step().is_some() => {
            CellStatus::Stale {
                step: checkpoint_step().unwrap_or(0),
            }
        }
        _ => match checkpoint_step() {
            Some(step) => CellStatus::Partial { step },
            None => CellStatus::Pending,
        },
    })
}

/// How a runnable cell starts: fresh into an empty directory, replacing the
/// files of a run killed before its first checkpoint, or resuming.
pub fn start_mode(cell: &Cell, status: &CellStatus) -> StartMode {
    match status {
        CellStatus::Partial { .. } | CellStatus::Stale { .. } => StartMode::Resume,
        _ if dir_has_entries(&cell.run_dir) => StartMode::Replace,
        _ => StartMode::Fresh,
    }
}

fn dir_has_entries(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|d| {
        d.flatten()
            .any(|e| e.file_name() != equirl_agents::lock::LOCK_FILE)
    })
}

/// The training request of a cell.
pub fn run_spec(grid: &Grid, cell: &Cell, start: StartMode, threads: usize) -> RunSpec {
    RunSpec {
        source: grid.spec.preset.clone(),
        overrides: cell.overrides.clone(),
        dataset: cell.dataset_path.clone(),
        run_dir: cell.run_dir.clone(),
        start,
        threads,
        skip_checksums: false,
    }
}

/// Trains one cell in this process (fresh, replacing or resuming as its
/// directory requires) on `threads` threads; a finished cell returns its
/// summary without training. `stop` ends it after a checkpoint.
pub fn run_cell(
    grid: &Grid,
    cell: &Cell,
    threads: usize,
    device: &Device,
    stop: Option<Arc<AtomicBool>>,
    progress: &mut (dyn FnMut(&CellProgress) + Send),
) -> Result<RunSummary, SweepError> {
    let status = cell_status(cell)?;
    match status {
        CellStatus::Complete { summary } => return Ok(*summary),
        CellStatus::Diverged { .. } => {
            return Ok(RunSummary::read(&cell.run_dir)?);
        }
        _ => {}
    }
    let run_err = |e: RunError| SweepError::Run {
        run_dir: cell.run_dir.clone(),
        source: Box::new(e),
    };
    let spec = run_spec(grid, cell, start_mode(cell, &status), threads);
    let mut plan = TrainPlan::new(spec, device.clone()).map_err(run_err)?;
    if let Some(flag) = stop {
        plan = plan.with_stop(flag);
    }
    train(&plan, &mut |p: &TrainProgress| {
        progress(&CellProgress::from(p))
    })
    .map_err(run_err)
}

/// A cell's progress as a worker reports it (also one JSON line of the
/// `equirl sweep --worker` protocol between a sweep and its child processes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellProgress {
    /// Updates applied.
    pub step: u64,
    /// Updates the run is configured for.
    pub updates: u64,
    /// Updates per second in this segment.
    pub updates_per_s: f64,
    /// Latest evaluation: (update, mean return, success rate).
    pub last_eval: Option<(u64, f64, f64)>,
    /// Best evaluation return so far.
    pub best_return: Option<f64>,
    /// Evaluation episodes done / total while evaluating.
    pub evaluating: Option<(usize, usize)>,
}

impl From<&TrainProgress> for CellProgress {
    fn from(p: &TrainProgress) -> Self {
        Self {
            step: p.step,
            updates: p.updates,
            updates_per_s: p.updates_per_s,
            last_eval: p.last_eval.map(|e| (e.step, e.mean_return, e.success_rate)),
            best_return: p.best_eval.map(|e| e.mean_return),
            evaluating: match p.phase {
                Phase::Evaluating { done, total } => Some((done, total)),
                Phase::Updating => None,
            },
        }
    }
}

/// Splits `cores` into K workers × T threads per run for `cells` runnable
/// cells: both given → as given; only T → K = cores / T; only K → T =
/// cores / K; neither → T = 1 and K = cores. K never exceeds the cells
/// (and is at least 1), T is at least 1.
pub fn pool_size(
    cores: usize,
    cells: usize,
    workers: Option<usize>,
    threads: Option<usize>,
) -> (usize, usize) {
    let cores = cores.max(1);
    let (k, t) = match (workers, threads) {
        (Some(k), Some(t)) => (k, t),
        (None, Some(t)) => ((cores / t.max(1)).max(1), t),
        (Some(k), None) => (k, (cores / k.max(1)).max(1)),
        (None, None) => (cores, 1),
    };
    (k.min(cells).max(1), t.max(1))
}

/// What a worker pool reports to the caller's thread.
#[derive(Debug, Clone)]
pub enum PoolEvent {
    /// Worker `worker` started cell `index`.
    Started {
        /// Worker slot.
        worker: usize,
        /// Cell index.
        index: usize,
    },
    /// Progress of the cell a worker runs.
    Progress {
        /// Worker slot.
        worker: usize,
        /// Cell index.
        index: usize,
        /// Where it stands.
        progress: CellProgress,
    },
    /// A cell ended (complete, interrupted, or failed).
    Finished {
        /// Worker slot.
        worker: usize,
        /// Cell index.
        index: usize,
        /// Its summary, or the error message.
        result: Result<RunSummary, String>,
    },
}

/// Runs `cells` (grid indices) on `workers` threads, each calling
/// `execute(worker, cell_index, report)` for one cell at a time, in order;
/// events arrive at `on_event` on the calling thread. When `stop` is set no
/// further cell is started (the executor should stop the running ones
/// itself). Returns each started cell's result, in start order.
pub fn run_pool<E>(
    cells: &[usize],
    workers: usize,
    stop: &AtomicBool,
    execute: E,
    mut on_event: impl FnMut(&PoolEvent),
) -> Vec<(usize, Result<RunSummary, String>)>
where
    E: Fn(usize, usize, &mut (dyn FnMut(CellProgress) + Send)) -> Result<RunSummary, String> + Sync,
{
    let next = AtomicUsize::new(0);
    let (tx, rx) = mpsc::channel::<PoolEvent>();
    let mut results = Vec::new();
    std::thread::scope(|scope| {
        for worker in 0..workers.max(1) {
            let tx = tx.clone();
            let (next, execute) = (&next, &execute);
            scope.spawn(move || {
                loop {
                    if stop.load(Ordering::SeqCst) {
                        break;
                    }
                    let slot = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&index) = cells.get(slot) else { break };
                    let _ = tx.send(PoolEvent::Started { worker, index });
                    let mut report = |progress: CellProgress| {
                        let _ = tx.send(PoolEvent::Progress {
                            worker,
                            index,
                            progress,
                        });
                    };
                    let result = execute(worker, index, &mut report);
                    let _ = tx.send(PoolEvent::Finished {
                        worker,
                        index,
                        result,
                    });
                }
            });
        }
        drop(tx);
        for event in rx {
            if let PoolEvent::Finished { index, result, .. } = &event {
                results.push((*index, result.clone()));
            }
            on_event(&event);
        }
    });
    results
}

#[cfg(test)]
mod tests;
