//! Python bindings of equirl (`equirl._equirl`): the simulator's tasks, one
//! at a time or stepped in parallel on Rust threads, the expert planner,
//! trained policies and expert collection. The `equirl` Python package wraps
//! these in Gymnasium's `Env` and `VectorEnv` (`python/equirl/__init__.py`).
//!
//! Compiled only with the `python` feature, which maturin turns on, so the
//! workspace builds and tests without a Python installation. Observations
//! cross as NumPy arrays built from the Rust vectors they were rendered into
//! (moved, not copied element by element); the GIL is released while the
//! physics steps. Errors become Python exceptions carrying the Rust message:
//! `ValueError` for bad input, `RuntimeError` otherwise (and pyo3 turns a
//! panic into a `PanicException` rather than unwinding into Python).
#![cfg(feature = "python")]

use std::path::PathBuf;

use equirl_sim::{
    Action, Env, EnvConfig, ExpertPlanner, FingerModel, Info, Observation, SimError, TaskKind,
    VecEnv, stack_observations,
};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// A simulator error as the Python exception a caller can act on.
fn sim_err(e: SimError) -> PyErr {
    match e {
        SimError::UnknownTask { .. }
        | SimError::UnknownFingerModel { .. }
        | SimError::InvalidConfig { .. }
        | SimError::NonFiniteAction { .. }
        | SimError::ActionLength { .. }
        | SimError::BatchSize { .. }
        | SimError::TooLarge { .. } => PyValueError::new_err(e.to_string()),
        other => PyRuntimeError::new_err(other.to_string()),
    }
}

/// Any other error, with its chain of causes on one line.
fn runtime_err(e: &dyn std::error::Error) -> PyErr {
    PyRuntimeError::new_err(equirl_agents::error::error_chain(e))
}

/// The simulator configuration from the constructor's arguments, validated.
fn env_config(
    task: &str,
    obs_size: usize,
    drot: f32,
    finger_model: &str,
    max_steps: u32,
) -> PyResult<EnvConfig> {
    let task: TaskKind = task.parse().map_err(sim_err)?;
    let finger_model: FingerModel = finger_model.parse().map_err(sim_err)?;
    let config = EnvConfig {
        task,
        obs_size,
        drot,
        max_steps,
        finger_model,
        ..EnvConfig::for_task(task)
    };
    config.validate().map_err(sim_err)?;
    Ok(config)
}

/// `obs` as a `[2, H, H]` float32 array (channel 0 depth, 1 the holding flag).
fn obs_array<'py>(py: Python<'py>, obs: &Observation) -> PyResult<Bound<'py, PyAny>> {
    let h = obs.size;
    Ok(PyArray1::from_vec(py, obs.to_channels())
        .reshape([2, h, h])?
        .into_any())
}

/// Observations of `n` environments as one `[n, 2, H, H]` array.
fn stacked_array<'py>(py: Python<'py>, obs: &[Observation]) -> PyResult<Bound<'py, PyAny>> {
    let h = obs.first().map_or(0, |o| o.size);
    Ok(PyArray1::from_vec(py, stack_observations(obs))
        .reshape([obs.len(), 2, h, h])?
        .into_any())
}

/// The step info as a dict: `holding`, `success`, `episode_step`.
fn info_dict<'py>(py: Python<'py>, info: &Info) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("holding", info.holding)?;
    d.set_item("success", info.success)?;
    d.set_item("episode_step", info.episode_step)?;
    Ok(d)
}

/// An action from a 1-d array of 5 values (p, dx, dy, dz, dθ).
fn action_of(values: &[f32]) -> PyResult<Action> {
    if values.len() != 5 {
        return Err(sim_err(SimError::ActionLength { len: values.len() }));
    }
    let a = Action::from_slice(values).map_err(sim_err)?;
    a.clamped().map_err(sim_err)?;
    Ok(a)
}

/// The values of a contiguous float32 array with the shape `expected`.
fn values_of(
    array: &PyReadonlyArrayDyn<'_, f32>,
    expected: &[usize],
    what: &str,
) -> PyResult<Vec<f32>> {
    if array.shape() != expected {
        return Err(PyValueError::new_err(format!(
            "{what} has shape {:?}: expected {expected:?}",
            array.shape()
        )));
    }
    Ok(array.as_array().iter().copied().collect())
}

/// `(obs, reward, terminated, truncated, info)` of one step.
type StepResult<'py> = (Bound<'py, PyAny>, f32, bool, bool, Bound<'py, PyDict>);

