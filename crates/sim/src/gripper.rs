//! The free-floating gripper: a kinematic palm moved smoothly over the sub-steps of an env
//! step, two finger pads, the grasp, and the holding flag.
//!
//! The gripper's position is its grasp point (the centre between the two pads), which is what
//! the planners aim at an object's centre. At yaw 0 the fingers close along world y, so they
//! appear above and below the image centre, as in the reference observations.

use rapier3d::parry::query::ShapeCastOptions;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::scene::{Scene, groups, interaction};

/// Half extents of a finger pad (m): 2 cm wide (gripper-local x), 1 cm thick along the
/// closing axis (local y), 4 cm tall.
pub const PAD_HALF: [f32; 3] = [0.01, 0.005, 0.02];
/// Height of a pad's centre above the grasp point (m): a pad reaches 1 cm below the grasp
/// point and 3 cm above it, toward the palm. Pads centred on the grasp point ended at the
/// drawer handle's axis when hooked 2 cm below it (the planner's grasp), caught only the
/// bar's lower half and slipped along it in ~15 % of pulls, which then had to be repeated;
/// a cube grasped at its centre is still held over 3.5 of its 5 cm.
pub const PAD_CENTRE_Z: f32 = 0.01;
/// Pad-centre distance from the grasp point when closed (pads touching), m.
pub const OFFSET_CLOSED: f32 = 0.005;
/// Pad-centre distance from the grasp point when fully open, m (an inner gap of 9 cm).
pub const OFFSET_OPEN: f32 = 0.05;
/// Half extents of the palm the side view draws (m): the physics palm has no collider, but a
/// camera sees the hand. A bar across the pads' full travel (local y), as thick as a pad is
/// wide, sitting on the pads' tops.
pub const PALM_HALF: [f32; 3] = [0.0125, OFFSET_OPEN + PAD_HALF[1], 0.01];
/// Height of the drawn palm's centre above the grasp point (m): its underside at the pads'
/// tops.
pub const PALM_CENTRE_Z: f32 = PAD_CENTRE_Z + PAD_HALF[2] + PALM_HALF[2];
/// Half extents of the wrist the side view draws above the palm (m): a 4 cm square post,
/// 8 cm tall, standing in for the arm's last link.
pub const WRIST_HALF: [f32; 3] = [0.02, 0.02, 0.04];
/// Height of the drawn wrist's centre above the grasp point (m).
pub const WRIST_CENTRE_Z: f32 = PALM_CENTRE_Z + PALM_HALF[2] + WRIST_HALF[2];
/// Contact distance under which a pad counts as touching an object for the holding flag (m).
pub const HOLD_TOLERANCE: f32 = 0.0005;
/// Mass of one dynamic finger (kg).
const FINGER_MASS: f32 = 0.05;
/// Pad friction coefficient.
const PAD_FRICTION: f32 = 1.0;
/// Position-motor stiffness (N/m), damping (N·s/m) and force limit (N) of a dynamic finger:
/// critically damped for the finger mass, saturating at a 20 N squeeze.
const MOTOR_STIFFNESS: f32 = 2000.0;
const MOTOR_DAMPING: f32 = 20.0;
const MOTOR_MAX_FORCE: f32 = 20.0;
/// Travel of a kinematic finger per sub-step (m): full stroke in 5 sub-steps.
const KINEMATIC_SPEED: f32 = (OFFSET_OPEN - OFFSET_CLOSED) / 5.0;
/// Gap left between a kinematic pad and the surface it stops at (m), inside [`HOLD_TOLERANCE`].
const KINEMATIC_STOP_GAP: f32 = 0.0002;

/// How the fingers are simulated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FingerModel {
    /// Dynamic fingers on force-based prismatic position motors; objects are held by
    /// friction alone (faithful default).
    #[default]
    Dynamic,
    /// Kinematic fingers that stop at first contact; an object touched by both is welded to
    /// the palm by a fixed joint until the gripper opens (fast mode).
    Kinematic,
}

