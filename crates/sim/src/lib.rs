//! equirl-sim: the three tabletop tasks of *Equivariant Offline RL* (drawer opening, block
//! in bowl, block stacking) as a fast, deterministic rapier3d simulator with the reference
//! benchmark's observation and action interface.
//!
//! The bottom of the workspace: depends on no other equirl crate.
//!
//! # What downstream crates use
//! - [`TaskKind`]: `FromStr` (the error lists the valid names) and `Display` (snake_case).
//! - [`EnvConfig`]: serde, `deny_unknown_fields`, defaults = the paper (H 128, drot π/8,
//!   50 steps, dynamic fingers); [`EnvConfig::validate`] rejects H < 24 and other bad values.
//! - [`Env`]: Gymnasium-style `reset(seed) -> (Observation, Info)`,
//!   `step(&Action) -> Result<Step, SimError>`; [`Step`] keeps `terminated` (success) and
//!   `truncated` (time limit) apart; [`Info`] is typed.
//! - [`Action`]: network space `[-1, 1]^5` = (p, dx, dy, dz, dθ); NaN/∞ is an error, finite
//!   out-of-range values are clamped. [`Observation`]: `size`, `depth` (H·H, row-major,
//!   metres) and `holding`; [`Observation::to_channels`] gives the `2 × H × H` layout of
//!   docs/conventions.md, [`Observation::depth_u8`] / [`render::encode_depth`] the reference
//!   8-bit encoding (u8 = clip(depth, 0, 0.32) · 255 / 0.4).
//! - [`ObsView`]: `EnvConfig::view`, `"top-down"` (default, the above) or `"side"`, the
//!   appendix's fixed RGB-D camera ([`side_view`], docs/side_view.md): then
//!   `Observation::rgb` is `Some` (3·H·H, channel-major, in [0, 1]), `depth` is the distance
//!   along the optical axis (m) and [`Observation::write_channels`] writes
//!   [`Observation::channels`] = 5 planes: R, G, B, depth, holding.
//!   [`Observation::crop`] / [`Observation::centre_crop`] cut windows of any observation.
//! - [`ExpertPlanner`]: `planner.act(&env) -> Action` (or [`ExpertPlanner::act_on`] with a
//!   [`SceneLayout`]); [`RandomPolicy`] for uniform random actions.
//! - [`VecEnv`]: N envs on a thread pool, `reset(base_seed)`, `step(&[Action]) -> VecStep`
//!   with SAME_STEP auto-reset (`final_obs` / `final_info`); [`run_episodes`] plays exactly
//!   one episode per seed (episode `i` is reset with `seeds[i]` whatever slot plays it),
//!   returns them in seed order and takes a batched policy callback and a progress callback;
//!   [`expert_policy`] is the expert as such a callback.
//! - [`SceneLayout`]: `env.layout()`, `layout.rotated_about_gripper(theta)`,
//!   `env.reset_to(&layout)` — the same scene rotated about the gripper's vertical axis; a
//!   quarter turn rotates the observation as `numpy.rot90` does: the same pixels painted and
//!   covered by each object, depths equal up to rounding (< 0.2 mm, on tilted surfaces).
//!   `reset_to` accepts any layout `env.layout()` returns (rounding slack
//!   [`layout::LAYOUT_TOLERANCE`] on the drawer extension and the opening is clamped).
//! - [`render`]: the heightmap rasteriser and [`side_view`] the side-view renderer, usable on
//!   any [`scene::Scene`]; [`raycast`] their ray-cast oracles; [`mod@bench`]: the speed
//!   figures printed by `equirl bench sim`.
//!
//! # Cost
//! An env step is 16 physics sub-steps of 1/240 s (10 moving the palm, 6 for the fingers),
//! each solved in 2 internal iterations, plus one 128 px render: about 1.9·10⁶ instructions
//! with dynamic fingers on every task, i.e. a few thousand steps per second per core
//! (`equirl bench sim`).
//!
//! # Frames
//! World: Z up, metres; the gripper position is its grasp point (between the finger pads),
//! starting at (0.45, 0, 0.2), yaw 0 (fingers closing along world y), open. The camera plane
//! is 0.12 m above the grasp point; the image covers 0.45 m, x to the right, y up.
//!
//! # Example
//! ```
//! use equirl_sim::{Env, EnvConfig, ExpertPlanner, TaskKind};
//! let mut env = Env::new(EnvConfig { obs_size: 32, ..EnvConfig::for_task(TaskKind::BlockInBowl) })?;
//! let mut expert = ExpertPlanner::for_env(&env);
//! let (_obs, _info) = env.reset(Some(0));
//! let mut steps = 0;
//! loop {
//!     let step = env.step(&expert.act(&env))?;
//!     steps += 1;
//!     if step.terminated || step.truncated {
//!         assert!(step.terminated, "the expert should succeed");
//!         break;
//!     }
//! }
//! assert!(steps < 50);
//! # Ok::<(), equirl_sim::SimError>(())
//! ```

#![warn(missing_docs)]

pub mod bench;
pub mod env;
pub mod error;
pub mod gripper;
pub mod layout;
pub mod limits;
pub mod planners;
pub mod raycast;
pub mod render;
pub mod scene;
pub mod side_view;
pub mod spaces;
pub mod tasks;
pub mod vector;

pub use env::{Env, EnvConfig, Info, Step};
pub use error::SimError;
pub use gripper::{FingerModel, GripperState};
pub use layout::{ObjectPose, SceneLayout};
pub use planners::{ExpertPlanner, RandomPolicy};
pub use spaces::{Action, ObsView, Observation};
pub use tasks::TaskKind;
pub use vector::{
    Episode, PolicyInput, VecEnv, VecStep, expert_policy, run_episodes, stack_observations,
};
