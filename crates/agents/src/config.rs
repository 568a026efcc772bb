//! Run configuration: the schema of `configs/presets/*.toml` and its loader.
//!
//! A run is described by one [`RunConfig`]: environment, networks, the shared
//! training hyper-parameters, one section per algorithm, augmentation,
//! evaluation and the seed. Presets (`paper`, `cpu`, `tiny`) are TOML files in
//! `configs/presets/`, embedded into the binary with `include_str!` so it works
//! from any directory; any other TOML file of the same schema can be loaded by
//! path. Command-line style `dotted.key=value` overrides are applied on top,
//! typed by the schema.
//!
//! Every section denies unknown keys and has no code-side defaults: the preset
//! files are the single source of the numbers (each field's doc gives the
//! paper's value), and a misspelt key is an error naming the key and the file
//! rather than a silently ignored setting.
//!
//! # Example
//!
//! ```
//! use equirl_agents::config::{load_config, AlgoKind, NetKind};
//!
//! let cfg = load_config("paper", &["algo=cql".into(), "nets.actor=cnn".into()]).unwrap();
//! assert_eq!(cfg.algo, AlgoKind::Cql);
//! assert_eq!(cfg.nets.actor, NetKind::Cnn);
//! assert_eq!(cfg.env.obs_size, 128);
//! assert!(load_config("paper", &["train.lrr=1".into()]).is_err());
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::algos::bc::BcConfig;
use crate::algos::cql::CqlConfig;
use crate::algos::iql::IqlConfig;
use crate::algos::sac::SacConfig;
use crate::error::ConfigError;

/// The embedded presets: (name, TOML text).
pub const PRESETS: &[(&str, &str)] = &[
    ("paper", include_str!("../../../configs/presets/paper.toml")),
    ("cpu", include_str!("../../../configs/presets/cpu.toml")),
    ("tiny", include_str!("../../../configs/presets/tiny.toml")),
];

/// The largest training batch accepted (the paper's is 64): far beyond any
/// useful size, and small enough that the batch's index arithmetic and a
/// first allocation cannot overflow or abort.
pub const MAX_BATCH_SIZE: usize = 65_536;

/// The most evaluation episodes accepted (the paper's is 100).
pub const MAX_EVAL_EPISODES: usize = 100_000;

/// The most parallel environments a run may step (each is a physics world).
pub const MAX_ENVS: usize = 1024;

/// Which RL algorithm a run trains (CQL, IQL and BC offline; SAC and SACfD
/// online, for the sub-optimal datasets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlgoKind {
    /// Conservative Q-Learning on SAC (SPEC §4).
    Cql,
    /// Implicit Q-Learning (SPEC §4).
    Iql,
    /// Behaviour cloning, the reference floor.
    Bc,
    /// Soft actor-critic (SPEC §4), trained online.
    Sac,
    /// SAC from demonstrations: SAC plus a behaviour-cloning term on the
    /// expert transitions of its replay buffer (SPEC §4).
    Sacfd,
}

impl AlgoKind {
    /// The lower-case name used in configs, run names and metrics.
    pub fn name(self) -> &'static str {
        match self {
            AlgoKind::Cql => "cql",
            AlgoKind::Iql => "iql",
            AlgoKind::Bc => "bc",
            AlgoKind::Sac => "sac",
            AlgoKind::Sacfd => "sacfd",
        }
    }
}

/// Whether a network is C_N-equivariant (steerable, from `equirl-nn`) or a plain CNN.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NetKind {
    /// Steerable C_N network: equivariant actor, invariant critic / value.
    Equivariant,
    /// Plain CNN with about the same parameter count.
    Cnn,
}

// The task and finger model are the simulator's own types (same serde
// names), so a config needs no conversion to make an environment.
pub use equirl_sim::{FingerModel, ObsView, TaskKind};

// How each sampled transition is rotated: the data crate's type (same serde
// names), as its batch draw applies it.
pub use equirl_data::RotationKind;