impl std::fmt::Display for FingerModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Dynamic => "dynamic",
            Self::Kinematic => "kinematic",
        })
    }
}

impl std::str::FromStr for FingerModel {
    type Err = crate::SimError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "dynamic" => Ok(Self::Dynamic),
            "kinematic" => Ok(Self::Kinematic),
            _ => Err(crate::SimError::UnknownFingerModel { name: s.to_owned() }),
        }
    }
}

/// The gripper's commanded state: what a [`crate::SceneLayout`] records of it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GripperState {
    /// Grasp-point position in the world (m).
    pub position: [f32; 3],
    /// Yaw about +z (rad), wrapped to (−π, π].
    pub yaw: f32,
    /// Open ratio in [0, 1] (0 closed, 1 open).
    pub open_ratio: f32,
}

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    let mut w = a.rem_euclid(TAU);
    if w > PI {
        w -= TAU;
    }
    w
}

fn yaw_rotation(yaw: f32) -> Rotation {
    Rotation::from_rotation_z(yaw)
}

/// Pose of pad `sign` (+1 or −1) in the palm frame when it sits `offset` from the grasp point.
fn pad_local(sign: f32, offset: f32) -> Pose {
    Pose::from_translation(Vector::new(0.0, sign * offset, PAD_CENTRE_Z))
}

/// Pad-centre offset from the grasp point for an open ratio.
pub fn offset_for_ratio(ratio: f32) -> f32 {
    OFFSET_CLOSED + ratio.clamp(0.0, 1.0) * (OFFSET_OPEN - OFFSET_CLOSED)
}

/// Smooth 0→1 profile with zero velocity at both ends (smoothstep).
fn smooth(u: f32) -> f32 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// The gripper bodies in a [`Scene`] and its commanded state.
pub struct Gripper {
    /// The kinematic palm (no collider).
    pub palm: RigidBodyHandle,
    /// The two finger bodies: index 0 on the +y side at yaw 0, index 1 on the −y side.
    pub fingers: [RigidBodyHandle; 2],
    /// The two pad colliders.
    pub pads: [ColliderHandle; 2],
    model: FingerModel,
    joints: [Option<ImpulseJointHandle>; 2],
    /// Commanded pose and opening.
    state: GripperState,
    /// Kinematic-mode pad offsets (m).
    kin_offsets: [f32; 2],
    /// Kinematic-mode grasp constraint and the body it holds.
    grasp: Option<(ImpulseJointHandle, RigidBodyHandle)>,
}

impl Gripper {
    /// Inserts the palm and fingers into `scene` at `state`, fingers at the state's opening
    /// (clamped to [0, 1]).
    pub fn insert(scene: &mut Scene, state: GripperState, model: FingerModel) -> Self {
        let state = GripperState {
            open_ratio: state.open_ratio.clamp(0.0, 1.0),
            ..state
        };
        let world = &mut scene.world;
        let palm_pose = Pose::from_parts(Vector::from(state.position), yaw_rotation(state.yaw));
        let palm = world.insert_body(RigidBodyBuilder::kinematic_position_based().pose(palm_pose));
        let offset = offset_for_ratio(state.open_ratio);
        let mut fingers = [palm; 2];
        let mut pads = [ColliderHandle::invalid(); 2];
        let mut joints = [None; 2];
        for (i, sign) in [1.0f32, -1.0].into_iter().enumerate() {
            let pose = palm_pose * Pose::from_translation(Vector::new(0.0, sign * offset, 0.0));
            let builder = match model {
                FingerModel::Dynamic => RigidBodyBuilder::dynamic()
                    .gravity_scale(0.0)
                    .can_sleep(false),
                FingerModel::Kinematic => RigidBodyBuilder::kinematic_position_based(),
            };
            let finger = world.insert_body(builder.pose(pose));
            let pad = world.insert_collider(
                ColliderBuilder::cuboid(PAD_HALF[0], PAD_HALF[1], PAD_HALF[2])
                    .translation(Vector::new(0.0, 0.0, PAD_CENTRE_Z))
                    .mass(FINGER_MASS)
                    .friction(PAD_FRICTION)
                    .collision_groups(interaction(groups::GRIPPER))
                    .active_hooks(ActiveHooks::FILTER_CONTACT_PAIRS),
                Some(finger),
            );
            if model == FingerModel::Dynamic {
                let joint = PrismaticJointBuilder::new(Vector::new(0.0, sign, 0.0))
                    .local_anchor1(Vector::ZERO)
                    .local_anchor2(Vector::ZERO)
                    .limits([OFFSET_CLOSED, OFFSET_OPEN])
                    .motor_model(MotorModel::ForceBased)
                    .motor_position(offset, MOTOR_STIFFNESS, MOTOR_DAMPING)
                    .motor_max_force(MOTOR_MAX_FORCE)
                    .contacts_enabled(false);
                joints[i] = Some(world.insert_impulse_joint(palm, finger, joint));
            }
            fingers[i] = finger;
            pads[i] = pad;
        }
        scene.hooks.pads = pads.to_vec();
        scene.hooks.attached = None;
        Self {
            palm,
            fingers,
            pads,
            model,
            joints,
            state,
            kin_offsets: [offset; 2],
            grasp: None,
        }
    }

