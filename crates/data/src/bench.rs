//! Speed of the data path: sampling, augmentation, C_N expansion and dataset
//! I/O. The cli prints these figures (`equirl bench data`); nothing here
//! asserts a speed. The target is SPEC §4's training loop: augmenting a batch
//! of 8 at 128 px should cost ≤ 2 ms, small next to a gradient update.
//!
//! Frames are seeded random depth images: resampling costs the same whatever
//! the picture, and this keeps the benchmark independent of the simulator.

use std::path::Path;
use std::time::Instant;

use equirl_sim::TaskKind;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::augment::{AugmentConfig, Augmenter, expand_cn};
use crate::buffer::{ReplayBuffer, Sampler};
use crate::dataset::{Dataset, DatasetMeta};
use crate::episode::{DEPTH_MAX, Episode};
use crate::error::{DataError, Result};
use crate::minari::{Expect, read_dataset, write_dataset};

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchConfig {
    /// Observation side H (default: 128, the paper's).
    pub obs_size: usize,
    /// Batch size B (default: 8, the paper's).
    pub batch: usize,
    /// Timed repetitions per figure (default: 200).
    pub iterations: usize,
    /// Transitions in the buffer sampled from (default: 1000, the largest dataset).
    pub buffer_len: usize,
    /// Episodes in the dataset written and read back (default: 25, the
    /// largest expert dataset; 12 steps each, the experts' mean length).
    pub io_episodes: usize,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            obs_size: 128,
            batch: 8,
            iterations: 200,
            buffer_len: 1000,
            io_episodes: 25,
        }
    }
}

/// One measured operation.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchRow {
    /// What was timed.
    pub name: &'static str,
    /// Timed repetitions.
    pub iterations: usize,
    /// Mean milliseconds per repetition.
    pub mean_ms: f64,
    /// Median milliseconds per repetition.
    pub median_ms: f64,
    /// Fastest repetition, milliseconds.
    pub min_ms: f64,
    /// Mean CPU milliseconds of the measuring thread per repetition, where
    /// the OS reports it (Linux): on a loaded machine wall time includes
    /// waiting for a core, CPU time does not.
    pub cpu_ms: Option<f64>,
}

/// CPU time the calling thread has run, in nanoseconds (Linux schedstat).
fn thread_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

fn time<T>(
    name: &'static str,
    iterations: usize,
    mut f: impl FnMut() -> Result<T>,
) -> Result<BenchRow> {
    // One untimed warm-up run (allocations, caches).
    std::hint::black_box(f()?);
    let mut ms = Vec::with_capacity(iterations);
    let cpu_start = thread_cpu_ns();
    for _ in 0..iterations {
        let start = Instant::now();
        std::hint::black_box(f()?);
        ms.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let cpu_ms = match (cpu_start, thread_cpu_ns()) {
        (Some(a), Some(b)) => Some(b.saturating_sub(a) as f64 / 1e6 / iterations.max(1) as f64),
        _ => None,
    };
    ms.sort_by(f64::total_cmp);
    let n = ms.len().max(1);
    Ok(BenchRow {
        name,
        iterations,
        mean_ms: ms.iter().sum::<f64>() / n as f64,
        median_ms: ms.get(ms.len() / 2).copied().unwrap_or(0.0),
        min_ms: ms.first().copied().unwrap_or(0.0),
        cpu_ms,
    })
}

/// A dataset of `episodes` episodes of `len` steps with seeded random frames.
fn synthetic_dataset(obs_size: usize, episodes: usize, len: usize) -> Result<Dataset> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let frame = |rng: &mut ChaCha8Rng| -> Vec<f32> {
        (0..obs_size * obs_size)
            .map(|_| rng.random_range(0.0..=DEPTH_MAX))
            .collect()
    };
    let mut eps = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        let first = frame(&mut rng);
        let mut b = Episode::builder(obs_size, &first, false)?;
        for t in 0..len {
            let action: [f32; 5] = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
            let last = t + 1 == len;
            let next = frame(&mut rng);
            b.push(
                action,
                if last { 1.0 } else { 0.0 },
                last,
                false,
                &next,
                t > len / 2,
            )?;
        }
        eps.push(b.finish(None)?);
    }
    let meta = DatasetMeta {
        dataset_id: "equirl/bench-synthetic-v0".into(),
        task: TaskKind::BlockInBowl,
        obs_size,
        view: equirl_sim::ObsView::TopDown,
        policy: "synthetic".into(),
        seed: 0,
        env_config: serde_json::Value::Null,
        description: "benchmark data: random frames".into(),
        provenance: serde_json::Value::Null,
        collection: crate::Collection::WholeEpisodes,
    };
    Dataset::new(meta, eps)
}

