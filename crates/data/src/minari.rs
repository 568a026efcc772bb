//! Minari-compatible dataset directories, in Minari's Arrow storage layout
//! (minari ≥ 0.5, `data_format: "arrow"`), so minari, pyarrow and d3rlpy read
//! what the Rust side writes:
//!
//! ```text
//! PATH/                          the dataset directory (Minari's <dataset_id>/)
//!   data/
//!     metadata.json              Minari's dataset keys + an "equirl" object
//!     0/part-0.arrow             episode 0: Arrow IPC file, one record batch of T+1 rows
//!     0/metadata.json            {"id": 0, "total_steps": T, "seed": s, "equirl": {...}}
//!     1/…
//! ```
//!
//! Columns of an episode file, as minari's `ArrowStorage` writes them
//! (actions, rewards and flags are padded with one zero row so every column
//! has the T + 1 rows of the observations; readers drop the pad):
//!
//! | column | Arrow type | rows |
//! |---|---|---|
//! | `observations` | `fixed_size_list<float32>[C·H·H]` (Box `[C, H, H]`, row-major) | T + 1 |
//! | `actions` | `fixed_size_list<float32>[5]` | T + pad |
//! | `rewards` | `float64` | T + pad |
//! | `terminations`, `truncations` | `bool` | T + pad |
//! | `infos` | `struct<holding: bool>` | T + 1 |
//!
//! Depth is stored as the simulator's `f32` values, bit for bit: they come
//! from a continuous rasteriser, so no integer code would reconstruct them
//! exactly. The observation is stored as the full C-channel network input
//! because that *is* the MDP state (SPEC §2): Python users get exactly what
//! the agents see, as a plain Box. Its channels depend on the dataset's view
//! (`equirl.view`, and the `view` of `equirl.env_config`):
//!
//! | view | C | channels | Box bounds |
//! |---|---|---|---|
//! | top-down (default; `equirl.view` absent) | 2 | depth, holding (tiled) | depth `[0, 0.32]` m, holding `[0, 1]` |
//! | `"side"` | 5 | R, G, B, depth, holding (tiled) | colour `[0, 1]`, depth `[0.1, 3]` m (near to far plane, along the camera axis), holding `[0, 1]` |
//!
//! A side-view transition costs 2.5× the bytes of a top-down one (the
//! observations are nearly all of it). A top-down dataset's files are
//! byte-for-byte what they were before the side view existed.
//!
//! Reading validates everything (files present, schemas, shapes, lengths,
//! value ranges, task, and the metadata's own counts and returns) and reports
//! the first problem with the file it is in. The Arrow decoder only sees
//! bytes whose footer and block bounds were checked first, and a file is
//! only read when it is a regular file of a size its metadata allows.
//!
//! The dataset metadata records the length and XXH3-64 of every episode file
//! (`equirl.checksums`, see [`crate::checksum`]); reading checks them unless
//! [`Expect::skip_checksums`] is set. Datasets written before checksums
//! existed have none and are read without.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, RecordBatch,
    StructArray,
};
use arrow_buffer::Buffer;
use arrow_ipc::reader::FileDecoder;
use arrow_ipc::writer::FileWriter;
use arrow_schema::{ArrowError, DataType, Field, Fields, Schema};
use equirl_sim::{ObsView, TaskKind};
use serde::{Deserialize, Serialize};

use crate::checksum::{Checksums, FileDigest, FileStatus, verify_files};
use crate::collect::Collection;
use crate::dataset::{Dataset, DatasetMeta};
use crate::episode::{
    ACTION_DIM, DEPTH_MAX, Episode, EpisodeParts, GAMMA, RGB_CHANNELS, SIDE_DEPTH_MAX,
    SIDE_DEPTH_MIN, Truncation,
};
use crate::error::{DataError, Result};

/// Sub-directory of a dataset directory that holds metadata and episodes.
pub const DATA_DIR: &str = "data";
/// Name of the dataset and episode metadata files.
pub const METADATA_FILE: &str = "metadata.json";
/// Name of an episode's Arrow IPC file (pyarrow's `write_dataset` default).
pub const EPISODE_FILE: &str = "part-0.arrow";
/// The Minari version whose format we write (Minari checks it on load).
pub const MINARI_VERSION: &str = "0.5.4";
/// Version of the `equirl` metadata object; bumped on incompatible changes.
pub const FORMAT_VERSION: u32 = 1;

/// Agreement allowed between returns stored in metadata and recomputed ones
/// (they only differ by JSON float formatting).
const RETURN_TOLERANCE: f64 = 1e-9;

/// What the caller expects of a dataset it reads; `None` accepts anything.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Expect {
    /// Task the dataset must hold.
    pub task: Option<TaskKind>,
    /// Observation side length the dataset must have.
    pub obs_size: Option<usize>,
    /// Read without checking the recorded checksums (`--no-verify`).
    pub skip_checksums: bool,
}

/// Dataset-level `metadata.json`: Minari's keys plus ours under `equirl`.
#[derive(Debug, Serialize, Deserialize)]
struct DatasetFile {
    total_episodes: usize,
    total_steps: usize,
    data_format: String,
    #[serde(default)]
    jpeg_encoding: bool,
    observation_space: String,
    action_space: String,
    dataset_id: String,
    #[serde(default)]
    algorithm_name: String,
    #[serde(default)]
    description: String,
    minari_version: String,
    #[serde(default)]
    dataset_size: f64,
    equirl: EquirlFile,
}

