//! Helpers shared by the unit tests: scratch directories and synthetic
//! episodes with random (seeded) content.

use std::path::{Path, PathBuf};

use equirl_sim::{ObsView, TaskKind};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::dataset::{Dataset, DatasetMeta};
use crate::episode::{Episode, Frame, depth_range};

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

/// A random `view` frame of side `h` as (depth, colour): depth uniform in
/// the view's range, colour (side view only; empty top-down) in [0, 1].
pub fn random_frame(rng: &mut ChaCha8Rng, view: ObsView, h: usize) -> (Vec<f32>, Vec<f32>) {
    let range = depth_range(view);
    let depth = (0..h * h)
        .map(|_| rng.random_range(range.clone()))
        .collect();
    let rgb = match view {
        ObsView::TopDown => Vec::new(),
        ObsView::Side => (0..3 * h * h)
            .map(|_| rng.random_range(0.0..=1.0))
            .collect(),
    };
    (depth, rgb)
}

/// The frame of `random_frame`'s arrays.
fn frame_of<'a>(view: ObsView, (depth, rgb): &'a (Vec<f32>, Vec<f32>), holding: bool) -> Frame<'a> {
    match view {
        ObsView::TopDown => Frame::top_down(depth, holding),
        ObsView::Side => Frame::side(rgb, depth, holding),
    }
}

/// An episode of `len` steps of `view` frames with random depth (colour in
/// the side view), actions and holding flags; successful (terminated) or
/// time-limit truncated.
pub fn random_episode_of(
    rng: &mut ChaCha8Rng,
    view: ObsView,
    h: usize,
    len: usize,
    success: bool,
) -> Episode {
    let first = random_frame(rng, view, h);
    let mut b = Episode::builder_from(h, frame_of(view, &first, rng.random())).unwrap();
    for t in 0..len {
        let last = t + 1 == len;
        let action: [f32; 5] = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
        let next = random_frame(rng, view, h);
        let reward = if last && success { 1.0 } else { 0.0 };
        b.push_frame(
            action,
            reward,
            last && success,
            last && !success,
            frame_of(view, &next, rng.random()),
        )
        .unwrap();
    }
    b.finish(Some(rng.random_range(0..1000))).unwrap()
}

/// A dataset of `n` random top-down episodes of task `task`.
pub fn random_dataset(seed: u64, task: TaskKind, h: usize, n: usize) -> Dataset {
    random_dataset_of(seed, ObsView::TopDown, task, h, n)
}

/// A dataset of `n` random episodes of `view` frames (its env config names
/// the view, as a collected one does).
pub fn random_dataset_of(seed: u64, view: ObsView, task: TaskKind, h: usize, n: usize) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let episodes = (0..n)
        .map(|i| {
            let len = rng.random_range(1..8);
            random_episode_of(&mut rng, view, h, len, i % 3 != 2)
        })
        .collect();
    let mut env_config = serde_json::json!({"obs_size": h, "drot": std::f64::consts::FRAC_PI_8});
    if view == ObsView::Side {
        env_config["view"] = "side".into();
    }
    let meta = DatasetMeta {
        dataset_id: DatasetMeta::default_id(task, "expert"),
        task,
        obs_size: h,
        view,
        policy: "expert".into(),
        seed,
        env_config,
        description: "synthetic test data".into(),
        provenance: serde_json::Value::Null,
        collection: crate::Collection::WholeEpisodes,
    };
    Dataset::new(meta, episodes).unwrap()
}
