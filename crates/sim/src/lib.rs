//! equirl-sim: the three tabletop tasks of *Equivariant Offline RL* on rapier3d.
//! (Crate docs are completed below.)

pub mod env;
pub mod error;
pub mod gripper;
pub mod layout;
pub mod planners;
pub mod raycast;
pub mod render;
pub mod scene;
pub mod spaces;
pub mod tasks;

pub use env::{Env, EnvConfig, Info, Step};
pub use error::SimError;
pub use gripper::{FingerModel, GripperState};
pub use layout::{ObjectPose, SceneLayout};
pub use planners::{ExpertPlanner, RandomPolicy};
pub use spaces::{Action, Observation};
pub use tasks::TaskKind;
