//! Helpers shared by the unit tests: scratch directories and synthetic
//! episodes with random (seeded) content.

use std::path::{Path, PathBuf};

use equirl_sim::TaskKind;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::dataset::{Dataset, DatasetMeta};
use crate::episode::{DEPTH_MAX, Episode};

/// A fresh directory under the system temp dir, removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir =
            std::env::temp_dir().join(format!("equirl-data-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// An episode of `len` steps with random depth, actions and holding flags;
/// successful (terminated) or time-limit truncated.
pub fn random_episode(rng: &mut ChaCha8Rng, h: usize, len: usize, success: bool) -> Episode {
    let frame = |rng: &mut ChaCha8Rng| -> Vec<f32> {
        (0..h * h)
            .map(|_| rng.random_range(0.0..=DEPTH_MAX))
            .collect()
    };
    let first = frame(rng);
    let mut b = Episode::builder(h, &first, rng.random()).unwrap();
    for t in 0..len {
        let last = t + 1 == len;
        let action: [f32; 5] = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
        let next = frame(rng);
        let reward = if last && success { 1.0 } else { 0.0 };
        b.push(
            action,
            reward,
            last && success,
            last && !success,
            &next,
            rng.random(),
        )
        .unwrap();
    }
    b.finish(Some(rng.random_range(0..1000))).unwrap()
}

/// A dataset of `n` random episodes of task `task`.
pub fn random_dataset(seed: u64, task: TaskKind, h: usize, n: usize) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let episodes = (0..n)
        .map(|i| {
            let len = rng.random_range(1..8);
            random_episode(&mut rng, h, len, i % 3 != 2)
        })
        .collect();
    let meta = DatasetMeta {
        dataset_id: DatasetMeta::default_id(task, "expert"),
        task,
        obs_size: h,
        policy: "expert".into(),
        seed,
        env_config: serde_json::json!({"obs_size": h, "drot": std::f64::consts::FRAC_PI_8}),
        description: "synthetic test data".into(),
        provenance: serde_json::Value::Null,
        collection: crate::Collection::WholeEpisodes,
    };
    Dataset::new(meta, episodes).unwrap()
}
