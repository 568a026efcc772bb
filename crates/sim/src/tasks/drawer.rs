//! Drawer opening: a fixed cabinet with a drawer on a prismatic joint and a handle bar.
//!
//! Cabinet frame: origin at the cabinet's footprint centre on the table, +x pointing to its
//! back; the drawer front and handle face −x, toward the workspace centre at reset.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::{WORKSPACE_CENTRE, to_pose};
use crate::layout::ObjectPose;
use crate::scene::{Scene, groups, interaction};

/// Cabinet half extents (m): 0.213 deep (x) × 0.228 wide (y) × 0.108 tall.
pub const CABINET_HALF: [f32; 3] = [0.1065, 0.114, 0.054];
/// Drawer box half extents (m); its front is flush with the cabinet front when closed.
pub const DRAWER_HALF: [f32; 3] = [0.095, 0.1, 0.042];
/// Height of the drawer box centre (m).
pub const DRAWER_Z: f32 = 0.054;
/// Handle bar half thickness (m): a 1.5 cm square bar.
pub const HANDLE_RADIUS: f32 = 0.0075;
/// Handle bar half length (m).
pub const HANDLE_HALF_LENGTH: f32 = 0.05;
/// How far the handle bar's axis stands out of the drawer front (m).
pub const HANDLE_PROTRUSION: f32 = 0.05;
/// Height of the handle bar's axis (m).
pub const HANDLE_Z: f32 = 0.055;
/// Lateral offset of the two standoffs holding the bar (m).
const STANDOFF_Y: f32 = 0.04;
/// Drawer travel limit (m).
pub const MAX_EXTENSION: f32 = 0.2;
/// The task succeeds once the drawer is out further than this (m).
pub const SUCCESS_EXTENSION: f32 = 0.15;
/// Drawer mass (kg) and slide damping (N·s/m), a stand-in for the runners' friction.
const DRAWER_MASS: f32 = 0.5;
const SLIDE_DAMPING: f32 = 20.0;

/// The drawer task's bodies.
#[derive(Debug, Clone)]
pub struct Drawer {
    /// The fixed cabinet.
    pub cabinet: RigidBodyHandle,
    /// The sliding drawer (with the handle's colliders).
    pub drawer: RigidBodyHandle,
    /// The drawer body's box collider (its other colliders are the handle bar and
    /// standoffs), which the side view colours apart from the handle.
    pub drawer_box: ColliderHandle,
}

/// Drawer centre in the cabinet frame when closed.
fn closed_centre() -> Vector {
    Vector::new(-CABINET_HALF[0] + DRAWER_HALF[0], 0.0, DRAWER_Z)
}

impl Drawer {
    /// How far the drawer is pulled out (m).
    pub fn extension(&self, scene: &Scene) -> f32 {
        let cab = scene.world.bodies[self.cabinet].position();
        let local = cab.inverse_transform_point(scene.world.bodies[self.drawer].translation());
        closed_centre().x - local.x
    }

    /// Handle-bar centre in the world (m).
    pub fn handle_position(&self, scene: &Scene) -> Vector {
        let drawer = scene.world.bodies[self.drawer].position();
        drawer.transform_point(handle_offset())
    }

    /// Yaw of the cabinet's +x axis (rad).
    pub fn yaw(&self, scene: &Scene) -> f32 {
        let x = scene.world.bodies[self.cabinet].rotation() * Vector::X;
        x.y.atan2(x.x)
    }
}

/// Handle-bar centre relative to the drawer body.
fn handle_offset() -> Vector {
    Vector::new(
        -DRAWER_HALF[0] - HANDLE_PROTRUSION,
        0.0,
        HANDLE_Z - DRAWER_Z,
    )
}

