//! Block stacking: two cubes, one to be put on the other.

use std::f32::consts::FRAC_PI_2;

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use super::{CUBE_SIZE, TOUCH_TOLERANCE, sample_separated};
use crate::gripper::Gripper;
use crate::layout::ObjectPose;
use crate::scene::Scene;

/// Success: xy centres of the two cubes closer than this (m).
pub const SUCCESS_RADIUS: f32 = 0.025;

/// Reset distribution: both cubes uniform in the workspace padded by 0.12 m, more than
/// 0.12 m apart; yaws ~ U[−π/4, π/4).
pub fn sample(rng: &mut ChaCha8Rng) -> [ObjectPose; 2] {
    let pad = 2.4 * CUBE_SIZE;
    let xy = sample_separated(rng, &[pad, pad], &[0.0, pad]);
    let mut yaw = || FRAC_PI_2 * (rng.random::<f32>() - 0.5);
    let (ya, yb) = (yaw(), yaw());
    [
        ObjectPose::upright([xy[0][0], xy[0][1], 0.5 * CUBE_SIZE], ya),
        ObjectPose::upright([xy[1][0], xy[1][1], 0.5 * CUBE_SIZE], yb),
    ]
}

/// Not holding; the upper cube touches the lower one and not the table; xy centres within
/// [`SUCCESS_RADIUS`].
pub fn success(
    scene: &Scene,
    gripper: &Gripper,
    cubes: [RigidBodyHandle; 2],
    graspable: &[RigidBodyHandle],
) -> bool {
    if gripper.held(scene, graspable).is_some() {
        return false;
    }
    let pa = scene.world.bodies[cubes[0]].translation();
    let pb = scene.world.bodies[cubes[1]].translation();
    let (lower, upper, pl, pu) = if pa.z <= pb.z {
        (cubes[0], cubes[1], pa, pb)
    } else {
        (cubes[1], cubes[0], pb, pa)
    };
    scene.touching(upper, lower, TOUCH_TOLERANCE)
        && !scene.touching(upper, scene.table, TOUCH_TOLERANCE)
        && ((pu.x - pl.x).powi(2) + (pu.y - pl.y).powi(2)).sqrt() < SUCCESS_RADIUS
}
