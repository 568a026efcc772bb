//! A dataset in memory: validated episodes plus the metadata that says how
//! they were made, and the summary `equirl data info` prints.

use std::fmt;

use equirl_sim::{ObsView, TaskKind};
use serde::{Deserialize, Serialize};

use crate::collect::Collection;
use crate::episode::{ACTION_DIM, Episode, GAMMA, Truncation};
use crate::error::{DataError, Result};

/// How a dataset was made. Written to (and read back from) the dataset's
/// `metadata.json`; the counts and returns there are derived from the
/// episodes, not stored here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// Minari dataset id, `namespace/name-vN` (e.g. `equirl/block_in_bowl-expert-v0`).
    pub dataset_id: String,
    /// The task the episodes are of (stored by its snake_case name).
    pub task: TaskKind,
    /// Observation side length H in pixels.
    pub obs_size: usize,
    /// The camera every episode's observations come from: top-down (2
    /// channels) or side (5). Stored as `equirl.view`, and only for the side
    /// view, so top-down metadata reads and writes as before it existed.
    #[serde(default, skip_serializing_if = "ObsView::is_top_down")]
    pub view: ObsView,
    /// The policy that acted (e.g. `expert`, `sacfd-greedy`).
    pub policy: String,
    /// Base seed: episode `i` was reset with `seed + i` (docs/conventions.md).
    pub seed: u64,
    /// The simulator configuration the episodes were collected with, as the
    /// simulator serialises it (kept as JSON so datasets outlive config
    /// changes). Where it is a non-empty object it must agree with `view`:
    /// its `"view"` key, absent meaning top-down as for
    /// [`equirl_sim::EnvConfig`].
    pub env_config: serde_json::Value,
    /// Free-text description (Minari's `description`).
    pub description: String,
    /// How the acting policy was obtained, for data a learnt policy recorded
    /// (sub-optimal datasets: the training run, the return threshold, the
    /// return reached, the environment steps it took); `null` for the
    /// scripted expert. Free-form JSON, so the data crate stays ignorant of
    /// how agents are trained.
    pub provenance: serde_json::Value,
    /// The collection protocol (SPEC §5): whole episodes, or the authors'
    /// lock-step collection with its environment count and N.
    pub collection: Collection,
}

impl DatasetMeta {
    /// The dataset id `equirl/{task}-{policy}-v0` the CLI uses by default.
    pub fn default_id(task: TaskKind, policy: &str) -> String {
        format!("equirl/{task}-{policy}-v0")
    }
}

/// Validated episodes of one task and observation size, with their metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    meta: DatasetMeta,
    episodes: Vec<Episode>,
}

impl Dataset {
    /// Bundles episodes with their metadata.
    ///
    /// # Errors
    /// [`DataError::Episode`] if there are no episodes, an episode's
    /// observation size or view differs from `meta.obs_size` or `meta.view`,
    /// `meta.env_config` names another view, or the dataset id is not of
    /// Minari's form `(namespace/)name-vN`.
    pub fn new(meta: DatasetMeta, episodes: Vec<Episode>) -> Result<Self> {
        if episodes.is_empty() {
            return Err(DataError::Episode(
                "a dataset needs at least one episode".into(),
            ));
        }
        if let Some((i, ep)) = episodes
            .iter()
            .enumerate()
            .find(|(_, e)| e.obs_size() != meta.obs_size)
        {
            return Err(DataError::Episode(format!(
                "episode {i} has {0}×{0} px observations, the dataset {1}×{1}",
                ep.obs_size(),
                meta.obs_size
            )));
        }
        if let Some((i, ep)) = episodes
            .iter()
            .enumerate()
            .find(|(_, e)| e.view() != meta.view)
        {
            return Err(DataError::Episode(format!(
                "episode {i} holds {} observations ({} channels), the dataset is of the {} view \
                 ({} channels)",
                ep.view(),
                ep.view().channels(),
                meta.view,
                meta.view.channels()
            )));
        }
        if let Some(found) = env_config_view(&meta.env_config).map_err(DataError::Episode)?
            && found != meta.view
        {
            return Err(DataError::Episode(format!(
                "the env config's view is {found}, but the dataset is of the {} view",
                meta.view
            )));
        }
        check_dataset_id(&meta.dataset_id).map_err(DataError::Episode)?;
        Ok(Self { meta, episodes })
    }

