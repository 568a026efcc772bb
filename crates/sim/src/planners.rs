//! Scripted expert planners for the three tasks, after the reference benchmark's close-loop
//! planners: each moves toward a waypoint with every step's Δ clipped to ±0.05 m per axis
//! and ±drot, and switches to the next waypoint once the remaining Δ fits in one step.
//!
//! A planner reads the scene through [`SceneLayout`] (privileged state) and keeps its stage
//! between calls; it restarts whenever it sees episode step 0.

use std::f32::consts::{FRAC_PI_2, FRAC_PI_4, PI};

use rand::RngExt;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::gripper::wrap_angle;
use crate::layout::SceneLayout;
use crate::spaces::{Action, DPOS};
use crate::tasks::{TaskKind, drawer};
use crate::{Env, ObjectPose};

const OPEN: f32 = 1.0;
const CLOSED: f32 = 0.0;
/// Hover height above a grasp or place point (m).
const HOVER: f32 = 0.1;
/// Release height of the carried cube's centre above the lower cube's centre (m), 1.2 cube sizes.
const PLACE_HEIGHT: f32 = 1.2 * crate::tasks::CUBE_SIZE;

/// A waypoint: where to go, which yaw, the opening while moving and on arrival.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Grasp-point target (m).
    pub position: [f32; 3],
    /// Target yaw (rad).
    pub yaw: f32,
    /// Opening commanded while moving (`None`: keep closed if holding, else open).
    pub moving: Option<f32>,
    /// Opening commanded by the step that arrives.
    pub arrival: f32,
}

/// The expert for one task.
#[derive(Debug, Clone)]
pub struct ExpertPlanner {
    task: TaskKind,
    drot: f32,
    stage: u8,
    target: Option<Waypoint>,
    /// Block in bowl fixes its waypoints (and yaw) when it starts a pick.
    bowl_plan: Option<[Waypoint; 4]>,
}

impl ExpertPlanner {
    /// A planner for `task` turning at most `drot` rad per step (use the env's drot).
    pub fn new(task: TaskKind, drot: f32) -> Self {
        Self {
            task,
            drot,
            stage: 0,
            target: None,
            bowl_plan: None,
        }
    }

    /// A planner matching `env`'s task and drot.
    pub fn for_env(env: &Env) -> Self {
        Self::new(env.config().task, env.config().drot)
    }

    /// Forgets the plan (the next call starts from the first waypoint).
    pub fn reset(&mut self) {
        self.stage = 0;
        self.target = None;
        self.bowl_plan = None;
    }

    /// The waypoint being approached, if any.
    pub fn target(&self) -> Option<Waypoint> {
        self.target
    }

    /// The expert action in `env`'s current state.
    pub fn act(&mut self, env: &Env) -> Action {
        self.act_on(&env.layout(), env.holding(), env.episode_step())
    }

    /// The expert action for a scene given as a layout, the holding flag and the episode step.
    pub fn act_on(&mut self, layout: &SceneLayout, holding: bool, episode_step: u32) -> Action {
        if episode_step == 0 {
            self.reset();
        }
        let target = match self.target {
            Some(t) => t,
            None => {
                let t = self.next_waypoint(layout);
                self.target = Some(t);
                t
            }
        };
        let g = &layout.gripper;
        let delta: [f32; 3] = std::array::from_fn(|i| target.position[i] - g.position[i]);
        let dyaw = wrap_angle(target.yaw - g.yaw);
        let arrives = delta.iter().all(|d| d.abs() < DPOS) && dyaw.abs() < self.drot;
        let opening = if arrives {
            self.target = None;
            target.arrival
        } else {
            target.moving.unwrap_or(if holding { CLOSED } else { OPEN })
        };
        let clipped = delta.map(|d| d.clamp(-DPOS, DPOS));
        Action::encode(
            opening,
            clipped,
            dyaw.clamp(-self.drot, self.drot),
            self.drot,
        )
    }

    fn next_waypoint(&mut self, layout: &SceneLayout) -> Waypoint {
        match self.task {
            TaskKind::DrawerOpening => self.drawer_waypoint(layout),
            TaskKind::BlockInBowl => self.bowl_waypoint(layout),
            TaskKind::BlockStacking => self.stacking_waypoint(layout),
        }
    }