/// `(obs, rewards, terminated, truncated, holding, final_obs)` of a vector step.
type VecStepResult<'py> = (
    Bound<'py, PyAny>,
    Vec<f32>,
    Vec<bool>,
    Vec<bool>,
    Vec<bool>,
    Vec<Option<Bound<'py, PyAny>>>,
);

/// One environment of a task, with its expert planner.
#[pyclass(name = "Env", module = "equirl._equirl")]
struct PyEnv {
    env: Env,
    planner: ExpertPlanner,
}

#[pymethods]
impl PyEnv {
    #[new]
    #[pyo3(signature = (task, obs_size = 128, drot = std::f32::consts::FRAC_PI_8, finger_model = "dynamic", max_steps = 50))]
    fn new(
        task: &str,
        obs_size: usize,
        drot: f32,
        finger_model: &str,
        max_steps: u32,
    ) -> PyResult<Self> {
        let env = Env::new(env_config(task, obs_size, drot, finger_model, max_steps)?)
            .map_err(sim_err)?;
        let planner = ExpertPlanner::for_env(&env);
        Ok(Self { env, planner })
    }

    /// Resets to the scene of `seed`: `(obs, info)`.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: u64,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyDict>)> {
        let env = &mut self.env;
        let (obs, info) = py.detach(|| env.reset(Some(seed)));
        self.planner.reset();
        Ok((obs_array(py, &obs)?, info_dict(py, &info)?))
    }

    /// One step: `(obs, reward, terminated, truncated, info)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<StepResult<'py>> {
        let a = action_of(&values_of(&action, &[5], "the action")?)?;
        let env = &mut self.env;
        let step = py.detach(|| env.step(&a)).map_err(sim_err)?;
        Ok((
            obs_array(py, &step.obs)?,
            step.reward,
            step.terminated,
            step.truncated,
            info_dict(py, &step.info)?,
        ))
    }

    /// The expert's action in the current state (float32 `[5]`).
    fn expert_action<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyAny> {
        PyArray1::from_vec(py, self.planner.act(&self.env).0.to_vec()).into_any()
    }

    /// The depth image in the reference 8-bit encoding, `[H, H]` uint8.
    fn depth_u8<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let obs = self.env.observe();
        let h = obs.size;
        Ok(PyArray1::from_vec(py, obs.depth_u8())
            .reshape([h, h])?
            .into_any())
    }

    /// Observation side H.
    #[getter]
    fn obs_size(&self) -> usize {
        self.env.config().obs_size
    }

    /// Time limit in steps.
    #[getter]
    fn max_steps(&self) -> u32 {
        self.env.config().max_steps
    }

    /// Task name.
    #[getter]
    fn task(&self) -> String {
        self.env.config().task.to_string()
    }
}

/// `n` environments stepped in parallel on Rust threads; a finished one is
/// reset in the same step (Gymnasium's same-step autoreset) with the next
/// episode's seed: env `k` starts with `seed + k`, the i-th later episode
/// takes `seed + n + i` in slot order.
#[pyclass(name = "VecEnv", module = "equirl._equirl")]
struct PyVecEnv {
    venv: VecEnv,
    planners: Vec<ExpertPlanner>,
}

#[pymethods]
impl PyVecEnv {
    #[new]
    #[pyo3(signature = (task, num_envs, obs_size = 128, drot = std::f32::consts::FRAC_PI_8, finger_model = "dynamic", max_steps = 50, threads = 0))]
    fn new(
        task: &str,
        num_envs: usize,
        obs_size: usize,
        drot: f32,
        finger_model: &str,
        max_steps: u32,
        threads: usize,
    ) -> PyResult<Self> {
        let config = env_config(task, obs_size, drot, finger_model, max_steps)?;
        let threads = equirl_sim::limits::resolve_threads(threads).map_err(sim_err)?;
        let planners = (0..num_envs)
            .map(|_| ExpertPlanner::new(config.task, config.drot))
            .collect();
        let venv = VecEnv::new(config, num_envs, threads.min(num_envs.max(1))).map_err(sim_err)?;
        Ok(Self { venv, planners })
    }

