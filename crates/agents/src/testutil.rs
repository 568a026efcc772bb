//! Shared helpers of the algorithm tests: tiny configs, fixed batches and
//! an independent f64 implementation of the tanh-Gaussian log-density.
//! Compiled for this crate's tests and, behind the `testutil` feature, for
//! the tests of the crates above it; not part of the API.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use equirl_data::Dataset;
use equirl_data::collect::{CollectConfig, Limit, collect_expert};
use equirl_sim::{EnvConfig, TaskKind};

use crate::batch::{BatchSlices, TensorBatch};
use crate::config::{AlgoKind, RunConfig, load_config};
use crate::rng::AgentRng;

/// Overrides selecting `algo` with CNN networks, then `extra`.
pub fn cnn_overrides(algo: AlgoKind, extra: &[&str]) -> Vec<String> {
    let mut overrides: Vec<String> = vec![
        format!("algo={}", algo.name()),
        "nets.actor=cnn".into(),
        "nets.critic=cnn".into(),
        "nets.value=cnn".into(),
    ];
    overrides.extend(extra.iter().map(|s| s.to_string()));
    overrides
}

/// `episodes` scripted-expert episodes of block in bowl at 32 px (the tiny
/// preset's size), episode i reset with seed `seed + i`.
pub fn bowl_expert_dataset(episodes: usize, seed: u64, description: &str) -> Dataset {
    bowl_expert_dataset_of(equirl_sim::ObsView::TopDown, episodes, seed, description)
}

/// [`bowl_expert_dataset`] through the camera `view`.
pub fn bowl_expert_dataset_of(
    view: equirl_sim::ObsView,
    episodes: usize,
    seed: u64,
    description: &str,
) -> Dataset {
    let config = CollectConfig {
        env: EnvConfig {
            obs_size: 32,
            view,
            ..EnvConfig::for_task(TaskKind::BlockInBowl)
        },
        limit: Limit::Episodes(episodes),
        protocol: equirl_data::collect::Protocol::WholeEpisodes,
        seed,
        threads: 1,
        dataset_id: None,
        description: description.into(),
    };
    collect_expert(&config, |_, _| {}).unwrap()
}

