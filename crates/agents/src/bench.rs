//! The cost of one gradient update, measured: what `equirl bench agents` prints.
//!
//! For a preset, an algorithm and a network kind, [`bench_update`] builds the
//! agent, runs one warm-up update (excluded: it pays one-off allocations),
//! then times `updates` updates on a fixed synthetic batch of the preset's
//! size: wall seconds and process CPU seconds (all threads, see
//! [`CpuClock`]) of each. It also counts each update's FLOPs
//! analytically from the layer shapes ([`update_flops`], see
//! [`crate::nets::flops`] for what is counted) so the achieved GFLOP/s shows
//! how far an update runs from the machine's peak.

use std::time::Instant;

use burn::module::Module;
use burn::tensor::Device;

use crate::algos::{Agent, Readback};
use crate::batch::{BatchSlices, TensorBatch};
use crate::config::{AlgoKind, NetKind, RunConfig, load_config};
use crate::error::AgentError;
use crate::nets::flops::NetFlops;
use crate::nets::{NetShape, build_value};
use crate::rng::AgentRng;

/// Clock ticks per second of `/proc/<pid>/stat` times: Linux's USER_HZ,
/// fixed at 100 for user space whatever the kernel's internal tick rate.
const USER_HZ: f64 = 100.0;

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct UpdateBench {
    /// Preset name or TOML path.
    pub preset: String,
    /// Algorithm.
    pub algo: AlgoKind,
    /// Kind of every network (actor, critic, value).
    pub kind: NetKind,
    /// Timed updates after the warm-up (at least 1).
    pub updates: usize,
    /// Extra `dotted.key=value` overrides, applied last (e.g. an ablation's
    /// `nets.critic=cnn`).
    pub overrides: Vec<String>,
}

/// Measured cost of one configuration's updates.
#[derive(Debug, Clone, PartialEq)]
pub struct UpdateTiming {
    /// What was measured.
    pub bench: UpdateBench,
    /// The resolved configuration.
    pub config: RunConfig,
    /// Learnable parameters of all trained networks (targets excluded).
    pub params: usize,
    /// Seconds to build the agent (steerable bases included).
    pub build_secs: f64,
    /// Wall seconds of the warm-up update.
    pub warmup_secs: f64,
    /// Wall seconds of each timed update.
    pub wall_secs: Vec<f64>,
    /// Process CPU seconds (user + system, all threads) of each timed update.
    pub cpu_secs: Vec<f64>,
    /// On a GPU, wall seconds per update of as many updates queued back to
    /// back with deferred readback ([`Readback::Deferred`], as a GPU
    /// training loop runs them) and read back at the end; `None` on the CPU,
    /// where it is the same as `wall_secs`.
    pub queued_secs: Option<f64>,
    /// FLOPs of one update ([`update_flops`]).
    pub flops: f64,
    /// The 1-, 5- and 15-minute load averages when the measurement ended.
    pub load_average: Option<[f64; 3]>,
}

/// The median of a non-empty sample (mean of the two middle values for an even count).
pub fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The smallest value of a sample.
pub fn best(values: &[f64]) -> f64 {
    values.iter().copied().fold(f64::INFINITY, f64::min)
}

impl UpdateTiming {
    /// Median wall seconds per update.
    pub fn wall_median(&self) -> f64 {
        median(&self.wall_secs)
    }

    /// Median CPU seconds per update.
    pub fn cpu_median(&self) -> f64 {
        median(&self.cpu_secs)
    }

    /// Updates per wall second, from the median.
    pub fn updates_per_sec(&self) -> f64 {
        1.0 / self.wall_median()
    }

    /// Achieved GFLOP/s of wall time, from the median.
    pub fn gflops(&self) -> f64 {
        self.flops / self.wall_median() / 1e9
    }

    /// Achieved GFLOP/s per CPU second (per busy core), from the median.
    pub fn gflops_per_cpu_sec(&self) -> f64 {
        self.flops / self.cpu_median() / 1e9
    }
}

/// CPU time (user + system) of this process's threads since a start.
///
/// Counted per thread from `/proc/self/task/<tid>/schedstat` (ns
/// resolution): for each thread alive at the reading, its time now less its
/// time at the start (0 for a thread started since). A thread that exits in
/// between loses its share — the worker pools' threads live as long as the
/// process, and threads exiting elsewhere (other tests) can never make the
/// reading negative, as a difference of two process-wide sums could. Where
/// the kernel has no schedstat, utime + stime of `/proc/self/stat` (10 ms
/// ticks, the whole process).
#[derive(Debug, Clone)]
pub struct CpuClock {
    start: CpuSnapshot,
}