    /// Resets every env: `(obs [n, 2, H, H], holding [n], success [n])`.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: u64,
    ) -> PyResult<(Bound<'py, PyAny>, Vec<bool>, Vec<bool>)> {
        let venv = &mut self.venv;
        let (obs, infos) = py.detach(|| venv.reset(seed));
        Ok((
            stacked_array(py, &obs)?,
            infos.iter().map(|i| i.holding).collect(),
            infos.iter().map(|i| i.success).collect(),
        ))
    }

    /// One step of every env with `actions` `[n, 5]`: `(obs, rewards,
    /// terminated, truncated, holding, final_obs)`, where `final_obs[k]` is
    /// the last observation of the episode env `k` finished in this step
    /// (`obs[k]` is then the next episode's first), else `None`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<VecStepResult<'py>> {
        let n = self.venv.len();
        let values = values_of(&actions, &[n, 5], "the actions")?;
        let actions = values
            .chunks(5)
            .map(action_of)
            .collect::<PyResult<Vec<_>>>()?;
        let venv = &mut self.venv;
        let step = py.detach(|| venv.step(&actions)).map_err(sim_err)?;
        let final_obs = step
            .final_obs
            .iter()
            .map(|o| o.as_ref().map(|o| obs_array(py, o)).transpose())
            .collect::<PyResult<Vec<_>>>()?;
        Ok((
            stacked_array(py, &step.obs)?,
            step.rewards,
            step.terminated,
            step.truncated,
            step.infos.iter().map(|i| i.holding).collect(),
            final_obs,
        ))
    }

    /// The expert's actions in every env's current state, `[n, 5]`.
    fn expert_actions<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let n = self.venv.len();
        let mut values = Vec::with_capacity(n * 5);
        for (planner, env) in self.planners.iter_mut().zip(self.venv.envs()) {
            values.extend_from_slice(&planner.act(env).0);
        }
        Ok(PyArray1::from_vec(py, values).reshape([n, 5])?.into_any())
    }

    /// Number of environments.
    fn __len__(&self) -> usize {
        self.venv.len()
    }
}

/// A trained policy acting greedily, a = tanh(μ(s)), on the CPU.
#[pyclass(name = "Policy", module = "equirl._equirl")]
struct PyPolicy {
    policy: equirl_agents::policy::GreedyPolicy,
    obs_size: usize,
    task: String,
    step: u64,
    checkpoint: PathBuf,
}

#[pymethods]
impl PyPolicy {
    /// Greedy actions for `obs` `[B, 2, H, H]` (or one `[2, H, H]`): float32
    /// `[B, 5]` (or `[5]`).
    fn __call__<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let h = self.obs_size;
        let shape = obs.shape().to_vec();
        let (batch, single) = match shape.as_slice() {
            [2, a, b] if *a == h && *b == h => (1, true),
            [n, 2, a, b] if *a == h && *b == h && *n > 0 => (*n, false),
            _ => {
                return Err(PyValueError::new_err(format!(
                    "observations of shape {shape:?}: expected [B, 2, {h}, {h}] or [2, {h}, {h}]"
                )));
            }
        };
        let values: Vec<f32> = obs.as_array().iter().copied().collect();
        let policy = &self.policy;
        let actions = py
            .detach(|| policy.act_slices(&values, batch, h))
            .map_err(|e| runtime_err(&e))?;
        let out = PyArray1::from_vec(py, actions);
        Ok(if single {
            out.into_any()
        } else {
            out.reshape([batch, 5])?.into_any()
        })
    }

    /// Observation side H the policy was trained on.
    #[getter]
    fn obs_size(&self) -> usize {
        self.obs_size
    }

    /// Task the policy was trained on.
    #[getter]
    fn task(&self) -> String {
        self.task.clone()
    }

    /// Updates the checkpoint holds.
    #[getter]
    fn step(&self) -> u64 {
        self.step
    }

    /// The checkpoint folder it was read from.
    #[getter]
    fn checkpoint(&self) -> String {
        self.checkpoint.display().to_string()
    }
}

/// Loads the greedy policy of a checkpoint: a run directory (its latest
/// checkpoint), its `best` folder, or a `checkpoints/step-N` folder.
#[pyfunction]
fn load_policy(path: PathBuf) -> PyResult<PyPolicy> {
    let dir = equirl_agents::checkpoint::find_checkpoint(&path).map_err(|e| runtime_err(&e))?;
    let loaded = equirl_agents::load_checkpoint(&dir, &burn::tensor::Device::flex())
        .map_err(|e| runtime_err(&e))?;
    Ok(PyPolicy {
        policy: loaded.agent.policy(),
        obs_size: loaded.config.env.obs_size,
        task: equirl_agents::eval::sim_env_config(&loaded.config.env)
            .task
            .to_string(),
        step: loaded.agent.step(),
        checkpoint: dir,
    })
}