/// Our own dataset metadata, nested so it cannot clash with Minari's keys.
#[derive(Debug, Serialize, Deserialize)]
struct EquirlFile {
    format_version: u32,
    task: TaskKind,
    obs_size: usize,
    /// [`DatasetMeta::view`]; absent for the top-down view (every file
    /// written before the side view existed), so top-down metadata is
    /// byte-for-byte what it was.
    #[serde(default, skip_serializing_if = "ObsView::is_top_down")]
    view: ObsView,
    policy: String,
    seed: u64,
    env_config: serde_json::Value,
    gamma: f64,
    mean_return: f64,
    success_rate: f64,
    /// [`DatasetMeta::provenance`]; absent for expert data (older files
    /// never have it, so it is optional rather than a format change).
    #[serde(default, skip_serializing_if = "serde_json::Value::is_null")]
    provenance: serde_json::Value,
    /// [`DatasetMeta::collection`], e.g. `{"protocol": "authors", "envs": 5,
    /// "until_finished": 1}`; absent in files written before it was recorded,
    /// which were all whole-episode collections.
    #[serde(default)]
    collection: Collection,
    /// Length and XXH3-64 of every episode file, by path under `data/`
    /// (`0/part-0.arrow`, `0/metadata.json`, …); empty in datasets written
    /// before checksums were recorded.
    #[serde(default, skip_serializing_if = "Checksums::is_empty")]
    checksums: Checksums,
}

/// An episode's `metadata.json`.
#[derive(Debug, Serialize, Deserialize)]
struct EpisodeFile {
    id: usize,
    total_steps: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    seed: Option<u64>,
    equirl: EpisodeEquirl,
}

#[derive(Debug, Serialize, Deserialize)]
struct EpisodeEquirl {
    task: TaskKind,
    truncation: Option<Truncation>,
    discounted_return: f64,
}

// ---------------------------------------------------------------- writing

/// Writes `dataset` as a Minari dataset directory at `path`, atomically: it
/// is built in a sibling `PATH.tmp-…` directory and renamed into place, so
/// `path` never holds a half-written dataset.
///
/// With `overwrite`, an existing dataset (or empty directory) at `path` is
/// replaced; anything else there is refused, so `--force` cannot delete
/// unrelated files.
///
/// # Errors
/// [`DataError::AlreadyExists`] if `path` exists and `overwrite` is false,
/// [`DataError::Invalid`] if `overwrite` would replace something that is not
/// a dataset, [`DataError::Io`] / [`DataError::Arrow`] on write failures.
pub fn write_dataset(path: &Path, dataset: &Dataset, overwrite: bool) -> Result<()> {
    let exists = fs::symlink_metadata(path).is_ok();
    if exists {
        if !overwrite {
            return Err(DataError::AlreadyExists { path: path.into() });
        }
        check_replaceable(path)?;
    }
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent)
            .map_err(|e| DataError::io("cannot create directory", parent, e))?;
    }
    let staging = sibling(path, "tmp")?;
    if let Err(err) = write_tree(&staging, dataset) {
        let _ = fs::remove_dir_all(&staging);
        return Err(err);
    }
    if !exists {
        return fs::rename(&staging, path).map_err(|e| {
            let _ = fs::remove_dir_all(&staging);
            DataError::io("cannot move the finished dataset into place at", path, e)
        });
    }
    let old = sibling(path, "old")?;
    fs::rename(path, &old).map_err(|e| {
        let _ = fs::remove_dir_all(&staging);
        DataError::io("cannot move the replaced dataset aside:", path, e)
    })?;
    if let Err(e) = fs::rename(&staging, path) {
        let _ = fs::rename(&old, path);
        let _ = fs::remove_dir_all(&staging);
        return Err(DataError::io(
            "cannot move the finished dataset into place at",
            path,
            e,
        ));
    }
    fs::remove_dir_all(&old)
        .map_err(|e| DataError::io("cannot remove the replaced dataset", &old, e))
}

/// `--force` may only replace a dataset directory or an empty directory.
fn check_replaceable(path: &Path) -> Result<()> {
    let is_dataset = path.join(DATA_DIR).join(METADATA_FILE).is_file();
    let is_empty_dir = fs::read_dir(path)
        .map(|mut d| d.next().is_none())
        .unwrap_or(false);
    if is_dataset || is_empty_dir {
        Ok(())
    } else {
        Err(DataError::invalid(
            path,
            format!(
                "exists and is not a dataset directory (no {DATA_DIR}/{METADATA_FILE}); refusing to replace it"
            ),
        ))
    }
}

/// A unique sibling of `path` named `NAME.TAG-PID-NANOS`.
fn sibling(path: &Path, tag: &str) -> Result<PathBuf> {
    let name = path
        .file_name()
        .ok_or_else(|| DataError::invalid(path, "a dataset path must end in a directory name"))?;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let mut name = name.to_os_string();
    name.push(format!(".{tag}-{}-{nanos}", std::process::id()));
    Ok(path.with_file_name(name))
}