    /// How the dataset was made.
    pub fn meta(&self) -> &DatasetMeta {
        &self.meta
    }

    /// The episodes, in recording order.
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// Gives the parts back.
    pub fn into_parts(self) -> (DatasetMeta, Vec<Episode>) {
        (self.meta, self.episodes)
    }

    /// Total transitions over all episodes.
    pub fn total_steps(&self) -> usize {
        self.episodes.iter().map(Episode::len).sum()
    }

    /// Mean discounted return (γ = 0.99) over episodes.
    pub fn mean_return(&self) -> f64 {
        self.episodes
            .iter()
            .map(|e| e.discounted_return(GAMMA))
            .sum::<f64>()
            / self.episodes.len() as f64
    }

    /// Fraction of episodes that end in success.
    pub fn success_rate(&self) -> f64 {
        self.episodes.iter().filter(|e| e.is_success()).count() as f64 / self.episodes.len() as f64
    }

    /// The figures `equirl data info` prints.
    pub fn summary(&self) -> Summary {
        let mut lengths: Vec<usize> = self.episodes.iter().map(Episode::len).collect();
        lengths.sort_unstable();
        let n = lengths.len();
        let median_length = if n % 2 == 1 {
            lengths[n / 2] as f64
        } else {
            (lengths[n / 2 - 1] + lengths[n / 2]) as f64 / 2.0
        };
        let count = |cause| {
            self.episodes
                .iter()
                .filter(|e| e.truncation() == Some(cause))
                .count()
        };
        Summary {
            dataset_id: self.meta.dataset_id.clone(),
            task: self.meta.task,
            policy: self.meta.policy.clone(),
            seed: self.meta.seed,
            collection: self.meta.collection,
            episodes: n,
            transitions: self.total_steps(),
            mean_length: self.total_steps() as f64 / n as f64,
            median_length,
            mean_return: self.mean_return(),
            success_rate: self.success_rate(),
            time_limit_truncations: count(Truncation::TimeLimit),
            budget_truncations: count(Truncation::Budget),
            view: self.meta.view,
            channels: self.meta.view.channel_names(),
            obs_shape: [
                self.meta.view.channels(),
                self.meta.obs_size,
                self.meta.obs_size,
            ],
            action_shape: [ACTION_DIM],
        }
    }
}

/// The view a recorded simulator configuration names: `None` when it is not
/// a non-empty object (hand-made metadata: no claim), else its `"view"` key
/// ([`ObsView`]'s names), absent meaning top-down as for
/// [`equirl_sim::EnvConfig`].
pub(crate) fn env_config_view(config: &serde_json::Value) -> Result<Option<ObsView>, String> {
    let Some(object) = config.as_object().filter(|o| !o.is_empty()) else {
        return Ok(None);
    };
    match object.get("view") {
        None => Ok(Some(ObsView::TopDown)),
        Some(v) => serde_json::from_value(v.clone()).map(Some).map_err(|_| {
            format!("the env config's view is {v}, expected \"top-down\" or \"side\"")
        }),
    }
}

/// Checks Minari's id grammar `(namespace/)name-vN` (minari's `parse_dataset_id`
/// fails on anything else, so a dataset we write must satisfy it).
pub(crate) fn check_dataset_id(id: &str) -> Result<(), String> {
    let bad = || {
        format!(
            "dataset id {id:?} is not of the form (namespace/)name-vN with letters, digits, '_' and '-'"
        )
    };
    let word = |s: &str| {
        !s.is_empty()
            && s.chars()
                .all(|c| c.is_alphanumeric() || c == '_' || c == '-')
    };
    let (head, version) = id.rsplit_once("-v").ok_or_else(bad)?;
    if version.is_empty() || !version.chars().all(|c| c.is_ascii_digit()) {
        return Err(bad());
    }
    let (namespace, name) = match head.rsplit_once('/') {
        Some((ns, name)) => (Some(ns), name),
        None => (None, head),
    };
    // Minari's namespace pattern needs at least two characters.
    let namespace_ok =
        namespace.is_none_or(|ns| ns.chars().count() >= 2 && ns.split('/').all(word));
    if !word(name) || !namespace_ok {
        return Err(bad());
    }
    Ok(())
}

