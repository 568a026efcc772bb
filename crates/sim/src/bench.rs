//! Simulator throughput: env steps per second with the expert policy, rendering included
//! (in the base configuration's view: the top-down heightmap or the side RGB-D camera).
//! The cli prints these figures (`equirl bench sim`); nothing here asserts a speed.

use std::time::Instant;

use crate::SimError;
use crate::env::EnvConfig;
use crate::spaces::ObsView;
use crate::tasks::TaskKind;
use crate::vector::{VecEnv, expert_policy, run_episodes};

/// One measured configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchRow {
    /// The task.
    pub task: TaskKind,
    /// Observation side H.
    pub obs_size: usize,
    /// The view rendered every step.
    pub view: ObsView,
    /// Worker threads.
    pub threads: usize,
    /// Env steps taken.
    pub steps: usize,
    /// Wall-clock seconds.
    pub seconds: f64,
}

impl BenchRow {
    /// Env steps per wall-clock second.
    pub fn steps_per_sec(&self) -> f64 {
        self.steps as f64 / self.seconds
    }

    /// Env steps per second per thread.
    pub fn steps_per_sec_per_thread(&self) -> f64 {
        self.steps_per_sec() / self.threads as f64
    }
}

/// Runs `episodes` expert episodes (seeds 0, 1, …) of every task at each size, once on one
/// thread and once on `all_threads` threads (with that many environments).
pub fn bench_sim(
    base: &EnvConfig,
    sizes: &[usize],
    episodes: usize,
    all_threads: usize,
    mut report: impl FnMut(&BenchRow),
) -> Result<Vec<BenchRow>, SimError> {
    let mut rows = Vec::new();
    let seeds: Vec<u64> = (0..episodes as u64).collect();
    let mut thread_counts = vec![1];
    if all_threads > 1 {
        thread_counts.push(all_threads);
    }
    for &obs_size in sizes {
        for &threads in &thread_counts {
            for task in TaskKind::ALL {
                let config = EnvConfig {
                    task,
                    obs_size,
                    ..base.clone()
                };
                let mut envs = VecEnv::new(config.clone(), threads, threads)?;
                let start = Instant::now();
                let eps = run_episodes(
                    &mut envs,
                    &seeds,
                    false,
                    expert_policy(&config, threads),
                    |_, _| {},
                )?;
                let row = BenchRow {
                    task,
                    obs_size,
                    view: config.view,
                    threads,
                    steps: eps.iter().map(|e| e.len()).sum(),
                    seconds: start.elapsed().as_secs_f64(),
                };
                report(&row);
                rows.push(row);
            }
        }
    }
    Ok(rows)
}