/// Writes the whole directory tree under `root` (which must not exist yet).
/// Files inside are written directly: the directory rename is the atomic step.
fn write_tree(root: &Path, dataset: &Dataset) -> Result<()> {
    let data = root.join(DATA_DIR);
    fs::create_dir_all(&data).map_err(|e| DataError::io("cannot create directory", &data, e))?;
    let meta = dataset.meta();
    let mut bytes_written = 0u64;
    let mut checksums = Checksums::new();
    let mut record = |name: String, digest: FileDigest| {
        bytes_written += digest.bytes;
        checksums.insert(name, digest);
    };
    for (i, episode) in dataset.episodes().iter().enumerate() {
        let dir = data.join(i.to_string());
        fs::create_dir(&dir).map_err(|e| DataError::io("cannot create directory", &dir, e))?;
        let arrow_path = dir.join(EPISODE_FILE);
        let bytes = encode_episode(episode).map_err(|source| DataError::Arrow {
            path: arrow_path.clone(),
            source: source.into(),
        })?;
        record(
            format!("{i}/{EPISODE_FILE}"),
            write_file(&arrow_path, &bytes)?,
        );
        let ep_meta = EpisodeFile {
            id: i,
            total_steps: episode.len(),
            seed: episode.seed(),
            equirl: EpisodeEquirl {
                task: meta.task,
                truncation: episode.truncation(),
                discounted_return: episode.discounted_return(GAMMA),
            },
        };
        record(
            format!("{i}/{METADATA_FILE}"),
            write_json(&dir.join(METADATA_FILE), &ep_meta)?,
        );
    }
    let file = DatasetFile {
        total_episodes: dataset.episodes().len(),
        total_steps: dataset.total_steps(),
        data_format: "arrow".into(),
        jpeg_encoding: false,
        observation_space: observation_space_json(meta.view, meta.obs_size),
        action_space: action_space_json(),
        dataset_id: meta.dataset_id.clone(),
        algorithm_name: meta.policy.clone(),
        description: meta.description.clone(),
        minari_version: MINARI_VERSION.into(),
        // Minari reports sizes in MB rounded to 0.1; the metadata file itself is left out.
        dataset_size: (bytes_written as f64 / 1e5).round() / 10.0,
        equirl: EquirlFile {
            format_version: FORMAT_VERSION,
            task: meta.task,
            obs_size: meta.obs_size,
            view: meta.view,
            policy: meta.policy.clone(),
            seed: meta.seed,
            env_config: meta.env_config.clone(),
            gamma: GAMMA,
            mean_return: dataset.mean_return(),
            success_rate: dataset.success_rate(),
            provenance: meta.provenance.clone(),
            collection: meta.collection,
            checksums,
        },
    };
    write_json(&data.join(METADATA_FILE), &file)?;
    Ok(())
}

/// Writes `bytes` to `path` and returns their digest.
fn write_file(path: &Path, bytes: &[u8]) -> Result<FileDigest> {
    use std::io::Write;
    let mut f = fs::File::create(path).map_err(|e| DataError::io("cannot create", path, e))?;
    f.write_all(bytes)
        .and_then(|()| f.sync_all())
        .map_err(|e| DataError::io("cannot write", path, e))?;
    Ok(FileDigest::of(bytes))
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<FileDigest> {
    let bytes = serde_json::to_vec(value).map_err(|source| DataError::Json {
        path: path.into(),
        source,
    })?;
    write_file(path, &bytes)
}

/// Values in one stored observation of `view` and side `obs_size`: `C·H·H`.
fn obs_len(view: ObsView, obs_size: usize) -> usize {
    view.channels() * obs_size * obs_size
}

/// The Arrow schema of an episode file for `view` observations of side `obs_size`.
fn episode_schema(view: ObsView, obs_size: usize) -> Schema {
    let obs_len = i32::try_from(obs_len(view, obs_size)).unwrap_or(i32::MAX);
    let item = || Arc::new(Field::new("item", DataType::Float32, true));
    Schema::new(vec![
        Field::new(
            "observations",
            DataType::FixedSizeList(item(), obs_len),
            true,
        ),
        Field::new(
            "actions",
            DataType::FixedSizeList(item(), ACTION_DIM as i32),
            true,
        ),
        Field::new("rewards", DataType::Float64, true),
        Field::new("terminations", DataType::Boolean, true),
        Field::new("truncations", DataType::Boolean, true),
        Field::new("infos", DataType::Struct(info_fields()), true),
    ])
}

fn info_fields() -> Fields {
    Fields::from(vec![Field::new("holding", DataType::Boolean, true)])
}

/// One episode as the bytes of an Arrow IPC file with a single record batch.
fn encode_episode(episode: &Episode) -> Result<Vec<u8>, ArrowError> {
    let p = episode.parts();
    let frame_len = obs_len(p.view, p.obs_size);
    let rows = p.holding.len();
    let schema = Arc::new(episode_schema(p.view, p.obs_size));
    let mut obs = Vec::with_capacity(rows * frame_len);
    for t in 0..rows {
        episode.frame(t).extend_channels(&mut obs);
    }
    let mut actions: Vec<f32> = p.actions.iter().flatten().copied().collect();
    actions.extend([0.0; ACTION_DIM]);
    let pad_f64 = |v: &[f32]| -> Float64Array {
        v.iter()
            .map(|&x| f64::from(x))
            .chain([0.0])
            .collect::<Vec<_>>()
            .into()
    };
    let pad_bool = |v: &[bool]| -> BooleanArray {
        v.iter().copied().chain([false]).collect::<Vec<_>>().into()
    };
    let list = |values: Vec<f32>, size: usize| -> Result<ArrayRef, ArrowError> {
        let item = Arc::new(Field::new("item", DataType::Float32, true));
        let size = i32::try_from(size)
            .map_err(|_| ArrowError::InvalidArgumentError("list too long".into()))?;
        Ok(Arc::new(FixedSizeListArray::try_new(
            item,
            size,
            Arc::new(Float32Array::from(values)),
            None,
        )?))
    };
    let infos = StructArray::try_new(
        info_fields(),
        vec![Arc::new(BooleanArray::from(p.holding.clone())) as ArrayRef],
        None,
    )?;
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            list(obs, frame_len)?,
            list(actions, ACTION_DIM)?,
            Arc::new(pad_f64(&p.rewards)),
            Arc::new(pad_bool(&p.terminations)),
            Arc::new(pad_bool(&p.truncations)),
            Arc::new(infos),
        ],
    )?;
    let mut writer = FileWriter::try_new(Vec::new(), &schema)?;
    writer.write(&batch)?;
    writer.finish()?;
    writer.into_inner()
}

