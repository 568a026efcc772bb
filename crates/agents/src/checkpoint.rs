//! Checkpoints: everything a run needs to continue exactly where it stopped.
//!
//! A run directory holds `checkpoints/step-NNNNNNNNN/` folders and a
//! `checkpoints/latest` file naming the newest. Each folder has
//!
//! - `<net>.safetensors` for every network and target network (burn-store's
//!   SafeTensors store, readable from Python), and `<net>.optim.bpk` with its
//!   Adam state (burn's optimizer record: moments and step count);
//! - `state.json`: format version, algorithm, update step, the agent's RNG
//!   state, each parameter's id, and the training loop's own state (`extra`:
//!   batch sampler RNG, evaluation history...);
//! - `config.json`: the resolved run configuration;
//! - `checksums.json`: the length and XXH3-64 of each of the files above,
//!   written last, verified before a checkpoint is loaded for a resume.
//!
//! burn keys optimizer state by parameter id and SafeTensors cannot carry the
//! ids, so `state.json` records them by parameter path and loading gives the
//! rebuilt networks their old ids back — without that, Adam's moments would
//! silently be dropped on resume.
//!
//! A checkpoint is written into `step-N.tmp/`, renamed to `step-N/` only when
//! complete, and only then is `latest` replaced (itself atomically): a crash
//! at any point leaves the previous checkpoint as the latest, whole. A
//! checkpoint damaged later (a flipped byte, a truncated copy) fails its
//! checksums, and a resume falls back to the newest intact one
//! ([`Checkpoints::newest_intact`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::{Module, Param, ParamId};
use burn::optim::ModuleOptimizer;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::algos::Agent;
use crate::config::{AlgoKind, RunConfig};
use crate::error::{AgentError, error_chain};
use crate::io::write_atomic;
use crate::paths::{MapAtPath, ReadAtPath, map_by_path, read_by_path};
use crate::rng::{AgentRng, RngState};
use equirl_data::checksum::{Checksums, FileDigest, verify_files};

/// Version of the checkpoint layout written by this build.
pub const FORMAT_VERSION: u32 = 1;

const STATE_FILE: &str = "state.json";
const CONFIG_FILE: &str = "config.json";
const LATEST_FILE: &str = "latest";
const CHECKSUMS_FILE: &str = "checksums.json";

/// Parameter ids per network, by parameter path.
type IdTable = BTreeMap<String, BTreeMap<String, u64>>;

/// `state.json` of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CheckpointState {
    format: u32,
    algo: AlgoKind,
    step: u64,
    rng: RngState,
    param_ids: IdTable,
    extra: serde_json::Value,
}

/// Writes an agent's parts into a checkpoint folder (used by the algorithms).
pub struct PartWriter {
    dir: PathBuf,
    ids: IdTable,
}

impl PartWriter {
    /// Saves a network's weights as `<name>.safetensors` and records its ids.
    pub(crate) fn module<M: Module>(&mut self, name: &str, module: &M) -> Result<(), AgentError> {
        let path = self.dir.join(format!("{name}.safetensors"));
        let mut store = SafetensorsStore::from_file(&path).overwrite(true);
        module
            .save_into(&mut store)
            .map_err(|e| AgentError::store("save weights to", &path, e))?;
        let mut reader = IdReader::default();
        read_by_path(module, &mut reader);
        self.ids.insert(name.to_string(), reader.ids);
        Ok(())
    }

    /// Saves an optimizer's state as `<name>.optim.bpk`.
    pub(crate) fn optimizer(
        &mut self,
        name: &str,
        optim: &ModuleOptimizer,
    ) -> Result<(), AgentError> {
        let path = self.dir.join(format!("{name}.optim.bpk"));
        optim
            .save(&path)
            .map_err(|e| AgentError::store("save optimizer state to", &path, e))
    }
}

/// Reads an agent's parts from a checkpoint folder (used by the algorithms).
pub struct PartReader {
    dir: PathBuf,
    ids: IdTable,
}