    /// The finger model.
    pub fn model(&self) -> FingerModel {
        self.model
    }

    /// Commanded grasp-point position (m).
    pub fn position(&self) -> [f32; 3] {
        self.state.position
    }

    /// Commanded yaw (rad, wrapped to (−π, π]).
    pub fn yaw(&self) -> f32 {
        self.state.yaw
    }

    /// Last commanded open ratio.
    pub fn commanded_ratio(&self) -> f32 {
        self.state.open_ratio
    }

    /// The state a layout records: commanded pose with the *measured* opening.
    pub fn state(&self, scene: &Scene) -> GripperState {
        GripperState {
            open_ratio: self.open_ratio(scene),
            ..self.state
        }
    }

    /// The boxes a camera sees of the hand besides the pads (which are colliders): the palm
    /// and the wrist above it, as (world pose of the centre, half extents), following the
    /// palm body's current pose.
    pub fn visual_boxes(&self, scene: &Scene) -> [(Pose, [f32; 3]); 2] {
        let palm = *scene.world.bodies[self.palm].position();
        let at = |z: f32| palm * Pose::from_translation(Vector::new(0.0, 0.0, z));
        [
            (at(PALM_CENTRE_Z), PALM_HALF),
            (at(WRIST_CENTRE_Z), WRIST_HALF),
        ]
    }

    /// Measured pad-centre offsets from the grasp point (m), along the closing axis.
    pub fn finger_offsets(&self, scene: &Scene) -> [f32; 2] {
        if self.model == FingerModel::Kinematic {
            return self.kin_offsets;
        }
        let palm = scene.world.bodies[self.palm].position();
        let axis = palm.rotation * Vector::Y;
        let mut out = [0.0; 2];
        for (i, sign) in [1.0f32, -1.0].into_iter().enumerate() {
            let p = scene.world.bodies[self.fingers[i]].translation();
            out[i] = sign * (p - palm.translation).dot(axis);
        }
        out
    }

    /// Measured open ratio in [0, 1] from the mean pad offset.
    pub fn open_ratio(&self, scene: &Scene) -> f32 {
        let [a, b] = self.finger_offsets(scene);
        (((a + b) * 0.5 - OFFSET_CLOSED) / (OFFSET_OPEN - OFFSET_CLOSED)).clamp(0.0, 1.0)
    }