#[derive(Debug, Clone)]
enum CpuSnapshot {
    Threads(std::collections::HashMap<String, u64>),
    Process(f64),
}

impl CpuClock {
    /// Starts counting now.
    pub fn start() -> Result<Self, AgentError> {
        Ok(Self {
            start: cpu_snapshot()?,
        })
    }

    /// CPU seconds counted since [`CpuClock::start`].
    pub fn elapsed_secs(&self) -> Result<f64, AgentError> {
        Ok(match (&self.start, cpu_snapshot()?) {
            (CpuSnapshot::Threads(then), CpuSnapshot::Threads(now)) => {
                let ns: u64 = now
                    .iter()
                    .map(|(tid, &t)| t.saturating_sub(then.get(tid).copied().unwrap_or(0)))
                    .sum();
                ns as f64 * 1e-9
            }
            (CpuSnapshot::Process(then), CpuSnapshot::Process(now)) => (now - then).max(0.0),
            // schedstat vanished or appeared mid-measurement: nothing sound to say.
            _ => 0.0,
        })
    }
}

fn cpu_snapshot() -> Result<CpuSnapshot, AgentError> {
    if let Some(threads) = threads_cpu_ns() {
        return Ok(CpuSnapshot::Threads(threads));
    }
    let path = "/proc/self/stat";
    let text = std::fs::read_to_string(path).map_err(|e| AgentError::io("read", path, e))?;
    parse_cpu_secs(&text)
        .map(CpuSnapshot::Process)
        .ok_or_else(|| AgentError::Corrupt {
            path: path.into(),
            message: format!("expected utime and stime as fields 14 and 15, got `{text}`"),
        })
}

/// Each live thread's first `schedstat` field (ns on a CPU), by thread id.
fn threads_cpu_ns() -> Option<std::collections::HashMap<String, u64>> {
    let mut threads = std::collections::HashMap::new();
    for entry in std::fs::read_dir("/proc/self/task").ok()? {
        let entry = entry.ok()?;
        // A thread that exited since the listing has nothing left to count.
        let Ok(text) = std::fs::read_to_string(entry.path().join("schedstat")) else {
            continue;
        };
        let ns = text.split_whitespace().next()?.parse::<u64>().ok()?;
        threads.insert(entry.file_name().to_string_lossy().into_owned(), ns);
    }
    Some(threads)
}

/// utime + stime (fields 14 and 15) of a `/proc/<pid>/stat` line, in seconds.
/// The command name (field 2) is parenthesised and may hold spaces, so
/// fields are counted after its closing parenthesis.
fn parse_cpu_secs(stat: &str) -> Option<f64> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // rest starts at field 3 (state): field i is fields[i − 3].
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) as f64 / USER_HZ)
}

/// The backend's attainable matrix-multiply rate on this machine — the
/// ceiling an update's GFLOP/s is compared with: the best of `reps` products
/// of two `n × n` matrices (2n³ FLOPs each) on `device` after one warm-up, as
/// (GFLOP per wall second, GFLOP per CPU second).
pub fn matmul_gflops(n: usize, reps: usize, device: &Device) -> Result<(f64, f64), AgentError> {
    let mut rng = AgentRng::seed_from_u64(0);
    let a = rng.uniform::<2>([n, n], -1.0, 1.0, device);
    let b = rng.uniform::<2>([n, n], -1.0, 1.0, device);
    let sync = || {
        device.sync().map_err(|e| AgentError::Unsupported {
            what: format!("synchronising {device:?}"),
            hint: format!("{e:?}"),
        })
    };
    let (mut wall, mut cpu) = (f64::INFINITY, f64::INFINITY);
    for i in 0..=reps.max(1) {
        let clock = CpuClock::start()?;
        let t = Instant::now();
        let c = a.clone().matmul(b.clone());
        sync()?;
        drop(c);
        if i > 0 {
            wall = wall.min(t.elapsed().as_secs_f64());
            cpu = cpu.min(clock.elapsed_secs()?);
        }
    }
    let gflop = 2.0 * (n as f64).powi(3) / 1e9;
    Ok((gflop / wall, gflop / cpu))
}

/// The 1-, 5- and 15-minute load averages from `/proc/loadavg`, if readable.
pub fn load_average() -> Option<[f64; 3]> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = text.split_whitespace().map(|v| v.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}