/// Measures sampling, random SO(2) augmentation, C8 expansion and (when
/// `scratch` is given) writing and reading a dataset there; each row is
/// passed to `report` as soon as it is measured.
///
/// # Errors
/// [`DataError::Usage`] for a zero size, batch or iteration count; I/O
/// errors from the dataset round trip.
pub fn bench_data(
    config: &BenchConfig,
    scratch: Option<&Path>,
    mut report: impl FnMut(&BenchRow),
) -> Result<Vec<BenchRow>> {
    if config.obs_size == 0 || config.batch == 0 || config.iterations == 0 || config.buffer_len == 0
    {
        return Err(DataError::Usage(format!(
            "benchmark sizes must be positive: {config:?}"
        )));
    }
    let mut rows = Vec::new();
    let mut push = |row: BenchRow, rows: &mut Vec<BenchRow>| {
        report(&row);
        rows.push(row);
    };
    let steps = 10;
    let episodes = config.buffer_len.div_ceil(steps);
    let ds = synthetic_dataset(config.obs_size, episodes, steps)?;
    let buffer = ReplayBuffer::from_dataset(&ds, true);
    let mut sampler = Sampler::new(0);
    push(
        time("sample batch", config.iterations, || {
            sampler.sample(&buffer, config.batch)
        })?,
        &mut rows,
    );
    let batch = sampler.sample(&buffer, config.batch)?;
    let mut augmenter = Augmenter::new(AugmentConfig::default(), 0)?;
    // In place, as the training loop does with each freshly sampled batch.
    let mut work = batch.clone();
    push(
        time("random SO(2) rotation of batch", config.iterations, || {
            augmenter.rotate_randomly(&mut work)
        })?,
        &mut rows,
    );
    push(
        time("C8 expansion of batch", config.iterations, || {
            expand_cn(&batch, 8)
        })?,
        &mut rows,
    );
    if let Some(dir) = scratch {
        let io = synthetic_dataset(config.obs_size, config.io_episodes.max(1), 12)?;
        let path = dir.join("bench-dataset");
        let io_iterations = (config.iterations / 20).max(3);
        push(
            time("write dataset", io_iterations, || {
                write_dataset(&path, &io, true)
            })?,
            &mut rows,
        );
        push(
            time("read + validate dataset", io_iterations, || {
                read_dataset(&path, &Expect::default())
            })?,
            &mut rows,
        );
        let _ = std::fs::remove_dir_all(&path);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::TempDir;

    #[test]
    fn bench_reports_every_row() {
        let dir = TempDir::new("bench");
        let config = BenchConfig {
            obs_size: 16,
            batch: 4,
            iterations: 3,
            buffer_len: 30,
            io_episodes: 2,
        };
        let mut seen = Vec::new();
        let rows = bench_data(&config, Some(dir.path()), |r| seen.push(r.name)).unwrap();
        assert_eq!(rows.len(), 5);
        assert_eq!(seen, rows.iter().map(|r| r.name).collect::<Vec<_>>());
        for r in &rows {
            assert!(
                r.min_ms <= r.median_ms && r.median_ms.is_finite() && r.mean_ms >= r.min_ms,
                "{r:?}"
            );
        }
        assert!(!dir.path().join("bench-dataset").exists());
        assert!(bench_data(&BenchConfig { batch: 0, ..config }, None, |_| {}).is_err());
    }
}