/// The environment a run evaluates in; plain values that `sim`'s `EnvConfig` is built from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvSection {
    /// Task (default: `block_in_bowl`; the dataset's task should match).
    pub task: TaskKind,
    /// Observation side H in pixels, 8·2^s for s ≤ 4 (paper: 128).
    pub obs_size: usize,
    /// Rotation step scale in radians: dθ ∈ [−1, 1] maps to ±drot (paper text: π/8;
    /// the authors' code used π/4).
    pub drot: f64,
    /// Finger model (default: `dynamic`).
    pub finger_model: FingerModel,
    /// Time limit in steps; hitting it truncates (SPEC: 50).
    pub max_steps: usize,
    /// The camera (default `top-down`; `side`: the appendix's fixed RGB-D camera, 5-channel
    /// observations and nets, docs/side_view.md). Left out of the serialized config when
    /// top-down, so configs written before it read and hash as they did.
    #[serde(default, skip_serializing_if = "ObsView::is_top_down")]
    pub view: ObsView,
}

/// Which family of symmetry groups the equivariant networks use, with the
/// order N from `nets.group_order`: the rotations C_N (the paper) or the
/// rotations and mirrors D_N (the side-view / latent-symmetry experiment,
/// Wang et al. 2023, with D4).
///
/// A kind next to the existing `group_order` rather than one `"D4"`-style
/// key, so that every preset, config file and stored `config.json` written
/// before it (which all have `group_order` and no `group`) still reads, as
/// C_N, and `group_order` keeps meaning the number of rotations everywhere
/// it is used (the `cn` rotation augmentation and `expand_cn` draw from
/// C_N, which is D_N's rotation subgroup). The serialised form omits the
/// default, so the config JSON of a C_N run is byte-for-byte what it was.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GroupKind {
    /// C_N: rotations by multiples of 2π/N (default).
    #[default]
    Cyclic,
    /// D_N: those rotations and their compositions with the mirror x ↦ −x
    /// (e2cnn's `FlipRot2dOnR2(N)`, reflection axis π/2).
    Dihedral,
}

impl GroupKind {
    /// The lower-case name used in configs.
    pub fn name(self) -> &'static str {
        match self {
            GroupKind::Cyclic => "cyclic",
            GroupKind::Dihedral => "dihedral",
        }
    }

    fn is_cyclic(&self) -> bool {
        *self == GroupKind::Cyclic
    }
}

impl<'de> Deserialize<'de> for GroupKind {
    /// `cyclic` or `dihedral`; anything else is an error that says so, and
    /// for a group name such as `D4` also how to spell it here.
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        match text.as_str() {
            "cyclic" => Ok(GroupKind::Cyclic),
            "dihedral" => Ok(GroupKind::Dihedral),
            other => {
                let hint = match other.trim().parse::<equirl_nn::Group>() {
                    Ok(g) => format!(
                        " (the order is nets.group_order: {g} is nets.group = \"{}\" with \
                         nets.group_order = {}, or `equirl nets --group {g}`)",
                        if g.has_flips() { "dihedral" } else { "cyclic" },
                        g.rotation_order()
                    ),
                    Err(_) => String::new(),
                };
                Err(serde::de::Error::custom(format!(
                    "unknown group kind `{other}`, expected `cyclic` or `dihedral`{hint}"
                )))
            }
        }
    }
}

/// Network sizes and, per network, equivariant or CNN.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetsConfig {
    /// Width n of the encoder's last layers, in regular fields for the equivariant
    /// nets (paper: 64); a multiple of 8. The CNN widths scale with it (see `nets`).
    pub n_hidden: usize,
    /// Order N of the rotation group C_N (paper: 8); with `group =
    /// "dihedral"` the number of rotations of D_N (the latent-symmetry
    /// paper's D4: 4).
    pub group_order: usize,
    /// `cyclic` (C_N, the paper; the default when absent) or `dihedral`
    /// (D_N: the nets are also equivariant to mirrors, and an action's dθ
    /// changes sign under them). See [`GroupKind`].
    #[serde(default, skip_serializing_if = "GroupKind::is_cyclic")]
    pub group: GroupKind,
    /// Actor kind (paper's Equi-*: `equivariant`).
    pub actor: NetKind,
    /// Critic kind (paper's Equi-*: `equivariant`, i.e. invariant Q).
    pub critic: NetKind,
    /// IQL value-network kind (paper's Equi-IQL: `equivariant`, i.e. invariant V).
    pub value: NetKind,
    /// Width of the critic's Q heads (regular fields; the CNN head has twice
    /// as many neurons), n_hidden when absent (the paper). The Q head is the
    /// only place the action enters the critic, so its width bounds how
    /// sharply Q can peak at the data's actions, which is all a CQL actor
    /// learns from; on a 1 × 1 map it costs little next to the encoder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub critic_head_width: Option<usize>,
    /// Width n of the actor's encoder alone (a multiple of 8), n_hidden when
    /// absent (the paper). Imitating the demonstrations is the actor's job
    /// only, so at small n a wider actor buys the fit a wider network would
    /// at a fraction of its cost (the critic and value keep n_hidden).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actor_width: Option<usize>,
}