/// Summary figures of a dataset (what `equirl data info` prints).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Minari dataset id.
    pub dataset_id: String,
    /// Task.
    pub task: TaskKind,
    /// Collecting policy.
    pub policy: String,
    /// Base seed.
    pub seed: u64,
    /// Collection protocol.
    pub collection: Collection,
    /// Number of episodes.
    pub episodes: usize,
    /// Number of transitions.
    pub transitions: usize,
    /// Mean episode length in transitions.
    pub mean_length: f64,
    /// Median episode length in transitions.
    pub median_length: f64,
    /// Mean discounted return, γ = 0.99.
    pub mean_return: f64,
    /// Fraction of episodes ending in success.
    pub success_rate: f64,
    /// Episodes cut by the time limit.
    pub time_limit_truncations: usize,
    /// Episodes cut by the collection: a transition budget, or the authors'
    /// protocol stopping while they ran.
    pub budget_truncations: usize,
    /// The camera of the observations.
    pub view: ObsView,
    /// The observation's channels by name, in order (`depth`, `holding`
    /// top-down; `r`, `g`, `b`, `depth`, `holding` side).
    pub channels: &'static [&'static str],
    /// Shape of one observation `[C, H, W]`.
    pub obs_shape: [usize; 3],
    /// Shape of one action.
    pub action_shape: [usize; 1],
}

