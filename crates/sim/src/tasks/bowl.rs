//! Block in bowl: a cube and a bowl, the bowl built from a base disc and a ring of tilted
//! wall slabs (convex pieces of one compound collider).

use std::f32::consts::{FRAC_PI_2, PI, TAU};

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::{CUBE_SIZE, TOUCH_TOLERANCE, is_upright, sample_separated, to_pose};
use crate::layout::ObjectPose;
use crate::scene::{Scene, groups, interaction};

/// Rim outer radius (m): the bowl is ≈ 0.155 m wide.
pub const RIM_RADIUS: f32 = 0.0775;
/// Bowl height (m).
pub const HEIGHT: f32 = 0.063;
/// Radius of the flat bottom (m).
pub const BASE_RADIUS: f32 = 0.04;
/// Thickness of the bottom disc (m).
pub const BASE_THICKNESS: f32 = 0.008;
/// Wall slab thickness (m).
pub const WALL_THICKNESS: f32 = 0.006;
/// Number of wall slabs around the rim.
pub const WALL_SEGMENTS: usize = 16;
/// Bowl mass (kg).
const BOWL_MASS: f32 = 0.3;
/// Success: cube and bowl centres closer than this in xy (m).
pub const SUCCESS_RADIUS: f32 = 0.03;
/// Success: the bowl tilts less than this (rad, 20°).
pub const MAX_TILT: f32 = PI / 9.0;

/// Reset distribution: cube then bowl uniform in the padded workspace (padding 0.12 m and
/// 0.17 m), the bowl more than 0.17 m from the cube; yaws ~ U[−π/2, π/2).
pub fn sample(rng: &mut ChaCha8Rng) -> [ObjectPose; 2] {
    let xy = sample_separated(rng, &[2.4 * CUBE_SIZE, 0.17], &[0.0, 0.17]);
    let cube_yaw = PI * (rng.random::<f32>() - 0.5);
    let bowl_yaw = PI * (rng.random::<f32>() - 0.5);
    [
        ObjectPose::upright([xy[0][0], xy[0][1], 0.5 * CUBE_SIZE], cube_yaw),
        ObjectPose::upright([xy[1][0], xy[1][1], 0.0], bowl_yaw),
    ]
}

/// Inserts the bowl (origin at the centre of its bottom face) at `pose`.
pub fn build(scene: &mut Scene, pose: &ObjectPose) -> RigidBodyHandle {
    let object = interaction(groups::OBJECT);
    let world = &mut scene.world;
    let body = world.insert_body(
        RigidBodyBuilder::dynamic()
            .pose(to_pose(pose))
            .can_sleep(false),
    );
    // One compound collider: the broad phase then tracks one box for the bowl instead of 17,
    // and the pieces never need contacts among themselves.
    let mut parts = Vec::with_capacity(1 + WALL_SEGMENTS);
    parts.push((
        Pose::from_parts(
            Vector::new(0.0, 0.0, 0.5 * BASE_THICKNESS),
            Rotation::from_rotation_x(FRAC_PI_2),
        ),
        SharedShape::cylinder(0.5 * BASE_THICKNESS, BASE_RADIUS + WALL_THICKNESS),
    ));
    // Each slab spans from the bottom edge (BASE_RADIUS, BASE_THICKNESS) to the rim
    // (RIM_RADIUS − thickness/2, HEIGHT), its outer face tangent to that cone.
    let r0 = BASE_RADIUS + 0.5 * WALL_THICKNESS;
    let r1 = RIM_RADIUS - 0.5 * WALL_THICKNESS;
    let (z0, z1) = (BASE_THICKNESS, HEIGHT);
    let slant = ((r1 - r0).powi(2) + (z1 - z0).powi(2)).sqrt();
    let tilt = (r1 - r0).atan2(z1 - z0);
    let r_mid = 0.5 * (r0 + r1);
    let width = TAU * r1 / WALL_SEGMENTS as f32 * 1.05;
    for i in 0..WALL_SEGMENTS {
        let phi = TAU * i as f32 / WALL_SEGMENTS as f32;
        let radial = Vector::new(-phi.sin(), phi.cos(), 0.0);
        let centre = radial * r_mid + Vector::new(0.0, 0.0, 0.5 * (z0 + z1));
        let rotation = Rotation::from_rotation_z(phi) * Rotation::from_rotation_x(-tilt);
        parts.push((
            Pose::from_parts(centre, rotation),
            SharedShape::cuboid(0.5 * width, 0.5 * WALL_THICKNESS, 0.5 * slant),
        ));
    }
    world.insert_collider(
        ColliderBuilder::compound(parts)
            .mass(BOWL_MASS)
            .friction(0.6)
            .collision_groups(object),
        Some(body),
    );
    body
}

/// Bowl upright, cube touching it, xy centres within [`SUCCESS_RADIUS`]; release is not
/// required.
pub fn success(scene: &Scene, cube: RigidBodyHandle, bowl: RigidBodyHandle) -> bool {
    if !is_upright(scene, bowl, MAX_TILT) || !scene.touching(cube, bowl, TOUCH_TOLERANCE) {
        return false;
    }
    let c = scene.world.bodies[cube].translation();
    let b = scene.world.bodies[bowl].translation();
    ((c.x - b.x).powi(2) + (c.y - b.y).powi(2)).sqrt() < SUCCESS_RADIUS
}