/// Minari's serialisation of a float32 Box: `low`/`high` as nested lists of
/// the full shape (what `minari.serialization.serialize_space` emits).
fn box_space_json(shape: &[usize], low: &[f32], high: &[f32]) -> String {
    fn nested(out: &mut String, shape: &[usize], values: &[f32]) {
        out.push('[');
        match shape {
            [n] => {
                for (i, v) in values[..*n].iter().enumerate() {
                    if i > 0 {
                        out.push_str(", ");
                    }
                    out.push_str(
                        &serde_json::Number::from_f64(f64::from(*v))
                            .map_or("null".into(), |n| n.to_string()),
                    );
                }
            }
            [n, rest @ ..] => {
                let stride: usize = rest.iter().product();
                for i in 0..*n {
                    if i > 0 {
                        out.push_str(", ");
                    }
                    nested(out, rest, &values[i * stride..(i + 1) * stride]);
                }
            }
            [] => {}
        }
        out.push(']');
    }
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let mut out = format!(
        "{{\"type\": \"Box\", \"dtype\": \"float32\", \"shape\": [{}], \"low\": ",
        dims.join(", ")
    );
    nested(&mut out, shape, low);
    out.push_str(", \"high\": ");
    nested(&mut out, shape, high);
    out.push('}');
    out
}

/// Bounds of the observation Box, channel by channel: top-down depth in
/// `[0, DEPTH_MAX]`; side colour in `[0, 1]` and depth in
/// `[SIDE_DEPTH_MIN, SIDE_DEPTH_MAX]`; the holding flag in `[0, 1]`.
fn observation_bounds(view: ObsView, obs_size: usize) -> (Vec<f32>, Vec<f32>) {
    let hh = obs_size * obs_size;
    let mut channels: Vec<(f32, f32)> = match view {
        ObsView::TopDown => vec![(0.0, DEPTH_MAX)],
        ObsView::Side => {
            let mut c = vec![(0.0, 1.0); RGB_CHANNELS];
            c.push((SIDE_DEPTH_MIN, SIDE_DEPTH_MAX));
            c
        }
    };
    channels.push((0.0, 1.0));
    let plane = |v: f32| std::iter::repeat_n(v, hh);
    let low = channels.iter().flat_map(|&(lo, _)| plane(lo)).collect();
    let high = channels.iter().flat_map(|&(_, hi)| plane(hi)).collect();
    (low, high)
}

/// The observation Box `[C, H, H]` of `view`, as minari serialises it.
fn observation_space_json(view: ObsView, obs_size: usize) -> String {
    let (low, high) = observation_bounds(view, obs_size);
    box_space_json(&[view.channels(), obs_size, obs_size], &low, &high)
}

fn action_space_json() -> String {
    box_space_json(&[ACTION_DIM], &[-1.0; ACTION_DIM], &[1.0; ACTION_DIM])
}

// ---------------------------------------------------------------- reading

/// Reads and fully validates the dataset at `path` (the dataset directory,
/// or its `data/` folder).
///
/// # Errors
/// A [`DataError`] naming the offending file and problem: missing files,
/// unparsable JSON or Arrow, schemas or shapes that disagree with the
/// metadata, inconsistent lengths, out-of-range values, episodes of another
/// task, metadata counts or returns that disagree with the episodes, or a
/// dataset that fails `expect` ([`DataError::TaskMismatch`],
/// [`DataError::ObsSizeMismatch`]).
pub fn read_dataset(path: &Path, expect: &Expect) -> Result<Dataset> {
    let data = locate_data_dir(path)?;
    let meta_path = data.join(METADATA_FILE);
    let file: DatasetFile = read_json(&meta_path)?;
    let eq = &file.equirl;
    if file.data_format != "arrow" {
        return Err(DataError::invalid(
            &meta_path,
            format!("data_format is {:?}, expected \"arrow\"", file.data_format),
        ));
    }
    if eq.format_version != FORMAT_VERSION {
        return Err(DataError::invalid(
            &meta_path,
            format!(
                "equirl.format_version is {}, this build reads version {FORMAT_VERSION}",
                eq.format_version
            ),
        ));
    }
    if let Some(task) = &expect.task
        && *task != eq.task
    {
        return Err(DataError::TaskMismatch {
            path: meta_path,
            found: eq.task,
            expected: *task,
        });
    }
    if let Some(size) = expect.obs_size
        && size != eq.obs_size
    {
        return Err(DataError::ObsSizeMismatch {
            path: meta_path,
            found: eq.obs_size,
            expected: size,
        });
    }
    if eq.obs_size == 0 || eq.obs_size > 1024 {
        return Err(DataError::invalid(
            &meta_path,
            format!("equirl.obs_size is {}, expected 1 to 1024 px", eq.obs_size),
        ));
    }
    let (low, high) = observation_bounds(eq.view, eq.obs_size);
    check_box(
        &meta_path,
        "observation_space",
        &file.observation_space,
        &[eq.view.channels(), eq.obs_size, eq.obs_size],
        &low,
        &high,
    )
    .map_err(|e| match e {
        DataError::Invalid { path, problem } => DataError::Invalid {
            path,
            problem: format!("{problem} (equirl.view is {})", eq.view),
        },
        other => other,
    })?;
    check_box(
        &meta_path,
        "action_space",
        &file.action_space,
        &[ACTION_DIM],
        &[-1.0; ACTION_DIM],
        &[1.0; ACTION_DIM],
    )?;
    if file.total_episodes == 0 {
        return Err(DataError::invalid(
            &meta_path,
            "total_episodes is 0, expected at least one episode",
        ));
    }
    check_no_extra_episodes(&data, file.total_episodes)?;
    if file.total_episodes > MAX_EPISODES {
        return Err(DataError::invalid(
            &meta_path,
            format!(
                "total_episodes is {}, expected at most {MAX_EPISODES}",
                file.total_episodes
            ),
        ));
    }
    let sums = (!expect.skip_checksums && !eq.checksums.is_empty()).then_some(&eq.checksums);
    let mut episodes = Vec::with_capacity(file.total_episodes);
    for i in 0..file.total_episodes {
        episodes.push(read_episode(&data, i, eq.task, eq.view, eq.obs_size, sums)?);
    }
    let meta = DatasetMeta {
        dataset_id: file.dataset_id.clone(),
        task: eq.task,
        obs_size: eq.obs_size,
        view: eq.view,
        policy: eq.policy.clone(),
        seed: eq.seed,
        env_config: eq.env_config.clone(),
        description: file.description.clone(),
        provenance: eq.provenance.clone(),
        collection: eq.collection,
    };
    let dataset =
        Dataset::new(meta, episodes).map_err(|e| DataError::invalid(&meta_path, e.to_string()))?;
    let steps = dataset.total_steps();
    if steps != file.total_steps {
        return Err(DataError::invalid(
            &meta_path,
            format!(
                "total_steps is {}, but the episodes hold {steps} transitions",
                file.total_steps
            ),
        ));
    }
    let checks = [
        ("mean_return", eq.mean_return, dataset.mean_return()),
        ("success_rate", eq.success_rate, dataset.success_rate()),
    ];
    for (key, stored, actual) in checks {
        if !agrees(stored, actual) {
            return Err(DataError::invalid(
                &meta_path,
                format!("equirl.{key} is {stored}, but the episodes give {actual}"),
            ));
        }
    }
    Ok(dataset)
}

