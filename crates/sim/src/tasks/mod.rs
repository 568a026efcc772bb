//! The three tasks: their objects, reset distributions and success tests.
//!
//! Each task module owns its geometry constants, `sample` (the reset distribution, drawing
//! from the environment's generator), `build` (inserting bodies into a [`Scene`] in a fixed
//! order) and its success test.

pub mod bowl;
pub mod drawer;
pub mod stacking;

use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::gripper::Gripper;
use crate::layout::ObjectPose;
use crate::scene::Scene;

/// Edge of a cube (m).
pub const CUBE_SIZE: f32 = 0.05;
/// Mass of a cube (kg).
pub const CUBE_MASS: f32 = 0.1;
/// Contact distance under which two bodies count as touching for the success tests (m).
pub const TOUCH_TOLERANCE: f32 = 0.001;

/// Workspace bounds (m): `[[x_lo, x_hi], [y_lo, y_hi], [z_lo, z_hi]]`; gripper targets are
/// clipped to it.
pub const WORKSPACE: [[f32; 2]; 3] = [[0.30, 0.60], [-0.15, 0.15], [0.01, 0.25]];
/// Centre of the workspace in xy (m).
pub const WORKSPACE_CENTRE: [f32; 2] = [0.45, 0.0];
/// Gripper position at reset (m); it starts at yaw 0, open.
pub const GRIPPER_START: [f32; 3] = [0.45, 0.0, 0.20];

/// One of the three tasks of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// Pull a drawer out of a cabinet by its handle.
    DrawerOpening,
    /// Put a cube into a bowl.
    BlockInBowl,
    /// Put one cube on top of another.
    BlockStacking,
}

impl TaskKind {
    /// All tasks, in the paper's order.
    pub const ALL: [TaskKind; 3] = [Self::DrawerOpening, Self::BlockInBowl, Self::BlockStacking];

    /// The snake_case name (as used on the command line and in file names).
    pub fn name(self) -> &'static str {
        match self {
            Self::DrawerOpening => "drawer_opening",
            Self::BlockInBowl => "block_in_bowl",
            Self::BlockStacking => "block_stacking",
        }
    }

    /// Number of objects in a [`crate::SceneLayout`] of this task.
    pub fn num_objects(self) -> usize {
        match self {
            Self::DrawerOpening => 1,
            Self::BlockInBowl | Self::BlockStacking => 2,
        }
    }
}

impl std::fmt::Display for TaskKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for TaskKind {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| SimError::UnknownTask {
                name: s.to_owned(),
                valid: Self::ALL.map(TaskKind::name).join(", "),
            })
    }
}

/// Draws a reset layout's object poses and drawer extension for `task`.
pub fn sample(task: TaskKind, rng: &mut ChaCha8Rng) -> (Vec<ObjectPose>, f32) {
    match task {
        TaskKind::DrawerOpening => (vec![drawer::sample(rng)], 0.0),
        TaskKind::BlockInBowl => (bowl::sample(rng).to_vec(), 0.0),
        TaskKind::BlockStacking => (stacking::sample(rng).to_vec(), 0.0),
    }
}

/// The handles of a task's bodies in a [`Scene`].
#[derive(Debug, Clone)]
pub enum TaskObjects {
    /// Drawer opening.
    Drawer(drawer::Drawer),
    /// Block in bowl: the cube and the bowl.
    Bowl {
        /// The cube.
        cube: RigidBodyHandle,
        /// The bowl.
        bowl: RigidBodyHandle,
    },
    /// Block stacking: the two cubes.
    Stacking {
        /// Cube A and cube B.
        cubes: [RigidBodyHandle; 2],
    },
}

impl TaskObjects {
    /// Inserts the task's bodies at `objects` (validated layout order) into `scene`.
    pub fn build(
        task: TaskKind,
        scene: &mut Scene,
        objects: &[ObjectPose],
        extension: f32,
    ) -> Self {
        match task {
            TaskKind::DrawerOpening => Self::Drawer(drawer::build(scene, &objects[0], extension)),
            TaskKind::BlockInBowl => {
                let cube = insert_cube(scene, &objects[0]);
                let bowl = bowl::build(scene, &objects[1]);
                Self::Bowl { cube, bowl }
            }
            TaskKind::BlockStacking => Self::Stacking {
                cubes: [
                    insert_cube(scene, &objects[0]),
                    insert_cube(scene, &objects[1]),
                ],
            },
        }
    }