/// Reset distribution: cabinet yaw ~ U[0, 2π); its centre 0.15–0.20 m from the workspace
/// centre along its own +x and ±0.1 m sideways, so the handle faces the centre.
pub fn sample(rng: &mut ChaCha8Rng) -> ObjectPose {
    let yaw = std::f32::consts::TAU * rng.random::<f32>();
    let along = 0.15 + 0.05 * rng.random::<f32>();
    let side = -0.1 + 0.2 * rng.random::<f32>();
    let (s, c) = yaw.sin_cos();
    let x = WORKSPACE_CENTRE[0] + c * along - s * side;
    let y = WORKSPACE_CENTRE[1] + s * along + c * side;
    ObjectPose::upright([x, y, 0.0], yaw)
}

/// Inserts cabinet, drawer (pulled out by `extension`, clamped to [0, [`MAX_EXTENSION`]])
/// and slide joint.
pub fn build(scene: &mut Scene, cabinet_pose: &ObjectPose, extension: f32) -> Drawer {
    let extension = extension.clamp(0.0, MAX_EXTENSION);
    let object = interaction(groups::OBJECT);
    let cab_pose = to_pose(cabinet_pose);
    let world = &mut scene.world;
    let cabinet = world.insert_body(RigidBodyBuilder::fixed().pose(cab_pose));
    let cabinet_box = world.insert_collider(
        ColliderBuilder::cuboid(CABINET_HALF[0], CABINET_HALF[1], CABINET_HALF[2])
            .translation(Vector::new(0.0, 0.0, CABINET_HALF[2]))
            .friction(0.5)
            .collision_groups(object),
        Some(cabinet),
    );
    let centre = closed_centre() - Vector::new(extension, 0.0, 0.0);
    let drawer_pose = cab_pose * Pose::from_translation(centre);
    let drawer = world.insert_body(
        RigidBodyBuilder::dynamic()
            .pose(drawer_pose)
            .can_sleep(false),
    );
    let drawer_box = world.insert_collider(
        ColliderBuilder::cuboid(DRAWER_HALF[0], DRAWER_HALF[1], DRAWER_HALF[2])
            .mass(DRAWER_MASS)
            .friction(0.5)
            .collision_groups(object),
        Some(drawer),
    );
    let bar = handle_offset();
    // A square bar along the cabinet's y (parry's ray casts against a cylinder lying on its
    // side are off by up to a millimetre, which would leave the ray-cast oracle unusable).
    world.insert_collider(
        ColliderBuilder::cuboid(HANDLE_RADIUS, HANDLE_HALF_LENGTH, HANDLE_RADIUS)
            .translation(bar)
            .mass(0.02)
            .friction(0.8)
            .collision_groups(object),
        Some(drawer),
    );
    let standoff_half = 0.5 * (HANDLE_PROTRUSION - HANDLE_RADIUS);
    for side in [-STANDOFF_Y, STANDOFF_Y] {
        world.insert_collider(
            ColliderBuilder::cuboid(standoff_half, 0.005, 0.005)
                .translation(Vector::new(-DRAWER_HALF[0] - standoff_half, side, bar.z))
                .mass(0.005)
                .collision_groups(object),
            Some(drawer),
        );
    }
    let slide = PrismaticJointBuilder::new(Vector::NEG_X)
        .local_anchor1(closed_centre())
        .local_anchor2(Vector::ZERO)
        .limits([0.0, MAX_EXTENSION])
        .motor_model(MotorModel::ForceBased)
        .motor_velocity(0.0, SLIDE_DAMPING)
        .contacts_enabled(false);
    world.insert_impulse_joint(cabinet, drawer, slide);
    scene.blockers = vec![cabinet_box, drawer_box];
    Drawer {
        cabinet,
        drawer,
        drawer_box,
    }
}

/// Handle-bar centre in the world for a cabinet pose and drawer extension (m).
pub fn handle_world(cabinet: &ObjectPose, extension: f32) -> [f32; 3] {
    let cab = to_pose(cabinet);
    let centre = closed_centre() - Vector::new(extension, 0.0, 0.0);
    cab.transform_point(centre + handle_offset()).into()
}