/// Records `episodes` expert episodes of `task` into a Minari dataset at
/// `out` (as `equirl collect expert`); returns the dataset summary as JSON.
#[pyfunction]
#[pyo3(signature = (task, episodes, out, obs_size = 128, seed = 0, protocol = "whole_episodes", threads = 0, force = false))]
#[allow(clippy::too_many_arguments)]
fn collect_expert(
    py: Python<'_>,
    task: &str,
    episodes: usize,
    out: PathBuf,
    obs_size: usize,
    seed: u64,
    protocol: &str,
    threads: usize,
    force: bool,
) -> PyResult<String> {
    use equirl_data::collect::{CollectConfig, Limit, Protocol};
    let env = env_config(task, obs_size, std::f32::consts::FRAC_PI_8, "dynamic", 50)?;
    let protocol = Protocol::ALL
        .into_iter()
        .find(|p| p.name() == protocol || p.cli_name() == protocol)
        .ok_or_else(|| {
            PyValueError::new_err(format!(
                "unknown protocol {protocol:?}: expected whole_episodes or authors"
            ))
        })?;
    let threads = equirl_sim::limits::resolve_threads(threads).map_err(sim_err)?;
    let config = CollectConfig {
        description: format!("{episodes} expert episodes of {task}, recorded from Python"),
        env,
        limit: Limit::Episodes(episodes),
        protocol,
        seed,
        threads,
        dataset_id: None,
    };
    config
        .check()
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    py.detach(|| {
        let (_lock, _) = equirl_data::lock::lock_dataset_output(&out, false)?;
        if out.exists() && !force {
            return Err(equirl_data::DataError::AlreadyExists { path: out.clone() });
        }
        let dataset = equirl_data::collect::collect_expert(&config, |_, _| {})?;
        equirl_data::minari::write_dataset(&out, &dataset, force)?;
        Ok(dataset.summary())
    })
    .map_err(|e| runtime_err(&e))
    .and_then(|summary| {
        serde_json::to_string(&summary).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    })
}

/// Validates the dataset at `path` (checksums included) and returns its
/// summary as JSON.
#[pyfunction]
fn dataset_info(py: Python<'_>, path: PathBuf) -> PyResult<String> {
    let dataset = py
        .detach(|| {
            equirl_data::minari::read_dataset(&path, &equirl_data::minari::Expect::default())
        })
        .map_err(|e| runtime_err(&e))?;
    serde_json::to_string(&dataset.summary()).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// Env steps per second of `steps` vector steps of `num_envs` envs in Rust
/// alone, each step taking row `t % K` of `actions` `[K, 5]` in every env:
/// the figure the Python vector env is measured against.
#[pyfunction]
#[pyo3(signature = (task, num_envs, steps, actions, obs_size = 128, threads = 0))]
fn bench_vec_env(
    py: Python<'_>,
    task: &str,
    num_envs: usize,
    steps: usize,
    actions: PyReadonlyArrayDyn<'_, f32>,
    obs_size: usize,
    threads: usize,
) -> PyResult<f64> {
    let k = actions.shape().first().copied().unwrap_or(0);
    let table = values_of(&actions, &[k, 5], "the actions")?;
    if k == 0 {
        return Err(PyValueError::new_err("the action table is empty"));
    }
    let rows = table
        .chunks(5)
        .map(action_of)
        .collect::<PyResult<Vec<_>>>()?;
    let config = env_config(task, obs_size, std::f32::consts::FRAC_PI_8, "dynamic", 50)?;
    let threads = equirl_sim::limits::resolve_threads(threads).map_err(sim_err)?;
    let mut venv = VecEnv::new(config, num_envs, threads.min(num_envs.max(1))).map_err(sim_err)?;
    py.detach(|| {
        venv.reset(0);
        let start = std::time::Instant::now();
        for t in 0..steps {
            let batch = vec![rows[t % rows.len()]; num_envs];
            let step = venv.step(&batch)?;
            // What the Python side pays for too: the observations as one array.
            std::hint::black_box(stack_observations(&step.obs));
        }
        Ok((steps * num_envs) as f64 / start.elapsed().as_secs_f64())
    })
    .map_err(sim_err)
}

/// The native half of the `equirl` Python package.
#[pymodule]
fn _equirl(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyEnv>()?;
    m.add_class::<PyVecEnv>()?;
    m.add_class::<PyPolicy>()?;
    m.add_function(wrap_pyfunction!(load_policy, m)?)?;
    m.add_function(wrap_pyfunction!(collect_expert, m)?)?;
    m.add_function(wrap_pyfunction!(dataset_info, m)?)?;
    m.add_function(wrap_pyfunction!(bench_vec_env, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