impl NetsConfig {
    /// The group the equivariant networks are built for: C_N or D_N with N =
    /// `group_order` (validated ≥ 1 by [`RunConfig::validate`]).
    pub fn group(&self) -> equirl_nn::Group {
        match self.group {
            GroupKind::Cyclic => equirl_nn::Group::Cyclic(self.group_order),
            GroupKind::Dihedral => equirl_nn::Group::Dihedral(self.group_order),
        }
    }
}

impl TrainConfig {
    /// The actor's learning rate (`actor_lr`, else `lr`).
    pub fn actor_lr(&self) -> f64 {
        self.actor_lr.unwrap_or(self.lr)
    }
}

/// Hyper-parameters shared by every algorithm (SPEC §4 "Shared").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Adam learning rate of actor, critic and value (paper: 1e-4).
    pub lr: f64,
    /// The actor's own Adam learning rate, `lr` when absent (the paper).
    /// Kumar et al.'s CQL trains the actor slower than the critic (1e-4 vs
    /// 3e-4): an actor that only follows ∂Q/∂a should not settle before the
    /// critic has learnt where Q is high.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actor_lr: Option<f64>,
    /// Discount γ (paper: 0.99).
    pub gamma: f64,
    /// Soft target-update rate τ, applied after every update (paper: 0.005).
    pub tau: f64,
    /// Transitions per gradient update (paper: 8).
    pub batch_size: usize,
    /// Gradient updates per run (paper: 100 000; 200–300 k for CNN-CQL).
    pub updates: u64,
    /// Record training scalars every this many updates (default: 100).
    pub log_every: u64,
    /// Write a checkpoint every this many updates (default: 1000, with each evaluation).
    pub checkpoint_every: u64,
    /// When the offline loop reads each update's losses back and checks them
    /// (default `auto`: every update on the CPU, at the log, evaluation and
    /// checkpoint boundaries on a GPU; docs/gpu.md). Left out of the
    /// serialized config when `auto`.
    #[serde(default, skip_serializing_if = "ReadbackMode::is_auto")]
    pub readback: ReadbackMode,
}

/// `train.readback`: when a training loop reads its updates' scalars back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReadbackMode {
    /// `checked` on the CPU, `deferred` on a GPU.
    #[default]
    Auto,
    /// Every update, before its optimizer steps (a refused update changes nothing).
    Checked,
    /// At the log, evaluation and checkpoint boundaries only (no update waits
    /// for the device; a non-finite loss is found at the next boundary).
    Deferred,
}

impl ReadbackMode {
    /// Whether this is the default, `auto`.
    pub fn is_auto(&self) -> bool {
        *self == ReadbackMode::Auto
    }
}

/// Batch augmentation (SPEC §4: on by default for every method).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AugmentConfig {
    /// Rotate every sampled transition (obs, next obs and (dx, dy) together) (paper: true).
    pub enabled: bool,
    /// Which rotations (paper: `so2`).
    pub rotation: RotationKind,
    /// Baseline variant: expand each batch N× by the C_N rotations (paper's baseline: N = 8;
    /// default: false).
    pub expand_cn: bool,
}

/// Periodic greedy evaluation in the simulator (SPEC §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Evaluate every this many updates (paper: 1000).
    pub every: u64,
    /// Greedy episodes per evaluation (paper: 100).
    pub episodes: usize,
    /// Episode i resets with seed `seed_base + i`, the same at every evaluation (default:
    /// 1 000 000, away from collection seeds).
    pub seed_base: u64,
    /// Parallel environments stepped with batched inference (default: 10).
    pub envs: usize,
}