/// Checks every file whose checksum the dataset at `path` records, without
/// decoding anything: `(path under data/, status)` in path order, or `None`
/// for a dataset written before checksums were recorded.
///
/// # Errors
/// As [`read_dataset`] for a missing or unreadable dataset metadata file.
pub fn verify_dataset(path: &Path) -> Result<Option<Vec<(String, FileStatus)>>> {
    let data = locate_data_dir(path)?;
    let file: DatasetFile = read_json(&data.join(METADATA_FILE))?;
    let sums = &file.equirl.checksums;
    Ok((!sums.is_empty()).then(|| verify_files(&data, sums)))
}

/// Whether a figure stored in metadata matches the recomputed one (false for NaN).
fn agrees(stored: f64, actual: f64) -> bool {
    (stored - actual).abs() <= RETURN_TOLERANCE
}

/// The `data/` folder of a dataset directory, or `path` itself if it is one.
fn locate_data_dir(path: &Path) -> Result<PathBuf> {
    let nested = path.join(DATA_DIR);
    if nested.join(METADATA_FILE).is_file() {
        return Ok(nested);
    }
    if path.join(METADATA_FILE).is_file() {
        return Ok(path.to_path_buf());
    }
    if !path.exists() {
        return Err(DataError::invalid(path, "no such dataset directory"));
    }
    Err(DataError::invalid(
        path,
        format!("not a dataset directory: missing {DATA_DIR}/{METADATA_FILE}"),
    ))
}

/// The most episodes a dataset's metadata may list.
const MAX_EPISODES: usize = 1_000_000;

/// The largest metadata file read (the dataset's lists one checksum per file).
const MAX_JSON_BYTES: u64 = 256 << 20;

/// Reads a dataset file, refusing before reading anything that is not a
/// regular file (a link to `/dev/zero` would be read until memory runs out)
/// or whose size disagrees with the metadata: the recorded length where
/// `sums` has one, else at most `max_bytes`. Checks the recorded digest.
fn read_checked(
    path: &Path,
    name: &str,
    sums: Option<&Checksums>,
    max_bytes: u64,
) -> Result<Vec<u8>> {
    let stat = fs::metadata(path).map_err(|e| DataError::io("cannot read", path, e))?;
    if !stat.is_file() {
        return Err(DataError::invalid(
            path,
            "not a regular file (a device, a pipe or a directory): a dataset holds plain files",
        ));
    }
    let digest = match sums {
        Some(sums) => Some(sums.get(name).ok_or_else(|| {
            DataError::invalid(
                path,
                format!(
                    "{name} is not one of the files this dataset was written with (not in \
                     equirl.checksums); --no-verify reads it anyway"
                ),
            )
        })?),
        None => None,
    };
    let len = stat.len();
    match digest {
        Some(d) if len != d.bytes => {
            let found = FileDigest {
                bytes: len,
                xxh3: String::new(),
            };
            return Err(DataError::invalid(path, d.mismatch(&found)));
        }
        None if len > max_bytes => {
            return Err(DataError::invalid(
                path,
                format!("{len} bytes, more than the {max_bytes} its metadata allows"),
            ));
        }
        _ => {}
    }
    let bytes = fs::read(path).map_err(|e| DataError::io("cannot read", path, e))?;
    if let Some(d) = digest {
        d.check(path, &bytes)?;
    }
    Ok(bytes)
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let bytes = read_checked(path, "", None, MAX_JSON_BYTES)?;
    parse_json(path, &bytes)
}

fn parse_json<T: for<'de> Deserialize<'de>>(path: &Path, bytes: &[u8]) -> Result<T> {
    serde_json::from_slice(bytes).map_err(|source| DataError::Json {
        path: path.into(),
        source,
    })
}

/// Checks a serialised Box space: float32, the expected shape, and bounds
/// equal to ours (given as a scalar or as nested lists of the full shape).
fn check_box(
    path: &Path,
    key: &str,
    json: &str,
    shape: &[usize],
    low: &[f32],
    high: &[f32],
) -> Result<()> {
    let bad = |problem: String| DataError::invalid(path, format!("{key}: {problem}"));
    let value: serde_json::Value =
        serde_json::from_str(json).map_err(|e| bad(format!("not a serialised space ({e})")))?;
    let field = |name: &str| {
        value
            .get(name)
            .ok_or_else(|| bad(format!("missing \"{name}\"")))
    };
    if field("type")? != "Box" {
        return Err(bad(format!("type is {}, expected \"Box\"", field("type")?)));
    }
    if field("dtype")? != "float32" {
        return Err(bad(format!(
            "dtype is {}, expected \"float32\"",
            field("dtype")?
        )));
    }
    let found_shape: Option<Vec<usize>> = field("shape")?
        .as_array()
        .map(|a| {
            a.iter()
                .map(|d| d.as_u64().map(|d| d as usize))
                .collect::<Option<Vec<_>>>()
        })
        .unwrap_or(None);
    if found_shape.as_deref() != Some(shape) {
        return Err(bad(format!(
            "shape is {}, expected {shape:?}",
            field("shape")?
        )));
    }
    for (name, expected) in [("low", low), ("high", high)] {
        let mut flat = Vec::with_capacity(expected.len());
        flatten_bound(field(name)?, shape, &mut flat).map_err(|p| bad(format!("{name}: {p}")))?;
        let flat: Vec<f32> = if flat.len() == 1 {
            vec![flat[0]; expected.len()]
        } else {
            flat
        };
        if let Some(i) = flat.iter().zip(expected).position(|(a, b)| a != b) {
            return Err(bad(format!(
                "{name}[{i}] (flat index) is {}, expected {}",
                flat[i], expected[i]
            )));
        }
    }
    Ok(())
}

