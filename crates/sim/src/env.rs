//! The Gymnasium-style environment: [`EnvConfig`], [`Env`], [`Step`], [`Info`].

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::gripper::{FingerModel, Gripper, GripperState, wrap_angle};
use crate::layout::SceneLayout;
use crate::render::{self, MAX_SIZE, MIN_SIZE, View};
use crate::scene::Scene;
use crate::side_view::{self, Palette, Prop, RgbdImage, SideCamera, colours};
use crate::spaces::{Action, ObsView, Observation};
use crate::tasks::{self, GRIPPER_START, TaskKind, TaskObjects, WORKSPACE};
use rapier3d::prelude::RigidBodyHandle;

/// Everything that defines an environment. Serialized in run configs, so unknown fields are
/// rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// The task (default: block_in_bowl).
    pub task: TaskKind,
    /// Observation side H in pixels (default: 128, the paper's; at least 24).
    pub obs_size: usize,
    /// The camera (default: top-down, the paper's main setting; `"side"` is the appendix's
    /// fixed RGB-D camera, [`crate::side_view`]). Left out of the serialized config when
    /// top-down, so top-down configs and dataset metadata read as before.
    #[serde(skip_serializing_if = "ObsView::is_top_down")]
    pub view: ObsView,
    /// Radians turned per unit of dθ (default: π/8, the paper's text; the authors' code used π/4).
    pub drot: f32,
    /// Time limit in env steps (default: 50); reaching it truncates the episode.
    pub max_steps: u32,
    /// Finger model (default: dynamic).
    pub finger_model: FingerModel,
    /// Physics sub-steps (of 1/240 s) over which the palm moves to its target (default: 10).
    pub move_substeps: u32,
    /// Physics sub-steps for the fingers to act afterwards, palm still (default: 6, in which
    /// a dynamic finger covers 90 % of its stroke; it closes on a 5 cm cube in 3).
    pub grip_substeps: u32,
    /// Extra sub-steps block stacking's success test waits before re-checking (default: 24,
    /// 0.1 s: a stack that passes the test's 2.5 cm centring is statically stable, so only a
    /// cube still sliding or landing can fail the re-check, and it shows within that time).
    pub settle_substeps: u32,
    /// Rapier solver iterations per sub-step, each an internal step of 1/(240·n) s
    /// (default: 2; 4 gave the same expert outcomes at 1.25× the cost).
    pub solver_iterations: usize,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            task: TaskKind::BlockInBowl,
            obs_size: 128,
            view: ObsView::TopDown,
            drot: std::f32::consts::FRAC_PI_8,
            max_steps: 50,
            finger_model: FingerModel::Dynamic,
            move_substeps: 10,
            grip_substeps: 6,
            settle_substeps: 24,
            solver_iterations: 2,
        }
    }
}

impl EnvConfig {
    /// The default configuration for `task`.
    pub fn for_task(task: TaskKind) -> Self {
        Self {
            task,
            ..Self::default()
        }
    }

    /// Checks every field's range.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field, value: String, expected| {
            Err(SimError::InvalidConfig {
                field,
                value,
                expected,
            })
        };
        if !(MIN_SIZE..=MAX_SIZE).contains(&self.obs_size) {
            return bad(
                "obs_size",
                self.obs_size.to_string(),
                "an image side of 24 to 1024 pixels",
            );
        }
        if !(self.drot.is_finite() && self.drot > 0.0 && self.drot <= std::f32::consts::PI) {
            return bad(
                "drot",
                self.drot.to_string(),
                "a rotation step in (0, π] radians",
            );
        }
        if self.max_steps == 0 {
            return bad("max_steps", "0".into(), "at least 1 step");
        }
        if self.move_substeps == 0 || self.move_substeps > 240 {
            return bad(
                "move_substeps",
                self.move_substeps.to_string(),
                "1 to 240 sub-steps",
            );
        }
        if self.grip_substeps == 0 || self.grip_substeps > 240 {
            return bad(
                "grip_substeps",
                self.grip_substeps.to_string(),
                "1 to 240 sub-steps",
            );
        }
        if self.settle_substeps > 2400 {
            return bad(
                "settle_substeps",
                self.settle_substeps.to_string(),
                "0 to 2400 sub-steps",
            );
        }
        if self.solver_iterations == 0 || self.solver_iterations > 64 {
            return bad(
                "solver_iterations",
                self.solver_iterations.to_string(),
                "1 to 64 iterations",
            );
        }
        Ok(())
    }
}