impl PartReader {
    /// Loads `<name>.safetensors` into `module` (same architecture) and
    /// restores its parameter ids.
    pub(crate) fn module<M: Module>(&self, name: &str, module: M) -> Result<M, AgentError> {
        let path = self.dir.join(format!("{name}.safetensors"));
        let mut module = module;
        let mut store = SafetensorsStore::from_file(&path);
        let result = module
            .load_from(&mut store)
            .map_err(|e| AgentError::store("load weights from", &path, e))?;
        if !result.unused.is_empty() {
            return Err(AgentError::Corrupt {
                path,
                message: format!(
                    "tensors the network does not have (a different architecture?): {:?}",
                    result.unused
                ),
            });
        }
        let ids = self.ids.get(name).ok_or_else(|| AgentError::Corrupt {
            path: self.dir.join(STATE_FILE),
            message: format!("no parameter ids for `{name}`"),
        })?;
        let mut assign = IdAssigner {
            ids,
            missing: Vec::new(),
        };
        let module = map_by_path(module, &mut assign);
        if !assign.missing.is_empty() {
            return Err(AgentError::Corrupt {
                path: self.dir.join(STATE_FILE),
                message: format!("no ids for parameters {:?} of `{name}`", assign.missing),
            });
        }
        Ok(module)
    }

    /// Loads `<name>.optim.bpk` into a fresh optimizer.
    pub(crate) fn optimizer(
        &self,
        name: &str,
        optim: ModuleOptimizer,
    ) -> Result<ModuleOptimizer, AgentError> {
        let path = self.dir.join(format!("{name}.optim.bpk"));
        optim
            .load(&path)
            .map_err(|e| AgentError::store("load optimizer state from", &path, e))
    }
}

#[derive(Default)]
struct IdReader {
    ids: BTreeMap<String, u64>,
}

impl ReadAtPath for IdReader {
    fn read<const D: usize>(&mut self, path: &str, param: &Param<Tensor<D>>) {
        self.ids.insert(path.to_string(), param.id.val());
    }
}

struct IdAssigner<'a> {
    ids: &'a BTreeMap<String, u64>,
    missing: Vec<String>,
}

impl MapAtPath for IdAssigner<'_> {
    fn map<const D: usize>(&mut self, path: &str, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        match self.ids.get(path) {
            Some(&id) => {
                let (_, value, mapper) = param.consume();
                Param::from_mapped_value(ParamId::from(id), value, mapper)
            }
            None => {
                self.missing.push(path.to_string());
                param
            }
        }
    }
}

/// A checkpoint read back.
pub struct LoadedCheckpoint {
    /// The folder it was read from.
    pub dir: PathBuf,
    /// The run's resolved configuration.
    pub config: RunConfig,
    /// The agent, exactly as it was saved (networks, optimizers, step, RNG).
    pub agent: Agent,
    /// The training loop's own state, as passed to [`Checkpoints::save`].
    pub extra: serde_json::Value,
}

/// Writes an agent into `dir` (which must not exist yet).
fn write_dir(
    dir: &Path,
    agent: &Agent,
    config: &RunConfig,
    extra: &serde_json::Value,
) -> Result<(), AgentError> {
    std::fs::create_dir_all(dir).map_err(|e| AgentError::io("create", dir, e))?;
    let mut writer = PartWriter {
        dir: dir.to_path_buf(),
        ids: IdTable::new(),
    };
    agent.save_parts(&mut writer)?;
    let state = CheckpointState {
        format: FORMAT_VERSION,
        algo: agent.algo(),
        step: agent.step(),
        rng: agent.rng().state(),
        param_ids: writer.ids,
        extra: extra.clone(),
    };
    let path = dir.join(STATE_FILE);
    let json = serde_json::to_vec_pretty(&state).map_err(|e| AgentError::Json {
        action: "serialise",
        path: path.clone(),
        source: e,
    })?;
    write_atomic(&path, &json)?;
    let json = config.to_json()?;
    write_atomic(&dir.join(CONFIG_FILE), json.as_bytes())?;
    write_checksums(dir)
}