/// Flattens a scalar or a nested list of exactly `shape` into `out` (as f32,
/// the Box's dtype).
fn flatten_bound(
    value: &serde_json::Value,
    shape: &[usize],
    out: &mut Vec<f32>,
) -> Result<(), String> {
    if let Some(x) = value.as_f64() {
        out.push(x as f32);
        return Ok(());
    }
    let (n, rest) = shape
        .split_first()
        .ok_or_else(|| format!("expected a number, found {value}"))?;
    let items = value
        .as_array()
        .filter(|a| a.len() == *n)
        .ok_or_else(|| format!("expected a number or a list of {n}"))?;
    for item in items {
        if rest.is_empty() {
            out.push(
                item.as_f64()
                    .ok_or_else(|| format!("expected a number, found {item}"))?
                    as f32,
            );
        } else {
            flatten_bound(item, rest, out)?;
            if item.is_number() {
                return Err(format!("expected a list of {}, found {item}", rest[0]));
            }
        }
    }
    Ok(())
}

/// Numbered folders at or beyond `total` mean the metadata and the folder
/// disagree (a truncated write or a mixed-up copy).
fn check_no_extra_episodes(data: &Path, total: usize) -> Result<()> {
    let entries = fs::read_dir(data).map_err(|e| DataError::io("cannot list", data, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| DataError::io("cannot list", data, e))?;
        if let Some(i) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<usize>().ok())
            && i >= total
        {
            return Err(DataError::invalid(
                entry.path(),
                format!(
                    "episode folder {i} exists but {METADATA_FILE} lists only {total} episodes"
                ),
            ));
        }
    }
    Ok(())
}

fn read_episode(
    data: &Path,
    id: usize,
    task: TaskKind,
    view: ObsView,
    obs_size: usize,
    sums: Option<&Checksums>,
) -> Result<Episode> {
    let dir = data.join(id.to_string());
    if !dir.is_dir() {
        return Err(DataError::invalid(
            &dir,
            format!("episode folder {id} is missing"),
        ));
    }
    let meta_path = dir.join(METADATA_FILE);
    let bytes = read_checked(
        &meta_path,
        &format!("{id}/{METADATA_FILE}"),
        sums,
        MAX_JSON_BYTES,
    )?;
    let meta: EpisodeFile = parse_json(&meta_path, &bytes)?;
    if meta.id != id {
        return Err(DataError::invalid(
            &meta_path,
            format!("id is {}, expected {id}", meta.id),
        ));
    }
    if meta.equirl.task != task {
        return Err(DataError::invalid(
            &meta_path,
            format!(
                "episode of task {} in a dataset of task {task}",
                meta.equirl.task
            ),
        ));
    }
    if meta.total_steps == 0 || meta.total_steps > 1_000_000 {
        return Err(DataError::invalid(
            &meta_path,
            format!("total_steps is {}, expected 1 to 1000000", meta.total_steps),
        ));
    }
    let arrow_path = episode_data_file(&dir)?;
    let name = arrow_path
        .file_name()
        .map(|n| format!("{id}/{}", n.to_string_lossy()))
        .unwrap_or_default();
    // Observations (T + 1 rows) plus generous room for the other columns
    // and the IPC framing.
    let frame = (obs_len(view, obs_size) * 4) as u64;
    let max_bytes = (meta.total_steps as u64 + 1) * (frame + 1024) + (1 << 20);
    let bytes = read_checked(&arrow_path, &name, sums, max_bytes)?;
    let mut parts =
        decode_episode(&bytes, view, obs_size, meta.total_steps).map_err(|e| match e {
            Decode::Arrow(source) => DataError::Arrow {
                path: arrow_path.clone(),
                source: source.into(),
            },
            Decode::Invalid(problem) => DataError::invalid(&arrow_path, problem),
            Decode::ObsLength(found) => DataError::ViewMismatch {
                path: arrow_path.clone(),
                view,
                obs_size,
                found,
            },
        })?;
    parts.seed = meta.seed;
    parts.truncation = meta.equirl.truncation;
    let episode = Episode::from_parts(parts).map_err(|e| match e {
        DataError::Episode(problem) => DataError::invalid(&arrow_path, problem),
        other => other,
    })?;
    let ret = episode.discounted_return(GAMMA);
    if !agrees(meta.equirl.discounted_return, ret) {
        return Err(DataError::invalid(
            &meta_path,
            format!(
                "equirl.discounted_return is {}, but the rewards give {ret}",
                meta.equirl.discounted_return
            ),
        ));
    }
    Ok(episode)
}

/// The one data file of an episode folder; like pyarrow's dataset reader
/// (as minari calls it) we ignore `metadata.json` and names starting with
/// `_` or `.`, and a second data file would be read as more rows, so it is
/// an error.
fn episode_data_file(dir: &Path) -> Result<PathBuf> {
    let entries = fs::read_dir(dir).map_err(|e| DataError::io("cannot list", dir, e))?;
    let mut found = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| DataError::io("cannot list", dir, e))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if name == METADATA_FILE || name.starts_with('_') || name.starts_with('.') {
            continue;
        }
        found.push(entry.path());
    }
    match found.len() {
        1 => Ok(found.remove(0)),
        0 => Err(DataError::invalid(
            dir.join(EPISODE_FILE),
            "episode data file is missing",
        )),
        n => {
            found.sort();
            Err(DataError::invalid(
                dir,
                format!("{n} data files in one episode folder, expected one: {found:?}"),
            ))
        }
    }
}