/// What `reset` and `step` report besides the observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// The task's success test holds.
    pub success: bool,
    /// The gripper holds an object (the observation's last channel: 1 top-down, 4 side).
    pub holding: bool,
    /// Env steps taken in this episode (0 after reset).
    pub episode_step: u32,
    /// The gripper's commanded pose and measured opening.
    pub gripper: GripperState,
}

/// The result of one [`Env::step`].
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Observation after the step.
    pub obs: Observation,
    /// 1 at task success, else 0.
    pub reward: f32,
    /// The episode ended by success (no bootstrapping past it).
    pub terminated: bool,
    /// The episode hit the time limit without success (bootstrap from `obs`).
    pub truncated: bool,
    /// Info after the step.
    pub info: Info,
}

struct Live {
    scene: Scene,
    gripper: Gripper,
    objects: TaskObjects,
    graspable: Vec<RigidBodyHandle>,
    /// The side view's colours of the scene's bodies.
    palette: Palette,
    step: u32,
    done: bool,
    success: bool,
}

/// One tabletop environment.
///
/// # Example
/// ```
/// use equirl_sim::{Action, Env, EnvConfig, TaskKind};
/// let mut env = Env::new(EnvConfig { obs_size: 64, ..EnvConfig::for_task(TaskKind::BlockStacking) })?;
/// let (obs, info) = env.reset(Some(0));
/// assert_eq!(obs.depth.len(), 64 * 64);
/// assert_eq!(info.episode_step, 0);
/// let step = env.step(&Action::new(1.0, 0.0, 0.0, -1.0, 0.0))?;
/// assert!(!step.terminated && !step.truncated);
/// # Ok::<(), equirl_sim::SimError>(())
/// ```
pub struct Env {
    config: EnvConfig,
    rng: ChaCha8Rng,
    live: Option<Live>,
}