    /// Hover above the handle → the handle (2 cm toward the cabinet, 2 cm down) → pull 0.2 m
    /// along the drawer axis; closed throughout; yaw = drawer yaw + π/2 wrapped to ±π/2.
    fn drawer_waypoint(&mut self, layout: &SceneLayout) -> Waypoint {
        let cabinet = &layout.objects[0];
        let yaw = cabinet.yaw();
        let (s, c) = yaw.sin_cos();
        let h = drawer::handle_world(cabinet, layout.drawer_extension);
        let grasp = [h[0] + 0.02 * c, h[1] + 0.02 * s, h[2] - 0.02];
        let mut grip_yaw = yaw + FRAC_PI_2;
        while grip_yaw > FRAC_PI_2 {
            grip_yaw -= PI;
        }
        while grip_yaw < -FRAC_PI_2 {
            grip_yaw += PI;
        }
        let position = match self.stage {
            0 => [grasp[0], grasp[1], grasp[2] + HOVER],
            1 => grasp,
            _ => [grasp[0] - 0.2 * c, grasp[1] - 0.2 * s, grasp[2]],
        };
        self.stage = (self.stage + 1) % 3;
        Waypoint {
            position,
            yaw: grip_yaw,
            moving: Some(CLOSED),
            arrival: CLOSED,
        }
    }

    /// Above the cube (+0.1 m, open) → the cube (close on arrival) → lift (+0.1 m) → above
    /// the bowl (+0.1 m, open on arrival); the cube's yaw throughout, as the reference does.
    fn bowl_waypoint(&mut self, layout: &SceneLayout) -> Waypoint {
        if self.stage == 0 {
            let cube = &layout.objects[0];
            let bowl = &layout.objects[1];
            let yaw = cube.yaw();
            let c = cube.position;
            let b = bowl.position;
            let up = |p: [f32; 3]| [p[0], p[1], p[2] + HOVER];
            self.bowl_plan = Some([
                Waypoint {
                    position: up(c),
                    yaw,
                    moving: Some(OPEN),
                    arrival: OPEN,
                },
                Waypoint {
                    position: c,
                    yaw,
                    moving: Some(OPEN),
                    arrival: CLOSED,
                },
                Waypoint {
                    position: up(c),
                    yaw,
                    moving: Some(CLOSED),
                    arrival: CLOSED,
                },
                Waypoint {
                    position: up(b),
                    yaw,
                    moving: Some(CLOSED),
                    arrival: OPEN,
                },
            ]);
        }
        let plan = self.bowl_plan.expect("bowl plan is set at stage 0");
        let w = plan[self.stage as usize];
        self.stage = (self.stage + 1) % 4;
        w
    }

    /// Above cube A → A (close) → lift → above B → B top + 0.06 m (open) → retreat; yaw = the
    /// cube's yaw shifted by kπ/2 to within ±π/4 of the gripper's.
    fn stacking_waypoint(&mut self, layout: &SceneLayout) -> Waypoint {
        let gyaw = layout.gripper.yaw;
        let aligned = |o: &ObjectPose| {
            let mut y = o.yaw();
            while y - gyaw > FRAC_PI_4 {
                y -= FRAC_PI_2;
            }
            while y - gyaw < -FRAC_PI_4 {
                y += FRAC_PI_2;
            }
            y
        };
        let (a, b) = (&layout.objects[0], &layout.objects[1]);
        let up = |p: [f32; 3], dz: f32| [p[0], p[1], p[2] + dz];
        let (position, yaw, arrival) = match self.stage {
            0 => (up(a.position, HOVER), aligned(a), OPEN),
            1 => (a.position, aligned(a), CLOSED),
            2 => (up(a.position, HOVER), aligned(a), CLOSED),
            3 => (up(b.position, HOVER), aligned(b), CLOSED),
            4 => (up(b.position, PLACE_HEIGHT), aligned(b), OPEN),
            _ => (up(b.position, HOVER), aligned(b), OPEN),
        };
        self.stage = (self.stage + 1) % 6;
        Waypoint {
            position,
            yaw,
            moving: None,
            arrival,
        }
    }
}

/// Uniform random actions in [−1, 1]^5 from its own seeded generator.
#[derive(Debug, Clone)]
pub struct RandomPolicy {
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    /// A policy drawing from a generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The next random action.
    pub fn act(&mut self) -> Action {
        Action(std::array::from_fn(|_| {
            self.rng.random_range(-1.0f32..=1.0)
        }))
    }
}