/// Online training over the simulator's parallel environments (SAC / SACfD,
/// SPEC §4–5): the loop of `equirl collect suboptimal`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnlineConfig {
    /// Parallel training environments; one gradient update per vector step (paper: 5).
    pub envs: usize,
    /// Transitions per update (paper: 32).
    pub batch_size: usize,
    /// Expert episodes seeding the replay buffer, flagged expert for SACfD's BC term
    /// (paper: 100).
    pub expert_episodes: usize,
    /// Expert episode i resets with seed `expert_seed_base + i` (default: 2 000 000, away
    /// from evaluation and recording seeds).
    pub expert_seed_base: u64,
    /// Training episode k of a run resets with seed `train_seed_base + k` (default:
    /// 3 000 000, away from evaluation, expert and recording seeds).
    pub train_seed_base: u64,
    /// Replay-buffer capacity in transitions, the oldest (expert ones included) evicted
    /// first (default: 100 000).
    pub buffer_capacity: usize,
    /// Environment steps played with the policy before the first update (default: 0: the
    /// expert episodes already fill the buffer; the authors waited for 100 transitions).
    pub warmup_env_steps: u64,
    /// Greedy evaluation every this many environment steps (paper: 1000).
    pub eval_every: u64,
    /// Record the training scalars (means over the window) every this many
    /// environment steps (default: 100).
    pub log_every: u64,
    /// Environment steps after which a run that has not reached its return threshold
    /// gives up (default: 100 000).
    pub max_env_steps: u64,
}

/// Everything a training run needs, as resolved from a preset plus overrides.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Algorithm (the CLI's `--algo` sets it).
    pub algo: AlgoKind,
    /// Master seed: network initialisation, sampling noise, batch sampling (default: 0).
    pub seed: u64,
    /// Environment.
    pub env: EnvSection,
    /// Networks.
    pub nets: NetsConfig,
    /// Shared training hyper-parameters.
    pub train: TrainConfig,
    /// CQL hyper-parameters.
    pub cql: CqlConfig,
    /// IQL hyper-parameters.
    pub iql: IqlConfig,
    /// BC hyper-parameters.
    pub bc: BcConfig,
    /// SAC / SACfD hyper-parameters.
    pub sac: SacConfig,
    /// Online training (SAC / SACfD).
    pub online: OnlineConfig,
    /// Augmentation.
    pub augment: AugmentConfig,
    /// Evaluation.
    pub eval: EvalConfig,
}

/// Loads a preset (by name) or a TOML file (by path), applies `key=value`
/// overrides and validates the result.
///
/// `source` is taken as a path when it contains a path separator or ends in
/// `.toml`, otherwise as a preset name.
pub fn load_config(source: &str, overrides: &[String]) -> Result<RunConfig, ConfigError> {
    let (origin, text) = if source.contains(['/', '\\']) || source.ends_with(".toml") {
        let path = Path::new(source);
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.to_path_buf(),
            source: e,
        })?;
        (path.display().to_string(), text)
    } else {
        let text = preset_text(source)?;
        (format!("preset `{source}`"), text.to_string())
    };
    RunConfig::from_toml_str(&text, &origin)?.with_overrides(overrides)
}

/// The TOML text of an embedded preset.
pub fn preset_text(name: &str) -> Result<&'static str, ConfigError> {
    PRESETS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
        .ok_or_else(|| ConfigError::UnknownPreset {
            name: name.to_string(),
            known: PRESETS
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", "),
        })
}

impl RunConfig {
    /// How every update of this run draws its batch of `batch_size`
    /// transitions (the offline loop's `train.batch_size`, the online
    /// loop's `online.batch_size`), augmented as `[augment]` says.
    pub fn batch_draw(&self, batch_size: usize) -> equirl_data::BatchDraw {
        equirl_data::BatchDraw {
            seed: self.seed,
            batch_size,
            rotation: self.augment.enabled.then_some(self.augment.rotation),
            group_order: self.nets.group_order,
            expand_cn: self.augment.expand_cn,
        }
    }