/// Why an episode file could not be decoded (the caller adds the path).
#[derive(Debug)]
pub(crate) enum Decode {
    Arrow(ArrowError),
    Invalid(String),
    /// The `observations` column holds float32 lists of this length, not
    /// the `C·H·H` of the metadata's view.
    ObsLength(usize),
}

impl From<ArrowError> for Decode {
    fn from(e: ArrowError) -> Self {
        Self::Arrow(e)
    }
}

/// Decodes and checks the bytes of an episode file with `steps` transitions
/// of `obs_size` px observations of `view` into episode arrays (seed and
/// truncation cause live in the episode's metadata.json, so they are left
/// `None`). Never panics on arbitrary input.
pub(crate) fn decode_episode(
    bytes: &[u8],
    view: ObsView,
    obs_size: usize,
    steps: usize,
) -> Result<EpisodeParts, Decode> {
    let expected = episode_schema(view, obs_size);
    let batch = read_single_batch(bytes, |found| {
        if let Some(n) = other_view_list(found, view, obs_size) {
            return Err(Decode::ObsLength(n));
        }
        check_schema(found, &expected).map_err(Decode::Invalid)
    })?;
    let rows = steps + 1;
    if batch.num_rows() != rows {
        return Err(Decode::Invalid(format!(
            "{} rows, expected {rows} (T + 1 for the T = {steps} steps in metadata.json)",
            batch.num_rows()
        )));
    }
    for (field, column) in batch.schema().fields().iter().zip(batch.columns()) {
        if let Some(n) = nulls_in(column.as_ref()) {
            return Err(Decode::Invalid(format!(
                "column {:?} holds {n} nulls",
                field.name()
            )));
        }
    }
    let hh = obs_size * obs_size;
    let frame_len = obs_len(view, obs_size);
    let colour = frame_len - 2 * hh;
    let holding_channel = view.channels() - 1;
    let obs = list_values(&batch, "observations", frame_len, rows)?;
    let flat_actions = list_values(&batch, "actions", ACTION_DIM, rows)?;
    let rewards = column::<Float64Array>(&batch, "rewards")?;
    let terminations = column::<BooleanArray>(&batch, "terminations")?;
    let truncations = column::<BooleanArray>(&batch, "truncations")?;
    let infos = column::<StructArray>(&batch, "infos")?;
    let info_holding = infos
        .column_by_name("holding")
        .and_then(|c| c.as_any().downcast_ref::<BooleanArray>())
        .ok_or_else(|| Decode::Invalid("infos has no bool field \"holding\"".into()))?;

    let mut depth = Vec::with_capacity(rows * hh);
    let mut rgb = Vec::with_capacity(rows * colour);
    let mut holding = Vec::with_capacity(rows);
    for (t, frame) in obs.chunks_exact(frame_len).enumerate() {
        let (c, rest) = frame.split_at(colour);
        let (d, flag) = rest.split_at(hh);
        let value = flag[0];
        if !(value == 0.0 || value == 1.0) {
            return Err(Decode::Invalid(format!(
                "observation {t} channel {holding_channel} (holding) is {value}, expected 0 or 1"
            )));
        }
        if let Some(i) = flag.iter().position(|&v| v != value) {
            return Err(Decode::Invalid(format!(
                "observation {t} channel {holding_channel} (holding) is not constant: pixel ({}, {}) is {}, pixel (0, 0) {value}",
                i / obs_size,
                i % obs_size,
                flag[i]
            )));
        }
        let flag = value == 1.0;
        if info_holding.value(t) != flag {
            return Err(Decode::Invalid(format!(
                "infos.holding[{t}] is {}, but observation {t} channel {holding_channel} says {flag}",
                info_holding.value(t)
            )));
        }
        rgb.extend_from_slice(c);
        depth.extend_from_slice(d);
        holding.push(flag);
    }
    let actions = flat_actions[..steps * ACTION_DIM]
        .chunks_exact(ACTION_DIM)
        .map(|a| [a[0], a[1], a[2], a[3], a[4]])
        .collect();
    let mut reward_values = Vec::with_capacity(steps);
    for (t, &r) in rewards.values()[..steps].iter().enumerate() {
        let narrow = r as f32;
        if f64::from(narrow) != r {
            return Err(Decode::Invalid(format!(
                "reward {t} is {r}, which has no exact float32 value"
            )));
        }
        reward_values.push(narrow);
    }
    Ok(EpisodeParts {
        obs_size,
        view,
        depth,
        rgb,
        holding,
        actions,
        rewards: reward_values,
        terminations: (0..steps).map(|t| terminations.value(t)).collect(),
        truncations: (0..steps).map(|t| truncations.value(t)).collect(),
        seed: None,
        truncation: None,
    })
}

/// Null count of an array and, for nested arrays, of its children.
fn nulls_in(array: &dyn Array) -> Option<usize> {
    let mut n = array.null_count();
    if let Some(list) = array.as_any().downcast_ref::<FixedSizeListArray>() {
        n += list.values().null_count();
    }
    if let Some(s) = array.as_any().downcast_ref::<StructArray>() {
        n += s.columns().iter().map(|c| c.null_count()).sum::<usize>();
    }
    (n > 0).then_some(n)
}

fn column<'a, T: 'static>(batch: &'a RecordBatch, name: &str) -> Result<&'a T, Decode> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| Decode::Invalid(format!("column {name:?} is missing or of the wrong type")))
}