impl Env {
    /// A new environment; call [`Env::reset`] before stepping. The generator starts from
    /// seed 0 until a reset passes another.
    pub fn new(config: EnvConfig) -> Result<Self, SimError> {
        config.validate()?;
        Ok(Self {
            config,
            rng: ChaCha8Rng::seed_from_u64(0),
            live: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// Starts an episode: reseeds the generator with `seed` (`None` keeps drawing from the
    /// current one), draws a scene from the task's reset distribution and builds it.
    pub fn reset(&mut self, seed: Option<u64>) -> (Observation, Info) {
        if let Some(s) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(s);
        }
        let (objects, drawer_extension) = tasks::sample(self.config.task, &mut self.rng);
        let layout = SceneLayout {
            task: self.config.task,
            gripper: GripperState {
                position: GRIPPER_START,
                yaw: 0.0,
                open_ratio: 1.0,
            },
            objects,
            drawer_extension,
        };
        self.build(&layout);
        (self.observe(), self.info())
    }

    /// Starts an episode from an explicit scene (e.g. a recorded layout, or one rotated with
    /// [`SceneLayout::rotated_about_gripper`]). The generator is left as it is.
    pub fn reset_to(&mut self, layout: &SceneLayout) -> Result<(Observation, Info), SimError> {
        layout.validate(self.config.task)?;
        self.build(layout);
        Ok((self.observe(), self.info()))
    }

    fn build(&mut self, layout: &SceneLayout) {
        let mut scene = Scene::new(self.config.solver_iterations);
        let objects = TaskObjects::build(
            layout.task,
            &mut scene,
            &layout.objects,
            layout.drawer_extension,
        );
        let gripper = Gripper::insert(&mut scene, layout.gripper, self.config.finger_model);
        let graspable = objects.graspable();
        let palette = side_palette(&objects, &gripper);
        self.live = Some(Live {
            scene,
            gripper,
            objects,
            graspable,
            palette,
            step: 0,
            done: false,
            success: false,
        });
    }

    /// Applies `action` for one env step: the palm moves by (dx, dy, dz)·0.05 m (target
    /// clipped to the workspace) and turns by dθ·drot over `move_substeps`, then the fingers
    /// go to the commanded opening over `grip_substeps`.
    pub fn step(&mut self, action: &Action) -> Result<Step, SimError> {
        let cmd = action.decode(self.config.drot)?;
        let config = &self.config;
        let live = self.live.as_mut().ok_or(SimError::NotReset)?;
        if live.done {
            return Err(SimError::EpisodeOver { step: live.step });
        }
        let pos = live.gripper.position();
        let target: [f32; 3] = std::array::from_fn(|i| {
            (pos[i] + cmd.delta[i]).clamp(WORKSPACE[i][0], WORKSPACE[i][1])
        });
        let yaw = wrap_angle(live.gripper.yaw() + cmd.dyaw);
        live.gripper
            .move_to(&mut live.scene, target, yaw, config.move_substeps);
        live.gripper.actuate(
            &mut live.scene,
            cmd.open_ratio,
            config.grip_substeps,
            &live.graspable,
        );
        live.step += 1;
        self.check_finite()?;
        let live = self.live.as_mut().ok_or(SimError::NotReset)?;
        live.success = live.objects.success(
            &mut live.scene,
            &mut live.gripper,
            self.config.settle_substeps,
        );
        let terminated = live.success;
        let truncated = !terminated && live.step >= self.config.max_steps;
        live.done = terminated || truncated;
        Ok(Step {
            obs: self.observe(),
            reward: if terminated { 1.0 } else { 0.0 },
            terminated,
            truncated,
            info: self.info(),
        })
    }

    fn check_finite(&self) -> Result<(), SimError> {
        let live = self.live.as_ref().ok_or(SimError::NotReset)?;
        let finite = live.scene.world.bodies.iter().all(|(_, b)| {
            let p = b.position();
            p.translation.is_finite() && p.rotation.is_finite()
        });
        if finite {
            Ok(())
        } else {
            Err(SimError::Diverged {
                task: self.config.task.to_string(),
                step: live.step,
                what: "a body pose",
            })
        }
    }

    fn live(&self) -> &Live {
        self.live.as_ref().expect("environment used before reset")
    }

    /// The current observation (rendered now) in the configured view.
    ///
    /// # Panics
    /// If called before the first reset.
    pub fn observe(&self) -> Observation {
        match self.config.view {
            ObsView::TopDown => {
                let (view, hidden) = self.view();
                let live = self.live();
                let mut depth = render::render_depth_vec(&live.scene, &view, &hidden);
                self.paint_fingers(&view, &mut depth);
                Observation {
                    size: self.config.obs_size,
                    depth,
                    holding: self.holding(),
                    rgb: None,
                }
            }
            ObsView::Side => {
                let image = self.render_side(true);
                Observation {
                    size: self.config.obs_size,
                    depth: image.depth,
                    holding: self.holding(),
                    rgb: Some(image.rgb),
                }
            }
        }
    }

    /// Renders the current depth image of the configured view into `out` (`H·H`).
    pub fn render_into(&self, out: &mut [f32]) {
        match self.config.view {
            ObsView::TopDown => {
                let (view, hidden) = self.view();
                render::render_depth(&self.live().scene, &view, &hidden, out);
                self.paint_fingers(&view, out);
            }
            ObsView::Side => out.copy_from_slice(&self.render_side(true).depth),
        }
    }

    /// The side camera at this env's observation size.
    pub fn side_camera(&self) -> SideCamera {
        SideCamera::new(self.config.obs_size)
    }

    /// The current side-view image (whatever the configured view), with the drawn-only palm
    /// and wrist when `with_hand` is set.
    ///
    /// # Panics
    /// If called before the first reset.
    pub fn render_side(&self, with_hand: bool) -> RgbdImage {
        let live = self.live();
        let props: Vec<Prop> = if with_hand {
            live.gripper
                .visual_boxes(&live.scene)
                .into_iter()
                .map(|(pose, half_extents)| Prop {
                    pose,
                    half_extents,
                    colour: colours::GRIPPER,
                })
                .collect()
        } else {
            Vec::new()
        };
        side_view::render(&live.scene, &self.side_camera(), &live.palette, &props)
    }

    /// The side view's depth image by ray casting ([`crate::raycast::raycast_side_depth`]:
    /// colliders only, so without the palm and wrist), for testing the side rasteriser
    /// against `render_side(false)`.
    pub fn raycast_side_depth(&self) -> Vec<f32> {
        crate::raycast::raycast_side_depth(&self.live().scene, &self.side_camera())
    }

    /// The gripper-centred view and the gripper's bodies, which the heightmap leaves out.
    fn view(&self) -> (View, [RigidBodyHandle; 3]) {
        let live = self.live();
        let g = &live.gripper;
        (
            View::new(self.config.obs_size, g.position()),
            [g.palm, g.fingers[0], g.fingers[1]],
        )
    }

    fn paint_fingers(&self, view: &View, out: &mut [f32]) {
        let live = self.live();
        let offsets = live.gripper.finger_offsets(&live.scene);
        render::paint_fingers(view, live.gripper.yaw(), offsets, out);
    }

    /// The depth image by ray casting, for testing the rasteriser (fingers not painted).
    pub fn raycast_depth(&mut self) -> Vec<f32> {
        let (view, hidden) = self.view();
        let live = self.live.as_mut().expect("environment used before reset");
        crate::raycast::raycast_depth(&mut live.scene, &view, &hidden)
    }

    /// The current depth image without finger painting, for comparison with
    /// [`Env::raycast_depth`].
    pub fn raster_depth_unpainted(&self) -> Vec<f32> {
        let (view, hidden) = self.view();
        render::render_depth_vec(&self.live().scene, &view, &hidden)
    }

    /// Whether the gripper holds an object.
    pub fn holding(&self) -> bool {
        let live = self.live();
        live.gripper.held(&live.scene, &live.graspable).is_some()
    }

    /// The current info.
    pub fn info(&self) -> Info {
        let live = self.live();
        Info {
            success: live.success,
            holding: self.holding(),
            episode_step: live.step,
            gripper: live.gripper.state(&live.scene),
        }
    }

    /// Env steps taken in the current episode.
    pub fn episode_step(&self) -> u32 {
        self.live.as_ref().map_or(0, |l| l.step)
    }

    /// The current scene as plain numbers (privileged state, used by the planners).
    pub fn layout(&self) -> SceneLayout {
        let live = self.live();
        let (objects, drawer_extension) = live.objects.poses(&live.scene);
        SceneLayout {
            task: self.config.task,
            gripper: live.gripper.state(&live.scene),
            objects,
            drawer_extension,
        }
    }
}

/// The side view's colours: cubes red (and green: block stacking's cube B), bowl blue,
/// cabinet dark and drawer light wood with a metal handle, gripper pads dark grey.
fn side_palette(objects: &TaskObjects, gripper: &Gripper) -> Palette {
    let mut bodies = vec![
        (gripper.fingers[0], colours::GRIPPER),
        (gripper.fingers[1], colours::GRIPPER),
    ];
    let mut colliders = Vec::new();
    match objects {
        TaskObjects::Bowl { cube, bowl } => {
            bodies.extend([(*cube, colours::CUBE_RED), (*bowl, colours::BOWL_BLUE)]);
        }
        TaskObjects::Stacking { cubes } => {
            bodies.extend([
                (cubes[0], colours::CUBE_RED),
                (cubes[1], colours::CUBE_GREEN),
            ]);
        }
        TaskObjects::Drawer(d) => {
            bodies.extend([
                (d.cabinet, colours::CABINET_WOOD),
                (d.drawer, colours::HANDLE_METAL),
            ]);
            colliders.push((d.drawer_box, colours::DRAWER_WOOD));
        }
    }
    Palette {
        table: colours::TABLE,
        bodies,
        colliders,
    }
}
