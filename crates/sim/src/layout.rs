//! [`SceneLayout`]: a scene as plain numbers — object poses, drawer extension and gripper
//! state — so a scene can be recorded, rebuilt ([`crate::Env::reset_to`]) and rotated about
//! the gripper's vertical axis, which is how the tests check that the symmetry the networks
//! rely on is really in the data.

use serde::{Deserialize, Serialize};

use crate::TaskKind;
use crate::gripper::{GripperState, wrap_angle};

/// Rounding slack accepted on the drawer extension (m) and the gripper opening (ratio): a
/// value measured from the physics can land a rounding error outside its range (a closed
/// drawer reads −4e-9 m); [`crate::Env::reset_to`] clamps such values into range.
pub const LAYOUT_TOLERANCE: f32 = 1e-6;

/// Pose of one rigid object: position (m) and orientation as a unit quaternion `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObjectPose {
    /// Position of the body origin in the world (m).
    pub position: [f32; 3],
    /// Orientation quaternion `[x, y, z, w]`.
    pub rotation: [f32; 4],
}

impl ObjectPose {
    /// An upright pose at `position` with yaw `yaw` (rad).
    pub fn upright(position: [f32; 3], yaw: f32) -> Self {
        let (s, c) = (0.5 * yaw).sin_cos();
        Self {
            position,
            rotation: [0.0, 0.0, s, c],
        }
    }

    /// Yaw of the body's x axis about +z (rad, in (−π, π]).
    pub fn yaw(&self) -> f32 {
        let [x, y, z, w] = self.rotation;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }
}

/// Everything needed to rebuild a scene at rest: which task, where its objects are, how far
/// the drawer is out, and the gripper's pose and opening.
///
/// Object order per task: drawer opening `[cabinet]`; block in bowl `[cube, bowl]`; block
/// stacking `[cube_a, cube_b]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneLayout {
    /// The task the objects belong to.
    pub task: TaskKind,
    /// Gripper pose and opening.
    pub gripper: GripperState,
    /// Object poses in the task's order (above).
    pub objects: Vec<ObjectPose>,
    /// How far the drawer is pulled out (m); 0 for the other tasks.
    pub drawer_extension: f32,
}

impl SceneLayout {
    /// The same scene rotated by `theta` (rad, counter-clockwise seen from above) about the
    /// vertical axis through the gripper: object positions turn about the gripper's xy, every
    /// orientation (the gripper's yaw included) gains `theta`. The gripper-centred
    /// observation of the result is the original observation rotated by `theta`.
    #[must_use]
    pub fn rotated_about_gripper(&self, theta: f32) -> Self {
        let [gx, gy, _] = self.gripper.position;
        let (s, c) = theta.sin_cos();
        let (hs, hc) = (0.5 * theta).sin_cos();
        let objects = self
            .objects
            .iter()
            .map(|o| {
                let [x, y, z] = o.position;
                let (dx, dy) = (x - gx, y - gy);
                let [qx, qy, qz, qw] = o.rotation;
                // q_rot * q with q_rot = (0, 0, hs, hc).
                let rotation = [
                    hc * qx - hs * qy,
                    hc * qy + hs * qx,
                    hc * qz + hs * qw,
                    hc * qw - hs * qz,
                ];
                ObjectPose {
                    position: [gx + c * dx - s * dy, gy + s * dx + c * dy, z],
                    rotation,
                }
            })
            .collect();
        Self {
            task: self.task,
            gripper: GripperState {
                yaw: wrap_angle(self.gripper.yaw + theta),
                ..self.gripper
            },
            objects,
            drawer_extension: self.drawer_extension,
        }
    }

    /// Checks the layout fits `task`: the right number of objects, finite numbers, unit
    /// quaternions, an opening in [0, 1] and a drawer extension in [0, 0.2] m (each up to
    /// [`LAYOUT_TOLERANCE`]).
    pub fn validate(&self, task: TaskKind) -> Result<(), crate::SimError> {
        let bad = |reason: String| Err(crate::SimError::InvalidLayout { reason });
        if self.task != task {
            return bad(format!(
                "layout is for task {}, environment runs {task}",
                self.task
            ));
        }
        let expected = task.num_objects();
        if self.objects.len() != expected {
            return bad(format!(
                "{} objects for task {task}: expected {expected}",
                self.objects.len()
            ));
        }
        let g = &self.gripper;
        if !(g.position.iter().all(|v| v.is_finite()) && g.yaw.is_finite()) {
            return bad(format!("non-finite gripper state {g:?}"));
        }
        if !(-LAYOUT_TOLERANCE..=1.0 + LAYOUT_TOLERANCE).contains(&g.open_ratio) {
            return bad(format!(
                "gripper open ratio {}: expected [0, 1]",
                g.open_ratio
            ));
        }
        for (i, o) in self.objects.iter().enumerate() {
            let norm: f32 = o.rotation.iter().map(|v| v * v).sum();
            if !(o.position.iter().all(|v| v.is_finite()) && (norm - 1.0).abs() < 1e-3) {
                return bad(format!(
                    "object {i} pose {o:?}: expected finite numbers and a unit quaternion"
                ));
            }
        }
        let max = crate::tasks::drawer::MAX_EXTENSION;
        if !(-LAYOUT_TOLERANCE..=max + LAYOUT_TOLERANCE).contains(&self.drawer_extension) {
            return bad(format!(
                "drawer extension {} m: expected [0, {max}] m",
                self.drawer_extension
            ));
        }
        Ok(())
    }
}