    /// Moves the palm from its current commanded pose to `target`/`target_yaw` over
    /// `substeps` physics steps along a smoothstep profile, stepping the scene.
    pub fn move_to(&mut self, scene: &mut Scene, target: [f32; 3], target_yaw: f32, substeps: u32) {
        let start = Vector::from(self.state.position);
        let end = Vector::from(target);
        let yaw0 = self.state.yaw;
        // Turn the short way round, as the commanded delta is at most drot.
        let dyaw = wrap_angle(target_yaw - yaw0);
        let n = substeps.max(1);
        let mut pose = *scene.world.bodies[self.palm].position();
        let mut reached = 1.0;
        for k in 1..=n {
            let s = smooth(k as f32 / n as f32);
            if reached >= 1.0 {
                let next = Pose::from_parts(start.lerp(end, s), yaw_rotation(yaw0 + dyaw * s));
                if self.blocked(scene, &pose, &next) {
                    // Stopped by the cabinet: stay where the last free sub-step ended.
                    reached = smooth((k - 1) as f32 / n as f32);
                } else {
                    pose = next;
                }
            }
            self.drive(scene, pose);
            scene.step();
        }
        if reached >= 1.0 {
            self.state.position = target;
            self.state.yaw = wrap_angle(yaw0 + dyaw);
        } else {
            self.state.position = start.lerp(end, reached).into();
            self.state.yaw = wrap_angle(yaw0 + dyaw * reached);
        }
    }

    /// Whether moving the palm from `from` to `to` would sweep a pad into one of the scene's
    /// blockers.
    fn blocked(&self, scene: &Scene, from: &Pose, to: &Pose) -> bool {
        if scene.blockers.is_empty() {
            return false;
        }
        let shape = Cuboid::new(Vector::from(PAD_HALF));
        let blockers = &scene.blockers;
        let predicate = |h: ColliderHandle, _: &Collider| blockers.contains(&h);
        let query = scene
            .world
            .query_pipeline_with_filter(QueryFilter::default().predicate(&predicate));
        let offsets = self.finger_offsets(scene);
        [1.0f32, -1.0].into_iter().enumerate().any(|(i, sign)| {
            let local = pad_local(sign, offsets[i]);
            let (a, b) = (*from * local, *to * local);
            let options = ShapeCastOptions {
                max_time_of_impact: 1.0,
                target_distance: 0.0,
                stop_at_penetration: false,
                compute_impact_geometry_on_penetration: false,
            };
            query
                .cast_shape(
                    &Pose::from_parts(a.translation, b.rotation),
                    b.translation - a.translation,
                    &shape,
                    options,
                )
                .is_some()
        })
    }

    /// Commands the opening and steps the scene `substeps` times with the palm still.
    pub fn actuate(
        &mut self,
        scene: &mut Scene,
        ratio: f32,
        substeps: u32,
        graspable: &[RigidBodyHandle],
    ) {
        let ratio = ratio.clamp(0.0, 1.0);
        let opening = ratio > self.state.open_ratio;
        self.state.open_ratio = ratio;
        let target = offset_for_ratio(ratio);
        let palm_pose = *scene.world.bodies[self.palm].position();
        match self.model {
            FingerModel::Dynamic => {
                for joint in self.joints.iter().flatten() {
                    if let Some(j) = scene.world.impulse_joints.get_mut(*joint, true) {
                        j.data.set_motor_position(
                            JointAxis::LinX,
                            target,
                            MOTOR_STIFFNESS,
                            MOTOR_DAMPING,
                        );
                    }
                }
                for _ in 0..substeps {
                    self.drive(scene, palm_pose);
                    scene.step();
                }
            }
            FingerModel::Kinematic => {
                if opening {
                    self.release(scene);
                }
                for _ in 0..substeps {
                    self.step_kinematic_fingers(scene, target, palm_pose);
                    self.drive(scene, palm_pose);
                    scene.step();
                    if self.grasp.is_none() && !opening {
                        self.try_attach(scene, graspable);
                    }
                }
            }
        }
    }