/// `equirl-<tag>-<pid>` under the temporary directory, absent: anything an
/// earlier run of the test left there is removed.
pub fn absent_temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("equirl-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// [`absent_temp_dir`], created empty.
pub fn empty_temp_dir(tag: &str) -> PathBuf {
    let dir = absent_temp_dir(tag);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The `tiny` preset for `algo` with CNN networks and extra overrides.
pub fn tiny_config(algo: AlgoKind, extra: &[&str]) -> RunConfig {
    load_config("tiny", &cnn_overrides(algo, extra)).unwrap()
}

/// The raw arrays of a batch.
pub struct RawBatch {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub terminated: Vec<f32>,
}

/// A reproducible batch of `b` transitions of side `h`: depth in [0, 0.32],
/// a holding flag, actions in [−1, 1] with one component at the boundary,
/// one success (reward 1, terminated).
pub fn fixed_batch(seed: u64, b: usize, h: usize, device: &Device) -> (TensorBatch, RawBatch) {
    let mut rng = AgentRng::seed_from_u64(seed);
    let image = |rng: &mut AgentRng| {
        let mut v = Vec::with_capacity(b * 2 * h * h);
        for i in 0..b {
            v.extend(rng.uniform_vec(h * h, 0.0, 0.32));
            v.extend(std::iter::repeat_n((i % 2) as f32, h * h));
        }
        v
    };
    let obs = image(&mut rng);
    let next_obs = image(&mut rng);
    let mut actions = rng.uniform_vec(b * 5, -1.0, 1.0);
    actions[0] = 1.0;
    let mut rewards = vec![0.0; b];
    let mut terminated = vec![0.0; b];
    rewards[1] = 1.0;
    terminated[1] = 1.0;
    let raw = RawBatch {
        obs,
        actions,
        rewards,
        next_obs,
        terminated,
    };
    (raw.tensors(b, h, device), raw)
}

impl RawBatch {
    /// The tensor batch of these arrays (`b` transitions of side `h`), e.g.
    /// after a test has poisoned one value.
    pub fn tensors(&self, b: usize, h: usize, device: &Device) -> TensorBatch {
        TensorBatch::from_slices(
            BatchSlices {
                obs: &self.obs,
                actions: &self.actions,
                rewards: &self.rewards,
                next_obs: &self.next_obs,
                terminated: &self.terminated,
            },
            b,
            h,
            device,
        )
        .unwrap()
    }
}

/// A `[rows, 5]` tensor from row-major values.
pub fn tensor2(values: &[f64], rows: usize, device: &Device) -> Tensor<2> {
    let v: Vec<f32> = values.iter().map(|&x| x as f32).collect();
    Tensor::from_data(TensorData::new(v, [rows, values.len() / rows]), device)
}

/// A tensor's values as f64.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .try_to_vec::<f32>()
        .unwrap()
        .into_iter()
        .map(f64::from)
        .collect()
}

/// log N(u; μ, σ) − Σ log(1 − tanh² u + 1e-6) for one state (the capped
/// log-det of sampled actions), log σ clamped to [−20, 2].
pub fn tanh_gaussian_log_prob(mean: &[f64], log_std: &[f64], u: &[f64]) -> f64 {
    (0..mean.len())
        .map(|i| {
            let ls = log_std[i].clamp(-20.0, 2.0);
            let z = (u[i] - mean[i]) / ls.exp();
            -0.5 * z * z
                - ls
                - 0.5 * (2.0 * std::f64::consts::PI).ln()
                - (1.0 - u[i].tanh().powi(2) + 1e-6).ln()
        })
        .sum()
}

/// Σ log N(a_i; tanh μ_i, σ_i) for one state, log σ clamped to [−20, 2]: the
/// likelihood IQL and BC's `nll` give a dataset action.
pub fn squashed_mean_log_likelihood(mean: &[f64], log_std: &[f64], action: &[f64]) -> f64 {
    (0..mean.len())
        .map(|i| {
            let ls = log_std[i].clamp(-20.0, 2.0);
            let z = (action[i] - mean[i].tanh()) / ls.exp();
            -0.5 * z * z - ls - 0.5 * (2.0 * std::f64::consts::PI).ln()
        })
        .sum()
}

/// Asserts |got − expected| ≤ tol · max(1, |expected|).
pub fn assert_close(got: f64, expected: f64, tol: f64, what: &str) {
    assert!(
        (got - expected).abs() <= tol * expected.abs().max(1.0),
        "{what}: got {got}, expected {expected}"
    );
}

/// The value of metric `name`.
pub fn metric(m: &[(&'static str, f64)], name: &str) -> f64 {
    m.iter()
        .find(|(n, _)| *n == name)
        .unwrap_or_else(|| panic!("no metric {name} in {m:?}"))
        .1
}

/// Every tensor of every `.safetensors` file of a checkpoint folder, as
/// (file/tensor name → dtype, shape, raw bytes). Parsed by hand from the
/// format (u64 header length, JSON header, data): the header's key order
/// is not stable, the tensors are.
pub fn weight_tensors(dir: &Path) -> BTreeMap<String, (String, Vec<u64>, Vec<u8>)> {
    let mut out = BTreeMap::new();
    for path in std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()) {
        if path.extension().is_none_or(|e| e != "safetensors") {
            continue;
        }
        let bytes = std::fs::read(&path).unwrap();
        let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
        let data = &bytes[8 + n..];
        let file = path.file_name().unwrap().to_string_lossy().into_owned();
        for (name, info) in header.as_object().unwrap() {
            if name == "__metadata__" {
                continue;
            }
            let offsets: Vec<usize> = serde_json::from_value(info["data_offsets"].clone()).unwrap();
            out.insert(
                format!("{file}/{name}"),
                (
                    info["dtype"].as_str().unwrap().to_string(),
                    serde_json::from_value(info["shape"].clone()).unwrap(),
                    data[offsets[0]..offsets[1]].to_vec(),
                ),
            );
        }
    }
    out
}

/// A text file's contents; panics naming the file.
pub fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A run's metrics.csv without the wall-clock columns (the only ones a
/// resumed run may differ in).
pub fn csv_without_time(dir: &Path) -> Vec<Vec<String>> {
    let text = read(&dir.join("metrics.csv"));
    let mut rows = text
        .lines()
        .map(|l| l.split(',').map(String::from).collect::<Vec<_>>());
    let header = rows.next().unwrap();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| !header[i].starts_with("time/"))
        .collect();
    std::iter::once(header)
        .chain(rows)
        .map(|r| keep.iter().map(|&i| r[i].clone()).collect())
        .collect()
}

/// A run's metrics.jsonl without the wall-clock values.
pub fn jsonl_without_time(dir: &Path) -> Vec<serde_json::Value> {
    read(&dir.join("metrics.jsonl"))
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut()
                .unwrap()
                .retain(|k, _| !k.starts_with("time/"));
            v
        })
        .collect()
}

/// Fixtures of the online (SACfD) loop's tests, shared with the sub-optimal
/// protocol's tests in `equirl-experiments`.
pub mod online {
    use std::path::{Path, PathBuf};

    use burn::tensor::Device;

    use super::cnn_overrides;
    use crate::config::AlgoKind;
    use crate::train::StartMode;
    use crate::train::online::{OnlinePlan, OnlineProgress, OnlineSpec};

    /// A fresh temporary run directory for the test `tag`.
    pub fn run_dir(tag: &str) -> PathBuf {
        super::absent_temp_dir(&format!("online-{tag}"))
    }

    /// The tiny preset's SACfD with CNN networks and `extra` overrides.
    pub fn spec(
        dir: &Path,
        extra: &[&str],
        start: StartMode,
        threshold: Option<f64>,
    ) -> OnlineSpec {
        OnlineSpec {
            source: "tiny".into(),
            overrides: cnn_overrides(AlgoKind::Sacfd, extra),
            run_dir: dir.to_path_buf(),
            start,
            threads: 1,
            threshold,
        }
    }

    /// The plan of `spec` on the default device.
    pub fn plan(spec: OnlineSpec) -> OnlinePlan {
        OnlinePlan::new(spec, Device::flex()).unwrap()
    }

    /// A progress callback that prints nothing.
    pub fn quiet(_: &OnlineProgress) {}
}