/// A fixed batch of `b` synthetic transitions of `channels` × `h` × `h`
/// drawn from `seed`: the image channels uniform in [0, 0.32] (depth in
/// metres top-down; colour and depth alike in a side view, whose values only
/// set the data the timing runs on), the last channel a holding flag,
/// actions in [−1, 1], one success.
pub fn synthetic_batch(
    b: usize,
    channels: usize,
    h: usize,
    seed: u64,
    device: &Device,
) -> TensorBatch {
    let mut rng = AgentRng::seed_from_u64(seed);
    let image_channels = channels.saturating_sub(1);
    let mut image = || {
        let mut v = Vec::with_capacity(b * channels * h * h);
        for i in 0..b {
            v.extend(rng.uniform_vec(image_channels * h * h, 0.0, 0.32));
            v.extend(std::iter::repeat_n((i % 2) as f32, h * h));
        }
        v
    };
    let obs = image();
    let next_obs = image();
    let actions = AgentRng::seed_from_u64(seed ^ 1).uniform_vec(b * 5, -1.0, 1.0);
    let mut rewards = vec![0.0; b];
    let mut terminated = vec![0.0; b];
    rewards[0] = 1.0;
    terminated[0] = 1.0;
    let slices = BatchSlices {
        obs: &obs,
        actions: &actions,
        rewards: &rewards,
        next_obs: &next_obs,
        terminated: &terminated,
    };
    TensorBatch::from_channel_slices(slices, b, channels, h, device)
        .expect("lengths match by construction")
}

/// FLOPs of one update of `agent` as its `update` sequences the passes:
///
/// - CQL: actor on s (tracked); critic encoding of s with all 1 + n_random +
///   2·n_policy actions scored (tracked); the critic heads on the actor's
///   actions (tracked, for the actor loss); actor on s' and target critic on
///   (s', a') without autodiff.
/// - IQL: target critic on (s, a) and V(s') without autodiff; V(s), actor
///   and critic on s (tracked).
/// - BC: actor on s (tracked).
/// - Any other (SAC-style) algorithm: CQL's passes without the conservative
///   term's sampled actions.
///
/// `value` is the IQL value network's count (ignored otherwise).
pub fn update_flops(agent: &Agent, config: &RunConfig, value: Option<NetFlops>) -> f64 {
    let shape = NetShape::of_run(config);
    let b = config.train.batch_size;
    let actor = agent.actor().flops(shape);
    let critic = agent.critic().map(|c| c.flops(shape)).unwrap_or_default();
    let algo = agent.algo();
    if algo == AlgoKind::Iql {
        let value = value.unwrap_or_default();
        critic.inference(b, b)
            + value.inference(b, b)
            + value.training(b, b)
            + actor.training(b, b)
            + critic.training(b, b)
    } else if algo == AlgoKind::Bc {
        actor.training(b, b)
    } else {
        let k = if algo == AlgoKind::Cql {
            1 + config.cql.n_random + 2 * config.cql.n_policy
        } else {
            1
        };
        actor.training(b, b)
            + critic.training(b, b * k)
            + critic.heads_training(b)
            + actor.inference(b, b)
            + critic.inference(b, b)
    }
}