    /// Bodies the gripper can pick up (the holding flag looks only at these).
    pub fn graspable(&self) -> Vec<RigidBodyHandle> {
        match self {
            Self::Drawer(_) => Vec::new(),
            Self::Bowl { cube, bowl } => vec![*cube, *bowl],
            Self::Stacking { cubes } => cubes.to_vec(),
        }
    }

    /// Current object poses in layout order, and the drawer extension.
    pub fn poses(&self, scene: &Scene) -> (Vec<ObjectPose>, f32) {
        match self {
            Self::Drawer(d) => (
                vec![body_pose(scene, d.cabinet)],
                d.extension(scene).clamp(0.0, drawer::MAX_EXTENSION),
            ),
            Self::Bowl { cube, bowl } => {
                (vec![body_pose(scene, *cube), body_pose(scene, *bowl)], 0.0)
            }
            Self::Stacking { cubes } => (cubes.iter().map(|&c| body_pose(scene, c)).collect(), 0.0),
        }
    }

    /// The task's success test on the current state. Block stacking's test, once true, lets
    /// the scene settle and must hold again (a stack that topples is no success).
    pub fn success(&self, scene: &mut Scene, gripper: &mut Gripper, settle_substeps: u32) -> bool {
        match self {
            Self::Drawer(d) => d.extension(scene) > drawer::SUCCESS_EXTENSION,
            Self::Bowl { cube, bowl } => bowl::success(scene, *cube, *bowl),
            Self::Stacking { cubes } => {
                let graspable = self.graspable();
                if !stacking::success(scene, gripper, *cubes, &graspable) {
                    return false;
                }
                gripper.actuate(
                    scene,
                    gripper.commanded_ratio(),
                    settle_substeps,
                    &graspable,
                );
                stacking::success(scene, gripper, *cubes, &graspable)
            }
        }
    }
}

/// The pose of a body as a layout entry.
pub fn body_pose(scene: &Scene, body: RigidBodyHandle) -> ObjectPose {
    let p = scene.world.bodies[body].position();
    ObjectPose {
        position: p.translation.into(),
        rotation: p.rotation.to_array(),
    }
}

/// Converts a layout pose to a rapier pose.
pub fn to_pose(o: &ObjectPose) -> Pose {
    Pose::from_parts(
        Vector::from(o.position),
        Rotation::from_array(o.rotation).normalize(),
    )
}

/// Inserts a dynamic 5 cm, 0.1 kg cube at `pose`.
pub fn insert_cube(scene: &mut Scene, pose: &ObjectPose) -> RigidBodyHandle {
    let h = 0.5 * CUBE_SIZE;
    let body = scene.world.insert_body(
        RigidBodyBuilder::dynamic()
            .pose(to_pose(pose))
            .can_sleep(false),
    );
    scene.world.insert_collider(
        ColliderBuilder::cuboid(h, h, h)
            .mass(CUBE_MASS)
            .friction(1.0)
            .collision_groups(crate::scene::interaction(crate::scene::groups::OBJECT)),
        Some(body),
    );
    body
}

/// Whether a body's z axis is within `max_tilt` (rad) of the world's.
pub fn is_upright(scene: &Scene, body: RigidBodyHandle, max_tilt: f32) -> bool {
    let up = scene.world.bodies[body].rotation() * Vector::Z;
    up.z >= max_tilt.cos()
}

/// Uniform sample in the workspace shrunk by `padding / 2` on every side, as the reference
/// benchmark draws object positions.
pub fn sample_xy(rng: &mut ChaCha8Rng, padding: f32) -> [f32; 2] {
    use rand::RngExt;
    let [[x0, x1], [y0, y1], _] = WORKSPACE;
    let x = x0 + 0.5 * padding + (x1 - x0 - padding) * rng.random::<f32>();
    let y = y0 + 0.5 * padding + (y1 - y0 - padding) * rng.random::<f32>();
    [x, y]
}

/// Draws positions one after the other, each at least `min_distance[i]` (m) from those
/// before it and inside its padded workspace; restarts from scratch after 100 failed draws
/// of one position, as the reference benchmark does.
pub fn sample_separated(
    rng: &mut ChaCha8Rng,
    paddings: &[f32],
    min_distance: &[f32],
) -> Vec<[f32; 2]> {
    'restart: loop {
        let mut out: Vec<[f32; 2]> = Vec::with_capacity(paddings.len());
        for (i, &pad) in paddings.iter().enumerate() {
            let mut placed = false;
            for _ in 0..100 {
                let p = sample_xy(rng, pad);
                if out.iter().all(|q| {
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt() > min_distance[i]
                }) {
                    out.push(p);
                    placed = true;
                    break;
                }
            }
            if !placed {
                continue 'restart;
            }
        }
        return out;
    }
}