    /// Parses and validates a complete TOML document; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: RunConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Returns a copy with `dotted.key=value` overrides applied, in order, then validated.
    ///
    /// The value is read as a TOML literal (`1e-4`, `true`, `"x"`); anything that
    /// is not a literal is taken as a bare string, so `nets.actor=cnn` works. Each key
    /// must exist in the schema and the value must have the field's type.
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Self, ConfigError> {
        if overrides.is_empty() {
            return Ok(self.clone());
        }
        let mut root = toml::Value::try_from(self).map_err(|e| ConfigError::Parse {
            origin: "resolved config".into(),
            message: e.to_string(),
        })?;
        let mut cfg = self.clone();
        for text in overrides {
            let (key, raw) = text
                .split_once('=')
                .map(|(k, v)| (k.trim(), v.trim()))
                .filter(|(k, _)| !k.is_empty())
                .ok_or_else(|| ConfigError::OverrideSyntax { text: text.clone() })?;
            let reject = |message: String| ConfigError::Override {
                key: key.to_string(),
                value: raw.to_string(),
                message,
            };
            let value = parse_literal(raw);
            set_dotted(&mut root, key, value).map_err(reject)?;
            cfg = root
                .clone()
                .try_into()
                .map_err(|e: toml::de::Error| reject(e.message().trim().to_string()))?;
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks the ranges the schema's types cannot express (and bounds that
    /// refuse sizes no run could allocate: see [`MAX_BATCH_SIZE`]).
    pub fn validate(&self) -> Result<(), ConfigError> {
        fn check(
            ok: bool,
            key: &'static str,
            value: impl std::fmt::Display,
            expected: &str,
        ) -> Result<(), ConfigError> {
            if ok {
                Ok(())
            } else {
                Err(ConfigError::Invalid {
                    key,
                    value: value.to_string(),
                    expected: expected.to_string(),
                })
            }
        }
        if let Some(w) = self.nets.critic_head_width {
            check(
                w >= 1,
                "nets.critic_head_width",
                w,
                "at least 1 (or absent: n_hidden)",
            )?;
        }
        let h = self.env.obs_size;
        check(
            crate::nets::pooled_stages(h).is_some(),
            "env.obs_size",
            h,
            "8·2^s pixels with s ≤ 4 (8, 16, 32, 64 or 128)",
        )?;
        check(
            self.env.drot > 0.0 && self.env.drot.is_finite(),
            "env.drot",
            self.env.drot,
            "a positive angle in radians",
        )?;
        check(
            self.env.max_steps > 0,
            "env.max_steps",
            self.env.max_steps,
            "at least 1",
        )?;
        let n = self.nets.n_hidden;
        check(
            n >= 8 && n.is_multiple_of(8),
            "nets.n_hidden",
            n,
            "a positive multiple of 8",
        )?;
        if let Some(w) = self.nets.actor_width {
            check(
                w >= 8 && w.is_multiple_of(8),
                "nets.actor_width",
                w,
                "a positive multiple of 8 (or absent: n_hidden)",
            )?;
        }
        check(
            self.nets.group_order >= 1,
            "nets.group_order",
            self.nets.group_order,
            "at least 1",
        )?;
        let t = &self.train;
        check(
            t.lr > 0.0 && t.lr.is_finite(),
            "train.lr",
            t.lr,
            "a positive number",
        )?;
        if let Some(lr) = t.actor_lr {
            check(
                lr > 0.0 && lr.is_finite(),
                "train.actor_lr",
                lr,
                "a positive number (or absent: train.lr)",
            )?;
        }
        check(
            (0.0..1.0).contains(&t.gamma),
            "train.gamma",
            t.gamma,
            "0 ≤ γ < 1",
        )?;
        check(t.tau > 0.0 && t.tau <= 1.0, "train.tau", t.tau, "0 < τ ≤ 1")?;
        check(
            (1..=MAX_BATCH_SIZE).contains(&t.batch_size),
            "train.batch_size",
            t.batch_size,
            &format!("1 to {MAX_BATCH_SIZE}"),
        )?;
        // A side image rotated about its centre is not the image of a rotated scene, so
        // the rotation augmentation would teach the networks a symmetry that is not there.
        let side = self.env.view == ObsView::Side;
        check(
            !(side && self.augment.enabled),
            "augment.enabled",
            self.augment.enabled,
            "false with env.view = side: SO(2) rotation of a side-view image is not a symmetry \
             of the scene (docs/side_view.md)",
        )?;
        check(
            !(side && self.augment.expand_cn),
            "augment.expand_cn",
            self.augment.expand_cn,
            "false with env.view = side: C_N rotations of a side-view image are not symmetries \
             of the scene (docs/side_view.md)",
        )?;
        check(
            t.log_every >= 1,
            "train.log_every",
            t.log_every,
            "at least 1",
        )?;
        check(
            t.checkpoint_every >= 1,
            "train.checkpoint_every",
            t.checkpoint_every,
            "at least 1",
        )?;
        check(
            self.eval.every >= 1,
            "eval.every",
            self.eval.every,
            "at least 1",
        )?;
        check(
            (1..=MAX_EVAL_EPISODES).contains(&self.eval.episodes),
            "eval.episodes",
            self.eval.episodes,
            &format!("1 to {MAX_EVAL_EPISODES}"),
        )?;
        check(
            (1..=MAX_ENVS).contains(&self.eval.envs),
            "eval.envs",
            self.eval.envs,
            &format!("1 to {MAX_ENVS}"),
        )?;
        let o = &self.online;
        check(
            (1..=MAX_ENVS).contains(&o.envs),
            "online.envs",
            o.envs,
            &format!("1 to {MAX_ENVS}"),
        )?;
        check(
            (1..=MAX_BATCH_SIZE).contains(&o.batch_size),
            "online.batch_size",
            o.batch_size,
            &format!("1 to {MAX_BATCH_SIZE}"),
        )?;
        check(
            o.buffer_capacity >= o.batch_size,
            "online.buffer_capacity",
            o.buffer_capacity,
            "at least online.batch_size transitions",
        )?;
        check(
            o.eval_every >= 1,
            "online.eval_every",
            o.eval_every,
            "at least 1 environment step",
        )?;
        check(
            o.log_every >= 1,
            "online.log_every",
            o.log_every,
            "at least 1 environment step",
        )?;
        check(
            o.max_env_steps >= 1,
            "online.max_env_steps",
            o.max_env_steps,
            "at least 1 environment step",
        )?;
        self.cql.validate()?;
        self.iql.validate()?;
        self.sac.validate()?;
        Ok(())
    }

    /// The resolved configuration as pretty JSON (stored next to every checkpoint).
    pub fn to_json(&self) -> Result<String, ConfigError> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    /// Parses a configuration written by [`to_json`](Self::to_json).
    pub fn from_json(text: &str) -> Result<Self, ConfigError> {
        let cfg: RunConfig = serde_json::from_str(text)?;
        cfg.validate()?;
        Ok(cfg)
    }
}

/// Reads an override value as a TOML literal, falling back to a bare string.
fn parse_literal(raw: &str) -> toml::Value {
    #[derive(Deserialize)]
    struct Wrapper {
        v: toml::Value,
    }
    toml::from_str::<Wrapper>(&format!("v = {raw}"))
        .map(|w| w.v)
        .unwrap_or_else(|_| toml::Value::String(raw.to_string()))
}

/// Sets `root[a][b]...[z] = value`; every section on the way must already exist,
/// so a misspelt section is reported here and a misspelt leaf by the schema.
fn set_dotted(root: &mut toml::Value, key: &str, value: toml::Value) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    let (leaf, sections) = parts.split_last().expect("split yields at least one part");
    let mut node = root;
    let mut walked = String::new();
    for part in sections {
        let table = node
            .as_table_mut()
            .ok_or_else(|| format!("`{walked}` is a value, not a section"))?;
        if !walked.is_empty() {
            walked.push('.');
        }
        walked.push_str(part);
        node = table
            .get_mut(*part)
            .ok_or_else(|| format!("unknown section `{walked}`"))?;
    }
    let table = node
        .as_table_mut()
        .ok_or_else(|| format!("`{walked}` is a value, not a section"))?;
    if let Some(old) = table.get(*leaf)
        && old.is_table()
    {
        return Err(format!("`{key}` is a section; set one of its keys instead"));
    }
    table.insert((*leaf).to_string(), value);
    Ok(())
}

/// The serde (snake_case) name of a unit enum value, as configs and
/// summaries spell it.
pub fn name_of<T: Serialize>(value: &T) -> String {
    serde_json::to_value(value)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::NetShape;

    #[test]
    fn every_preset_parses_and_round_trips_through_json() {
        for (name, _) in PRESETS {
            let cfg = load_config(name, &[]).unwrap_or_else(|e| panic!("{name}: {e}"));
            let back = RunConfig::from_json(&cfg.to_json().unwrap()).unwrap();
            assert_eq!(cfg, back, "{name}");
        }
    }

    #[test]
    fn paper_preset_has_the_paper_numbers() {
        let c = load_config("paper", &[]).unwrap();
        assert_eq!(c.env.obs_size, 128);
        assert_eq!(c.nets.n_hidden, 64);
        assert_eq!(c.nets.group_order, 8);
        assert_eq!(c.train.batch_size, 8);
        assert_eq!(c.train.lr, 1e-4);
        assert_eq!(c.train.gamma, 0.99);
        assert_eq!(c.train.tau, 0.005);
        assert_eq!(c.train.updates, 100_000);
        assert_eq!(c.cql.alpha_init, 0.01);
        assert_eq!(c.cql.alpha_lr, 1e-3);
        assert_eq!(c.cql.target_entropy, -5.0);
        assert_eq!((c.cql.n_random, c.cql.n_policy), (10, 10));
        assert_eq!((c.cql.weight, c.cql.temperature), (1.0, 1.0));
        assert!(!c.cql.lagrange);
        assert_eq!((c.iql.expectile, c.iql.beta), (0.8, 0.5));
        assert!(c.iql.clip_weights);
        assert_eq!((c.iql.weight_clip, c.iql.log_std_init), (100.0, -1.0));
        assert!(c.augment.enabled && !c.augment.expand_cn);
        assert_eq!((c.eval.every, c.eval.episodes), (1000, 100));
        assert!((c.env.drot - std::f64::consts::FRAC_PI_8).abs() < 1e-12);
        assert_eq!(c.env.max_steps, 50);
        assert_eq!(c.nets.actor, NetKind::Equivariant);
        // SAC / SACfD and the online loop (SPEC §4).
        assert_eq!(
            (c.sac.alpha_init, c.sac.alpha_lr, c.sac.target_entropy),
            (0.01, 1e-3, -5.0)
        );
        assert_eq!(c.sac.bc_weight, 1.0);
        assert_eq!((c.online.envs, c.online.batch_size), (5, 32));
        assert_eq!(c.online.expert_episodes, 100);
        assert_eq!(c.online.eval_every, 1000);
    }

    #[test]
    fn overrides_are_typed_by_the_schema() {
        let c = load_config(
            "tiny",
            &[
                "train.lr=3e-4".into(),
                "algo=cql".into(),
                "nets.critic=cnn".into(),
                "iql.clip_weights=false".into(),
                "cql.lagrange=true".into(),
                "seed=42".into(),
                "train.gamma = 0.9".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.train.lr, 3e-4);
        assert_eq!(c.algo, AlgoKind::Cql);
        assert_eq!(c.nets.critic, NetKind::Cnn);
        assert!(!c.iql.clip_weights);
        assert!(c.cql.lagrange);
        assert_eq!(c.seed, 42);
        assert_eq!(c.train.gamma, 0.9);
    }

    fn override_error(text: &str) -> String {
        load_config("tiny", &[text.to_string()])
            .expect_err(text)
            .to_string()
    }

    #[test]
    fn bad_overrides_are_clear_errors() {
        let e = override_error("train.lrr=1");
        assert!(e.contains("train.lrr") && e.contains("lrr"), "{e}");
        let e = override_error("trian.lr=1");
        assert!(e.contains("unknown section `trian`"), "{e}");
        let e = override_error("seed=abc");
        assert!(e.contains("seed=abc") && e.contains("u64"), "{e}");
        let e = override_error("nets.actor=mlp");
        assert!(e.contains("mlp") && e.contains("equivariant"), "{e}");
        let e = override_error("train=1");
        assert!(e.contains("is a section"), "{e}");
        let e = override_error("no_equals_sign");
        assert!(e.contains("dotted.key=value"), "{e}");
        let e = override_error("train.gamma=1.5");
        assert!(e.contains("train.gamma") && e.contains("γ < 1"), "{e}");
        let e = override_error("env.obs_size=100");
        assert!(e.contains("env.obs_size") && e.contains("100"), "{e}");
        let e = override_error("train.actor_lr=0");
        assert!(
            e.contains("train.actor_lr") && e.contains("positive"),
            "{e}"
        );
        let e = override_error("nets.actor_width=12");
        assert!(
            e.contains("nets.actor_width") && e.contains("multiple of 8"),
            "{e}"
        );
    }

    /// The actor's own width and lr default to the shared ones (the paper
    /// preset sets neither) and override them (the cpu preset's actor is 16).
    #[test]
    fn the_actor_width_and_lr_default_to_the_shared_ones() {
        let c = load_config("paper", &[]).unwrap();
        assert_eq!(c.train.actor_lr(), c.train.lr);
        assert_eq!(NetShape::new(128, &c.nets).actor_width, c.nets.n_hidden);
        let c = load_config("cpu", &["train.actor_lr=1e-4".into()]).unwrap();
        assert_eq!(c.train.actor_lr(), 1e-4);
        let shape = NetShape::new(32, &c.nets);
        assert_eq!((shape.actor().n_hidden, shape.n_hidden), (16, 8));
        let c = load_config("cpu", &["nets.actor_width=8".into()]).unwrap();
        assert_eq!(NetShape::new(32, &c.nets).actor().n_hidden, 8);
    }

    /// `nets.group` is optional: presets, config files and stored
    /// config.json files written before it read as C_N, and the JSON of a
    /// C_N run does not mention it (byte for byte what it was); `dihedral`
    /// round-trips; anything else is an error, which for a group name says
    /// how to spell it.
    #[test]
    fn the_group_kind_defaults_to_cyclic_and_round_trips() {
        use equirl_nn::Group;
        let c = load_config("paper", &[]).unwrap();
        assert_eq!(c.nets.group, GroupKind::Cyclic);
        assert_eq!(c.nets.group(), Group::Cyclic(8));
        let json = c.to_json().unwrap();
        assert!(!json.contains("\"group\""), "{json}");
        assert_eq!(RunConfig::from_json(&json).unwrap(), c);
        let d4 = load_config(
            "paper",
            &["nets.group=dihedral".into(), "nets.group_order=4".into()],
        )
        .unwrap();
        assert_eq!(d4.nets.group(), Group::Dihedral(4));
        assert_eq!(NetShape::of_run(&d4).group, Group::Dihedral(4));
        let json = d4.to_json().unwrap();
        assert!(json.contains("\"group\": \"dihedral\""), "{json}");
        assert_eq!(RunConfig::from_json(&json).unwrap(), d4);
        let e = override_error("nets.group=D4");
        assert!(
            e.contains("`D4`")
                && e.contains("`cyclic` or `dihedral`")
                && e.contains("nets.group_order = 4"),
            "{e}"
        );
        let e = override_error("nets.group=mirror");
        assert!(
            e.contains("`mirror`") && e.contains("`cyclic` or `dihedral`"),
            "{e}"
        );
        assert!(!e.contains("group_order ="), "{e}");
    }

    #[test]
    fn unknown_key_in_a_file_names_the_key_and_the_file() {
        let dir = std::env::temp_dir().join(format!("equirl-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.toml");
        let text = preset_text("tiny")
            .unwrap()
            .replace("[train]\n", "[train]\nlearning_rate = 1.0\n");
        std::fs::write(&path, text).unwrap();
        let e = load_config(path.to_str().unwrap(), &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("learning_rate") && e.contains("bad.toml"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
        let e = load_config("huge", &[]).unwrap_err().to_string();
        assert!(e.contains("huge") && e.contains("paper"), "{e}");
    }
}