/// Records the digest of every file of the checkpoint folder `dir`.
fn write_checksums(dir: &Path) -> Result<(), AgentError> {
    let mut sums = Checksums::new();
    for entry in std::fs::read_dir(dir).map_err(|e| AgentError::io("list", dir, e))? {
        let entry = entry.map_err(|e| AgentError::io("list", dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name == CHECKSUMS_FILE || name.ends_with(".tmp") {
            continue;
        }
        let digest = FileDigest::of_file(&entry.path()).map_err(|e| AgentError::Corrupt {
            path: entry.path(),
            message: format!("cannot read back for its checksum: {e}"),
        })?;
        sums.insert(name, digest);
    }
    let path = dir.join(CHECKSUMS_FILE);
    let json = serde_json::to_vec_pretty(&sums).map_err(|e| AgentError::Json {
        action: "serialise",
        path: path.clone(),
        source: e,
    })?;
    write_atomic(&path, &json)
}

/// Checks the files of the checkpoint folder `dir` against its
/// `checksums.json` (checkpoints written before checksums were recorded
/// have none and pass).
///
/// # Errors
/// [`AgentError::Corrupt`] naming the first file that changed or is missing.
pub fn verify_checkpoint(dir: &Path) -> Result<(), AgentError> {
    let path = dir.join(CHECKSUMS_FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(AgentError::io("read", &path, e)),
    };
    let sums: Checksums = serde_json::from_str(&text).map_err(|e| AgentError::Json {
        action: "parse",
        path: path.clone(),
        source: e,
    })?;
    for (name, status) in verify_files(dir, &sums) {
        if !status.is_intact() {
            return Err(AgentError::Corrupt {
                path: dir.join(name),
                message: status.to_string(),
            });
        }
    }
    Ok(())
}

/// Reads a checkpoint folder (`…/checkpoints/step-N`) onto `device`.
pub fn load_checkpoint(dir: &Path, device: &Device) -> Result<LoadedCheckpoint, AgentError> {
    let read = |name: &str| {
        let path = dir.join(name);
        std::fs::read_to_string(&path)
            .map_err(|e| AgentError::io("read", &path, e))
            .map(|text| (path, text))
    };
    let (path, text) = read(STATE_FILE)?;
    let state: CheckpointState = serde_json::from_str(&text).map_err(|e| AgentError::Json {
        action: "parse",
        path: path.clone(),
        source: e,
    })?;
    if state.format != FORMAT_VERSION {
        return Err(AgentError::Corrupt {
            path,
            message: format!(
                "checkpoint format {} (this build reads format {FORMAT_VERSION})",
                state.format
            ),
        });
    }
    let (config_path, text) = read(CONFIG_FILE)?;
    let config = RunConfig::from_json(&text).map_err(|e| AgentError::Corrupt {
        path: config_path.clone(),
        message: e.to_string(),
    })?;
    if config.algo != state.algo {
        return Err(AgentError::Corrupt {
            path: config_path,
            message: format!(
                "config says algo {:?} but the checkpoint holds a {:?} agent",
                config.algo, state.algo
            ),
        });
    }
    let rng = AgentRng::from_state(&state.rng).ok_or_else(|| AgentError::Corrupt {
        path: path.clone(),
        message: "malformed RNG state".into(),
    })?;
    let reader = PartReader {
        dir: dir.to_path_buf(),
        ids: state.param_ids,
    };
    let mut agent = Agent::new(&config, device)?.load_parts(&reader)?;
    agent.set_progress(state.step, rng);
    Ok(LoadedCheckpoint {
        dir: dir.to_path_buf(),
        config,
        agent,
        extra: state.extra,
    })
}

/// The checkpoint folder `path` designates: itself (a folder with
/// `state.json`), or the one named by its `latest` or `checkpoints/latest`
/// (a run directory, its `best` folder or a `checkpoints` folder).
///
/// # Errors
/// [`AgentError::Corrupt`] when `path` is none of these.
pub fn find_checkpoint(path: &Path) -> Result<PathBuf, AgentError> {
    if path.join(STATE_FILE).is_file() {
        return Ok(path.to_path_buf());
    }
    for base in [path.to_path_buf(), path.join("checkpoints")] {
        let latest = base.join(LATEST_FILE);
        if latest.is_file() {
            let name =
                std::fs::read_to_string(&latest).map_err(|e| AgentError::io("read", &latest, e))?;
            return Ok(base.join(name.trim()));
        }
    }
    Err(AgentError::Corrupt {
        path: path.to_path_buf(),
        message: "not a checkpoint: expected a folder with state.json, or a run, best or \
                  checkpoints folder with a `latest` file"
            .into(),
    })
}

/// The checkpoints of one run directory.
#[derive(Debug, Clone)]
pub struct Checkpoints {
    dir: PathBuf,
    keep_last: usize,
}

impl Checkpoints {
    /// The checkpoints under `run_dir/checkpoints`, keeping the newest
    /// `keep_last` (at least 1) when saving.
    pub fn new(run_dir: &Path, keep_last: usize) -> Self {
        Self {
            dir: run_dir.join("checkpoints"),
            keep_last: keep_last.max(1),
        }
    }

    /// The folder holding the checkpoints.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Saves `agent` as the latest checkpoint and returns its folder.
    pub fn save(
        &self,
        agent: &Agent,
        config: &RunConfig,
        extra: &serde_json::Value,
    ) -> Result<PathBuf, AgentError> {
        std::fs::create_dir_all(&self.dir).map_err(|e| AgentError::io("create", &self.dir, e))?;
        let name = format!("step-{:09}", agent.step());
        let final_dir = self.dir.join(&name);
        let tmp_dir = self.dir.join(format!("{name}.tmp"));
        remove_dir_if_exists(&tmp_dir)?;
        write_dir(&tmp_dir, agent, config, extra)?;
        // A folder of the same step exists when a run resumed from an older
        // checkpoint reaches this step again: swap it out only after the new
        // one is complete.
        let old_dir = self.dir.join(format!("{name}.old"));
        let replaced = final_dir.exists();
        if replaced {
            remove_dir_if_exists(&old_dir)?;
            std::fs::rename(&final_dir, &old_dir)
                .map_err(|e| AgentError::io("move aside", &final_dir, e))?;
        }
        std::fs::rename(&tmp_dir, &final_dir)
            .map_err(|e| AgentError::io("rename into place", &final_dir, e))?;
        write_atomic(&self.dir.join(LATEST_FILE), name.as_bytes())?;
        if replaced {
            remove_dir_if_exists(&old_dir)?;
        }
        self.prune(&name)?;
        Ok(final_dir)
    }

    /// The folder `latest` names, if a checkpoint was ever completed.
    pub fn latest(&self) -> Result<Option<PathBuf>, AgentError> {
        let path = self.dir.join(LATEST_FILE);
        match std::fs::read_to_string(&path) {
            Ok(name) => {
                let dir = self.dir.join(name.trim());
                if dir.join(STATE_FILE).is_file() {
                    Ok(Some(dir))
                } else {
                    Err(AgentError::Corrupt {
                        path,
                        message: format!("names {} which holds no checkpoint", dir.display()),
                    })
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(AgentError::io("read", &path, e)),
        }
    }

    /// The newest checkpoint that is whole: the one `latest` names unless it
    /// fails its checksums (with `verify`) or its `state.json` does not
    /// parse, else the newest older one that passes. Returns it with one
    /// sentence per checkpoint skipped (which, and why); `None` if no
    /// checkpoint was ever completed.
    ///
    /// # Errors
    /// [`AgentError::Corrupt`] when checkpoints exist but none is whole,
    /// listing why each was refused.
    pub fn newest_intact(
        &self,
        verify: bool,
    ) -> Result<Option<(PathBuf, Vec<String>)>, AgentError> {
        let mut candidates = Vec::new();
        let mut skipped = Vec::new();
        match self.latest() {
            Ok(Some(dir)) => candidates.push(dir),
            Ok(None) => {}
            Err(e) => skipped.push(format!("skipped the latest checkpoint: {e}")),
        }
        let mut older: Vec<(u64, PathBuf)> = match std::fs::read_dir(&self.dir) {
            Ok(entries) => entries
                .filter_map(|entry| {
                    let entry = entry.ok()?;
                    let name = entry.file_name().into_string().ok()?;
                    let step = name.strip_prefix("step-")?.parse::<u64>().ok()?;
                    Some((step, entry.path()))
                })
                .collect(),
            Err(_) => Vec::new(),
        };
        older.sort_by_key(|(step, _)| std::cmp::Reverse(*step));
        for (_, dir) in older {
            if !candidates.contains(&dir) {
                candidates.push(dir);
            }
        }
        if candidates.is_empty() && skipped.is_empty() {
            return Ok(None);
        }
        for dir in candidates {
            let check = || -> Result<(), AgentError> {
                if verify {
                    verify_checkpoint(&dir)?;
                }
                let path = dir.join(STATE_FILE);
                let text =
                    std::fs::read_to_string(&path).map_err(|e| AgentError::io("read", &path, e))?;
                serde_json::from_str::<CheckpointState>(&text).map_err(|e| AgentError::Json {
                    action: "parse",
                    path: path.clone(),
                    source: e,
                })?;
                Ok(())
            };
            match check() {
                Ok(()) => return Ok(Some((dir, skipped))),
                Err(e) => skipped.push(format!(
                    "skipped the checkpoint {}: {}",
                    dir.display(),
                    error_chain(&e)
                )),
            }
        }
        Err(AgentError::Corrupt {
            path: self.dir.clone(),
            message: format!(
                "no intact checkpoint to resume from: {}",
                skipped.join("; ")
            ),
        })
    }

    /// Loads the latest checkpoint, if any.
    pub fn load_latest(&self, device: &Device) -> Result<Option<LoadedCheckpoint>, AgentError> {
        self.latest()?
            .map(|dir| load_checkpoint(&dir, device))
            .transpose()
    }

    /// Removes all but the newest `keep_last` complete checkpoints (never `keep`).
    fn prune(&self, keep: &str) -> Result<(), AgentError> {
        let entries =
            std::fs::read_dir(&self.dir).map_err(|e| AgentError::io("list", &self.dir, e))?;
        let mut steps: Vec<(u64, PathBuf)> = entries
            .filter_map(|entry| {
                let entry = entry.ok()?;
                let name = entry.file_name().into_string().ok()?;
                let step = name.strip_prefix("step-")?.parse::<u64>().ok()?;
                (name != keep).then(|| (step, entry.path()))
            })
            .collect();
        steps.sort();
        let excess = (steps.len() + 1).saturating_sub(self.keep_last);
        for (_, dir) in steps.into_iter().take(excess) {
            remove_dir_if_exists(&dir)?;
        }
        Ok(())
    }
}

fn remove_dir_if_exists(dir: &Path) -> Result<(), AgentError> {
    match std::fs::remove_dir_all(dir) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(AgentError::io("remove", dir, e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch::TensorBatch;
    use crate::config::AlgoKind;
    use crate::testutil::{fixed_batch, tiny_config, weight_tensors};

    fn temp_run_dir(tag: &str) -> PathBuf {
        crate::testutil::empty_temp_dir(&format!("ckpt-{tag}"))
    }

    fn batches(cfg: &RunConfig, n: usize, device: &Device) -> Vec<TensorBatch> {
        (0..n)
            .map(|i| {
                fixed_batch(
                    100 + i as u64,
                    cfg.train.batch_size,
                    cfg.env.obs_size,
                    device,
                )
                .0
            })
            .collect()
    }

    /// N updates straight vs N/2, save, load, N/2: identical weights (bitwise),
    /// optimizer moments, RNG and losses.
    #[test]
    fn a_resumed_run_ends_with_the_same_weights() {
        let cases: [(AlgoKind, &[&str]); 4] = [
            (AlgoKind::Cql, &["cql.lagrange=true"]),
            (AlgoKind::Cql, &[]),
            (AlgoKind::Iql, &["iql.soft_update_value=true"]),
            (AlgoKind::Bc, &["bc.loss=\"nll\""]),
        ];
        for (algo, extra) in cases {
            let cfg = tiny_config(algo, extra);
            let device = Device::flex();
            let data = batches(&cfg, 6, &device);
            let run_dir = temp_run_dir(algo.name());

            let mut straight = Agent::new(&cfg, &device).unwrap();
            let mut straight_metrics = Vec::new();
            for b in &data {
                straight_metrics = straight.update(b).unwrap();
            }

            let mut first = Agent::new(&cfg, &device).unwrap();
            for b in &data[..3] {
                first.update(b).unwrap();
            }
            let checkpoints = Checkpoints::new(&run_dir, 2);
            let extra_state = serde_json::json!({ "sampler": { "draws": 3 } });
            checkpoints.save(&first, &cfg, &extra_state).unwrap();
            drop(first);

            let loaded = checkpoints
                .load_latest(&device)
                .unwrap()
                .expect("a checkpoint");
            assert_eq!(loaded.config, cfg);
            assert_eq!(loaded.extra, extra_state);
            assert_eq!(loaded.agent.step(), 3);
            let mut resumed = loaded.agent;
            let mut resumed_metrics = Vec::new();
            for b in &data[3..] {
                resumed_metrics = resumed.update(b).unwrap();
            }
            assert_eq!(resumed_metrics, straight_metrics, "{algo:?} {extra:?}");
            assert_eq!(resumed.rng().state(), straight.rng().state());

            let a = run_dir.join("a");
            let b = run_dir.join("b");
            write_dir(&a, &straight, &cfg, &serde_json::Value::Null).unwrap();
            write_dir(&b, &resumed, &cfg, &serde_json::Value::Null).unwrap();
            let (wa, wb) = (weight_tensors(&a), weight_tensors(&b));
            let n_params: usize = wa.values().map(|(_, _, d)| d.len() / 4).sum();
            assert!(n_params > 1000, "{n_params} parameters in {:?}", wa.keys());
            assert_eq!(wa.keys().collect::<Vec<_>>(), wb.keys().collect::<Vec<_>>());
            for (name, tensor) in &wa {
                assert!(tensor == &wb[name], "{algo:?} {extra:?}: {name} differs");
            }
            std::fs::remove_dir_all(&run_dir).unwrap();
        }
    }

    #[test]
    fn latest_is_always_a_complete_checkpoint() {
        let cfg = tiny_config(AlgoKind::Bc, &[]);
        let device = Device::flex();
        let run_dir = temp_run_dir("atomic");
        let checkpoints = Checkpoints::new(&run_dir, 2);
        assert!(checkpoints.latest().unwrap().is_none());
        let mut agent = Agent::new(&cfg, &device).unwrap();
        let data = batches(&cfg, 4, &device);
        agent.update(&data[0]).unwrap();
        let first = checkpoints
            .save(&agent, &cfg, &serde_json::Value::Null)
            .unwrap();
        assert_eq!(first.file_name().unwrap(), "step-000000001");

        // A crash while writing the next one leaves a partial .tmp folder:
        // latest still names the complete one, which loads.
        let partial = checkpoints.dir().join("step-000000002.tmp");
        std::fs::create_dir_all(&partial).unwrap();
        std::fs::write(partial.join("actor.safetensors"), b"half a file").unwrap();
        assert_eq!(checkpoints.latest().unwrap(), Some(first.clone()));
        assert_eq!(
            checkpoints
                .load_latest(&device)
                .unwrap()
                .unwrap()
                .agent
                .step(),
            1
        );

        // Saving again replaces the partial folder; older ones are pruned.
        for b in &data[1..] {
            agent.update(b).unwrap();
            checkpoints
                .save(&agent, &cfg, &serde_json::Value::Null)
                .unwrap();
        }
        let mut names: Vec<String> = std::fs::read_dir(checkpoints.dir())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, ["latest", "step-000000003", "step-000000004"]);
        // Saving the same step twice (a resumed run passing it again) swaps it whole.
        checkpoints
            .save(&agent, &cfg, &serde_json::json!(7))
            .unwrap();
        assert_eq!(
            checkpoints.load_latest(&device).unwrap().unwrap().extra,
            serde_json::json!(7)
        );

        // A broken pointer or a damaged state file is an error naming the file.
        std::fs::write(checkpoints.dir().join("latest"), "step-000000009").unwrap();
        let e = checkpoints.latest().unwrap_err().to_string();
        assert!(e.contains("latest") && e.contains("step-000000009"), "{e}");
        let dir = checkpoints.dir().join("step-000000004");
        std::fs::write(dir.join("state.json"), "{").unwrap();
        let e = load_checkpoint(&dir, &device).err().unwrap().to_string();
        assert!(e.contains("state.json"), "{e}");
        std::fs::remove_dir_all(&run_dir).unwrap();
    }

    /// Every checkpoint records its files' checksums; a flipped weight byte
    /// fails them, and the newest intact checkpoint is the previous one,
    /// with a sentence naming the damaged file. Without verification the
    /// damaged one is taken (its state parses); with none intact, an error
    /// lists why each was refused.
    #[test]
    fn a_damaged_checkpoint_is_skipped_for_the_newest_intact_one() {
        let cfg = tiny_config(AlgoKind::Bc, &[]);
        let device = Device::flex();
        let run_dir = temp_run_dir("intact");
        let checkpoints = Checkpoints::new(&run_dir, 2);
        assert!(checkpoints.newest_intact(true).unwrap().is_none());
        let mut agent = Agent::new(&cfg, &device).unwrap();
        let mut saved = Vec::new();
        for b in &batches(&cfg, 2, &device) {
            agent.update(b).unwrap();
            saved.push(
                checkpoints
                    .save(&agent, &cfg, &serde_json::Value::Null)
                    .unwrap(),
            );
        }
        let sums: Checksums =
            serde_json::from_slice(&std::fs::read(saved[1].join(CHECKSUMS_FILE)).unwrap()).unwrap();
        assert!(sums.contains_key("state.json") && sums.contains_key("config.json"));
        assert!(sums.keys().any(|k| k.ends_with(".safetensors")));
        verify_checkpoint(&saved[1]).unwrap();
        assert_eq!(
            checkpoints.newest_intact(true).unwrap().unwrap(),
            (saved[1].clone(), vec![])
        );

        let weights = sums
            .keys()
            .find(|k| k.ends_with(".safetensors"))
            .unwrap()
            .clone();
        let file = saved[1].join(&weights);
        let mut bytes = std::fs::read(&file).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 0x01;
        std::fs::write(&file, &bytes).unwrap();
        let e = verify_checkpoint(&saved[1]).unwrap_err().to_string();
        assert!(
            e.contains(&weights) && e.contains("checksum mismatch"),
            "{e}"
        );
        let (dir, skipped) = checkpoints.newest_intact(true).unwrap().unwrap();
        assert_eq!(dir, saved[0]);
        assert_eq!(skipped.len(), 1);
        assert!(
            skipped[0].contains("step-000000002") && skipped[0].contains(&weights),
            "{skipped:?}"
        );
        assert_eq!(load_checkpoint(&dir, &device).unwrap().agent.step(), 1);
        let (dir, _) = checkpoints.newest_intact(false).unwrap().unwrap();
        assert_eq!(dir, saved[1]);

        // Nothing intact: an error naming both.
        std::fs::write(saved[0].join("state.json"), "{").unwrap();
        let e = checkpoints.newest_intact(true).unwrap_err().to_string();
        assert!(
            e.contains("step-000000001") && e.contains("step-000000002"),
            "{e}"
        );
        std::fs::remove_dir_all(&run_dir).unwrap();
    }
}