/// The flat f32 values of a fixed-size-list column of `rows` lists of `size`.
fn list_values<'a>(
    batch: &'a RecordBatch,
    name: &str,
    size: usize,
    rows: usize,
) -> Result<&'a [f32], Decode> {
    let list = column::<FixedSizeListArray>(batch, name)?;
    let values = list
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .ok_or_else(|| Decode::Invalid(format!("column {name:?} does not hold float32 lists")))?;
    if list.value_length() as usize != size || list.offset() != 0 || values.len() != rows * size {
        return Err(Decode::Invalid(format!(
            "column {name:?} holds {} values in lists of {}, expected {rows} lists of {size}",
            values.len(),
            list.value_length()
        )));
    }
    Ok(values.values())
}

const ARROW_MAGIC: &[u8; 6] = b"ARROW1";

/// Decodes the one record batch of an Arrow IPC file after checking the
/// container itself: magic bytes, footer bounds, the schema (with `check`),
/// block count and block bounds. Only then does arrow-rs see the bytes
/// (with its own validation on), so truncated or corrupted files come back
/// as errors.
fn read_single_batch(
    bytes: &[u8],
    check: impl FnOnce(&Schema) -> Result<(), Decode>,
) -> Result<RecordBatch, Decode> {
    let invalid = |s: String| Decode::Invalid(s);
    // Header magic padded to 8 bytes, footer length (4) and magic (6) at the end.
    if bytes.len() < 8 + 10
        || &bytes[..6] != ARROW_MAGIC
        || &bytes[bytes.len() - 6..] != ARROW_MAGIC
    {
        return Err(invalid(format!(
            "not an Arrow IPC file ({} bytes; expected \"ARROW1\" at both ends — truncated or overwritten?)",
            bytes.len()
        )));
    }
    let tail = bytes.len() - 10;
    let footer_len = i32::from_le_bytes([
        bytes[tail],
        bytes[tail + 1],
        bytes[tail + 2],
        bytes[tail + 3],
    ]);
    let footer_len = usize::try_from(footer_len).unwrap_or(usize::MAX);
    if footer_len == 0 || footer_len > tail - 8 {
        return Err(invalid(format!(
            "footer length {footer_len} does not fit in a {}-byte file",
            bytes.len()
        )));
    }
    let footer_start = tail - footer_len;
    let footer = arrow_ipc::root_as_footer(&bytes[footer_start..tail])
        .map_err(|e| ArrowError::ParseError(format!("unreadable IPC footer: {e}")))?;
    let fb_schema = footer
        .schema()
        .ok_or_else(|| invalid("IPC footer has no schema".into()))?;
    let schema = arrow_ipc::convert::try_fb_to_schema(fb_schema)?;
    check(&schema)?;
    if footer.dictionaries().is_some_and(|d| !d.is_empty()) {
        return Err(invalid(
            "file holds dictionary batches; episode files have none".into(),
        ));
    }
    let blocks = footer
        .recordBatches()
        .ok_or_else(|| invalid("IPC footer lists no record batches".into()))?;
    if blocks.len() != 1 {
        return Err(invalid(format!(
            "{} record batches, expected exactly one per episode file",
            blocks.len()
        )));
    }
    let block = blocks.get(0);
    let (offset, meta_len, body_len) = (
        block.offset(),
        i64::from(block.metaDataLength()),
        block.bodyLength(),
    );
    let end = offset
        .checked_add(meta_len)
        .and_then(|x| x.checked_add(body_len));
    let in_bounds = offset >= 8
        && meta_len >= 8
        && body_len >= 0
        && end.is_some_and(|e| e <= footer_start as i64);
    if !in_bounds {
        return Err(invalid(format!(
            "record batch block (offset {offset}, metadata {meta_len} B, body {body_len} B) lies outside the {footer_start} data bytes"
        )));
    }
    let (start, end) = (offset as usize, end.unwrap_or(0) as usize);
    let buffer = Buffer::from(&bytes[start..end]);
    let decoder = FileDecoder::new(Arc::new(schema), footer.version());
    decoder
        .read_record_batch(block, &buffer)?
        .ok_or_else(|| invalid("the record batch block holds no record batch".into()))
}

/// The length of the file's `observations` lists when they are float32
/// lists of another view's `C·H·H` than `view`'s: the file holds
/// observations of another camera than its metadata says. (Lists of any
/// other length are left to [`check_schema`].)
fn other_view_list(found: &Schema, view: ObsView, obs_size: usize) -> Option<usize> {
    let DataType::FixedSizeList(item, n) = found.field_with_name("observations").ok()?.data_type()
    else {
        return None;
    };
    let n = usize::try_from(*n).ok()?;
    let of_other_view = ObsView::ALL
        .into_iter()
        .any(|v| v != view && n == obs_len(v, obs_size));
    (*item.data_type() == DataType::Float32 && of_other_view).then_some(n)
}

/// Same column names (any order) with the same types as `expected`,
/// ignoring nullability of top-level fields and list item names; struct
/// children must match by name.
fn check_schema(found: &Schema, expected: &Schema) -> Result<(), String> {
    let names = |s: &Schema| {
        s.fields()
            .iter()
            .map(|f| f.name().clone())
            .collect::<Vec<_>>()
    };
    let mut found_names = names(found);
    let mut expected_names = names(expected);
    found_names.sort();
    expected_names.sort();
    if found_names != expected_names {
        return Err(format!(
            "columns are {:?}, expected {:?}",
            names(found),
            names(expected)
        ));
    }
    for want in expected.fields() {
        let (_, got) = found
            .column_with_name(want.name())
            .ok_or("unreachable: column checked above")?;
        let same = match (got.data_type(), want.data_type()) {
            (DataType::Struct(a), DataType::Struct(b)) => {
                a.len() == b.len()
                    && a.iter()
                        .zip(b.iter())
                        .all(|(x, y)| x.name() == y.name() && x.data_type() == y.data_type())
            }
            (a, b) => a.equals_datatype(b),
        };
        if !same {
            return Err(format!(
                "column {:?} is {}, expected {}",
                want.name(),
                got.data_type(),
                want.data_type()
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