    /// Sets the next kinematic poses of the palm (and of kinematic fingers).
    fn drive(&self, scene: &mut Scene, palm_pose: Pose) {
        scene.world.bodies[self.palm].set_next_kinematic_position(palm_pose);
        if self.model == FingerModel::Kinematic {
            for (i, sign) in [1.0f32, -1.0].into_iter().enumerate() {
                let pose = palm_pose
                    * Pose::from_translation(Vector::new(0.0, sign * self.kin_offsets[i], 0.0));
                scene.world.bodies[self.fingers[i]].set_next_kinematic_position(pose);
            }
        }
    }

    /// Advances kinematic pads toward `target`, stopping a closing pad at the first object
    /// surface on its way (a shape cast), so kinematic pads never push into an object.
    fn step_kinematic_fingers(&mut self, scene: &Scene, target: f32, palm_pose: Pose) {
        let shape = Cuboid::new(Vector::from(PAD_HALF));
        let filter = QueryFilter::default().groups(interaction(groups::GRIPPER));
        let query = scene.world.query_pipeline_with_filter(filter);
        for (i, sign) in [1.0f32, -1.0].into_iter().enumerate() {
            let current = self.kin_offsets[i];
            let delta = (target - current).clamp(-KINEMATIC_SPEED, KINEMATIC_SPEED);
            if delta >= 0.0 || self.grasp.is_some() {
                self.kin_offsets[i] = current
                    + if self.grasp.is_some() {
                        delta.max(0.0)
                    } else {
                        delta
                    };
                continue;
            }
            let pose = palm_pose * pad_local(sign, current);
            let inward = palm_pose.rotation * Vector::new(0.0, -sign, 0.0);
            let options = ShapeCastOptions {
                max_time_of_impact: -delta,
                target_distance: KINEMATIC_STOP_GAP,
                stop_at_penetration: false,
                compute_impact_geometry_on_penetration: false,
            };
            let travel = match query.cast_shape(&pose, inward, &shape, options) {
                Some((_, hit)) => hit.time_of_impact.min(-delta),
                None => -delta,
            };
            self.kin_offsets[i] = (current - travel).max(OFFSET_CLOSED);
        }
    }

    /// Welds the object touched by both pads to the palm (fast mode).
    fn try_attach(&mut self, scene: &mut Scene, graspable: &[RigidBodyHandle]) {
        let Some(&body) = graspable.iter().find(|&&b| self.pads_touch(scene, b)) else {
            return;
        };
        let palm_pose = *scene.world.bodies[self.palm].position();
        let obj_pose = *scene.world.bodies[body].position();
        let joint = FixedJointBuilder::new()
            .local_frame1(palm_pose.inv_mul(&obj_pose))
            .local_frame2(Pose::IDENTITY)
            .contacts_enabled(false);
        let handle = scene.world.insert_impulse_joint(self.palm, body, joint);
        self.grasp = Some((handle, body));
        scene.hooks.attached = Some(body);
    }

    /// Removes the fast-mode grasp constraint, if any.
    fn release(&mut self, scene: &mut Scene) {
        if let Some((joint, _)) = self.grasp.take() {
            scene.world.remove_impulse_joint(joint);
        }
        scene.hooks.attached = None;
    }

    /// Whether both pads touch `body` within [`HOLD_TOLERANCE`].
    fn pads_touch(&self, scene: &Scene, body: RigidBodyHandle) -> bool {
        let Some(b) = scene.world.bodies.get(body) else {
            return false;
        };
        self.pads.iter().all(|&pad| {
            b.colliders()
                .iter()
                .any(|&c| scene.colliders_touching(pad, c, HOLD_TOLERANCE))
        })
    }

    /// The body held, if any: the fast-mode constraint's body, else a graspable body that
    /// both pads touch.
    pub fn held(&self, scene: &Scene, graspable: &[RigidBodyHandle]) -> Option<RigidBodyHandle> {
        if let Some((_, body)) = self.grasp {
            return Some(body);
        }
        graspable
            .iter()
            .copied()
            .find(|&b| self.pads_touch(scene, b))
    }
}