/// Measures `bench` on `device` (a plain device; the agent trains on its
/// autodiff form).
pub fn bench_update(bench: &UpdateBench, device: &Device) -> Result<UpdateTiming, AgentError> {
    let kind = match bench.kind {
        NetKind::Equivariant => "equivariant",
        NetKind::Cnn => "cnn",
    };
    let mut overrides = vec![
        format!("algo={}", bench.algo.name()),
        format!("nets.actor={kind}"),
        format!("nets.critic={kind}"),
        format!("nets.value={kind}"),
    ];
    overrides.extend(bench.overrides.iter().cloned());
    let config = load_config(&bench.preset, &overrides)?;

    let t = Instant::now();
    let mut agent = Agent::new(&config, device)?;
    let build_secs = t.elapsed().as_secs_f64();
    let shape = NetShape::of_run(&config);
    // The value network's counts only need its layer shapes, which a
    // throwaway copy of the same kind has (the agent keeps its own private).
    let value = match bench.algo {
        AlgoKind::Iql => Some(build_value(
            config.nets.value,
            shape,
            &mut AgentRng::seed_from_u64(0),
            device,
        )?),
        _ => None,
    };
    let params = agent.actor().num_params()
        + agent.critic().map_or(0, |c| c.num_params())
        + value.as_ref().map_or(0, |v| v.num_params());
    let flops = update_flops(&agent, &config, value.map(|v| v.flops(shape)));

    let batch = synthetic_batch(
        config.train.batch_size,
        shape.in_channels,
        config.env.obs_size,
        config.seed,
        &device.clone().autodiff(),
    );
    let t = Instant::now();
    agent.update(&batch)?;
    let warmup_secs = t.elapsed().as_secs_f64();
    let n = bench.updates.max(1);
    let (mut wall_secs, mut cpu_secs) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..n {
        let clock = CpuClock::start()?;
        let t = Instant::now();
        agent.update(&batch)?;
        wall_secs.push(t.elapsed().as_secs_f64());
        cpu_secs.push(clock.elapsed_secs()?);
    }
    let queued_secs = match Readback::for_device(device) {
        Readback::Checked => None,
        Readback::Deferred => {
            let t = Instant::now();
            let pending = (0..n)
                .map(|_| agent.update_with(&batch, Readback::Deferred))
                .collect::<Result<Vec<_>, _>>()?;
            for p in pending {
                p.read()?;
            }
            Some(t.elapsed().as_secs_f64() / n as f64)
        }
    };
    Ok(UpdateTiming {
        bench: bench.clone(),
        config,
        params,
        build_secs,
        warmup_secs,
        wall_secs,
        cpu_secs,
        queued_secs,
        flops,
        load_average: load_average(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_time_parses_and_advances() {
        let line = "1234 (equirl (bench) x) R 1 2 3 4 5 6 7 8 9 10 250 75 0 0 20 0 3";
        assert_eq!(parse_cpu_secs(line), Some(3.25));
        assert_eq!(parse_cpu_secs("12 (x) R 1 2"), None);
        let stat = || parse_cpu_secs(&std::fs::read_to_string("/proc/self/stat").unwrap());
        let (clock, s0) = (CpuClock::start().unwrap(), stat().unwrap());
        // Spin until 0.2 CPU-s are counted (however loaded the machine is).
        let mut x = 0u64;
        let start = Instant::now();
        while clock.elapsed_secs().unwrap() < 0.2 && start.elapsed().as_secs() < 20 {
            for _ in 0..10_000 {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
            }
        }
        std::hint::black_box(x);
        let (used, used_stat) = (clock.elapsed_secs().unwrap(), stat().unwrap() - s0);
        assert!(used >= 0.2, "spun 20 s but {used} CPU-s counted");
        // stat counts the whole process, exited threads (other tests) included:
        // at least what the clock saw, up to its 10 ms ticks.
        assert!(
            used_stat + 0.05 >= used,
            "schedstat {used} vs stat {used_stat}"
        );
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(best(&[4.0, 1.0, 2.0]), 1.0);
        let (wall, cpu) = matmul_gflops(128, 2, &Device::flex()).unwrap();
        assert!(wall.is_finite() && wall > 0.1 && cpu > 0.1, "{wall} {cpu}");
    }

    /// The tiny preset runs end to end for every algorithm and kind, with
    /// positive FLOPs that rank CQL > IQL > BC, equivariant > CNN.
    #[test]
    fn tiny_preset_benchmarks_run() {
        let device = Device::flex();
        let mut flops = std::collections::HashMap::new();
        for algo in [AlgoKind::Cql, AlgoKind::Iql, AlgoKind::Bc] {
            for kind in [NetKind::Equivariant, NetKind::Cnn] {
                let bench = UpdateBench {
                    preset: "tiny".into(),
                    algo,
                    kind,
                    updates: 1,
                    overrides: vec![],
                };
                let t = bench_update(&bench, &device).unwrap();
                assert_eq!(t.wall_secs.len(), 1);
                assert!(t.wall_median() > 0.0 && t.cpu_median() >= 0.0, "{t:?}");
                assert!(t.params > 1000, "{t:?}");
                flops.insert((algo, kind), t.flops);
            }
        }
        for kind in [NetKind::Equivariant, NetKind::Cnn] {
            assert!(flops[&(AlgoKind::Iql, kind)] > flops[&(AlgoKind::Bc, kind)]);
        }
        for algo in [AlgoKind::Cql, AlgoKind::Iql, AlgoKind::Bc] {
            assert!(flops[&(algo, NetKind::Equivariant)] > flops[&(algo, NetKind::Cnn)]);
        }
    }

    /// The side view's 5-channel D4 nets get a 5-channel batch (a 2-channel
    /// one panicked in the encoder's input check).
    #[test]
    fn side_view_benchmarks_run() {
        let overrides = [
            "env.view=side",
            "nets.group=dihedral",
            "nets.group_order=4",
            "augment.enabled=false",
        ]
        .map(String::from)
        .to_vec();
        for kind in [NetKind::Equivariant, NetKind::Cnn] {
            let bench = UpdateBench {
                preset: "tiny".into(),
                algo: AlgoKind::Iql,
                kind,
                updates: 1,
                overrides: overrides.clone(),
            };
            let t = bench_update(&bench, &Device::flex()).unwrap();
            assert!(t.wall_median() > 0.0 && t.params > 1000, "{t:?}");
        }
    }
}