impl fmt::Display for Summary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let [c, h, w] = self.obs_shape;
        writeln!(f, "dataset         {}", self.dataset_id)?;
        writeln!(f, "task            {}", self.task)?;
        writeln!(f, "policy          {}", self.policy)?;
        writeln!(f, "base seed       {}", self.seed)?;
        writeln!(f, "protocol        {}", self.collection)?;
        writeln!(f, "episodes        {}", self.episodes)?;
        writeln!(f, "transitions     {}", self.transitions)?;
        writeln!(
            f,
            "length          mean {:.2}, median {}",
            self.mean_length, self.median_length
        )?;
        writeln!(
            f,
            "mean return     {:.4} (discounted, γ = {GAMMA})",
            self.mean_return
        )?;
        writeln!(
            f,
            "success rate    {:.1}% ({} truncated by time limit, {} cut by the collection)",
            100.0 * self.success_rate,
            self.time_limit_truncations,
            self.budget_truncations
        )?;
        writeln!(
            f,
            "view            {} (channels {})",
            self.view,
            self.channels.join(", ")
        )?;
        let contents = match self.view {
            ObsView::TopDown => "depth m, holding flag",
            ObsView::Side => "R, G, B in [0, 1], depth m along the camera axis, holding flag",
        };
        writeln!(f, "observation     [{c}, {h}, {w}] f32 ({contents})")?;
        write!(
            f,
            "action          [{}] f32 in [-1, 1] (p, dx, dy, dz, dθ)",
            self.action_shape[0]
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::Episode;

    fn episode(len: usize, success: bool) -> Episode {
        let mut b = Episode::builder(2, &[0.0; 4], false).unwrap();
        for t in 0..len {
            let last = t + 1 == len;
            let reward = if last && success { 1.0 } else { 0.0 };
            b.push(
                [0.0; 5],
                reward,
                last && success,
                last && !success,
                &[0.1; 4],
                false,
            )
            .unwrap();
        }
        b.finish(None).unwrap()
    }

    fn meta() -> DatasetMeta {
        DatasetMeta {
            dataset_id: DatasetMeta::default_id(TaskKind::DrawerOpening, "expert"),
            task: TaskKind::DrawerOpening,
            obs_size: 2,
            view: ObsView::TopDown,
            policy: "expert".into(),
            seed: 0,
            env_config: serde_json::json!({}),
            description: String::new(),
            provenance: serde_json::Value::Null,
            collection: Collection::WholeEpisodes,
        }
    }

    #[test]
    fn summary_figures() {
        let ds = Dataset::new(
            meta(),
            vec![
                episode(3, true),
                episode(5, true),
                episode(50, false),
                episode(4, true),
            ],
        )
        .unwrap();
        let s = ds.summary();
        assert_eq!(s.episodes, 4);
        assert_eq!(s.transitions, 62);
        assert_eq!(s.mean_length, 15.5);
        assert_eq!(s.median_length, 4.5);
        assert_eq!(s.success_rate, 0.75);
        assert_eq!(s.time_limit_truncations, 1);
        let expect = (0.99f64.powi(2) + 0.99f64.powi(4) + 0.99f64.powi(3)) / 4.0;
        assert!((s.mean_return - expect).abs() < 1e-12);
        assert_eq!(s.obs_shape, [2, 2, 2]);
        let text = s.to_string();
        assert!(text.contains("success rate    75.0%"), "{text}");
    }

    #[test]
    fn a_side_view_dataset_says_so_and_must_agree_with_its_env_config() {
        use crate::testutil::random_dataset_of;
        let ds = random_dataset_of(4, ObsView::Side, TaskKind::BlockStacking, 3, 2);
        let s = ds.summary();
        assert_eq!(s.view, ObsView::Side);
        assert_eq!(s.channels, ["r", "g", "b", "depth", "holding"]);
        assert_eq!(s.obs_shape, [5, 3, 3]);
        let text = s.to_string();
        assert!(
            text.contains("view            side (channels r, g, b, depth, holding)"),
            "{text}"
        );
        assert!(
            text.contains("observation     [5, 3, 3] f32 (R, G, B in [0, 1]"),
            "{text}"
        );
        let json = serde_json::to_value(&s).unwrap();
        assert_eq!(json["view"], "side");
        assert_eq!(json["channels"][3], "depth");
        let top = Dataset::new(meta(), vec![episode(2, true)])
            .unwrap()
            .summary();
        assert!(
            top.to_string()
                .contains("view            top-down (channels depth, holding)\nobservation     [2, 2, 2] f32 (depth m, holding flag)"),
            "{top}"
        );

        let (meta, episodes) = ds.into_parts();
        let err = |m: DatasetMeta, e: Vec<Episode>| Dataset::new(m, e).unwrap_err().to_string();
        // Side episodes under top-down metadata.
        let e = err(
            DatasetMeta {
                view: ObsView::TopDown,
                ..meta.clone()
            },
            episodes.clone(),
        );
        assert!(
            e.contains("episode 0 holds side observations (5 channels), the dataset is of the top-down view (2 channels)"),
            "{e}"
        );
        // An env config of another view (a real one: no "view" is top-down).
        let mut env_config = meta.env_config.clone();
        env_config.as_object_mut().unwrap().remove("view");
        let e = err(
            DatasetMeta {
                env_config,
                ..meta.clone()
            },
            episodes.clone(),
        );
        assert!(
            e.contains("the env config's view is top-down, but the dataset is of the side view"),
            "{e}"
        );
        let e = err(
            DatasetMeta {
                env_config: serde_json::json!({"view": "sideways"}),
                ..meta.clone()
            },
            episodes.clone(),
        );
        assert!(e.contains("the env config's view is \"sideways\""), "{e}");
        // Hand-made metadata with no env config makes no claim.
        let ds = Dataset::new(
            DatasetMeta {
                env_config: serde_json::json!({}),
                ..meta
            },
            episodes,
        )
        .unwrap();
        assert_eq!(ds.meta().view, ObsView::Side);
    }

    #[test]
    fn rejects_bad_ids_and_mixed_sizes() {
        for id in ["equirl/x-v0", "x-v12", "a/b/c_d-e-v3"] {
            check_dataset_id(id).unwrap();
        }
        for id in [
            "equirl/x",
            "x-v",
            "/x-v0",
            "a/x-v0",
            "equirl//x-v0",
            "x y-v0",
            "x-v0a",
        ] {
            assert!(check_dataset_id(id).is_err(), "{id}");
        }
        let mut m = meta();
        m.obs_size = 3;
        let err = Dataset::new(m, vec![episode(2, true)])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("episode 0 has 2×2 px observations, the dataset 3×3"),
            "{err}"
        );
        assert!(Dataset::new(meta(), vec![]).is_err());
    }
}
