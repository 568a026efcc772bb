//! Ray-cast images: one ray per pixel through rapier's query pipeline. Far slower than the
//! rasterisers ([`crate::render`], [`crate::side_view`]); kept as the oracles they are tested
//! against.

use rapier3d::prelude::*;

use crate::render::{MAX_DEPTH, View};
use crate::scene::Scene;
use crate::side_view::SideCamera;

/// Renders the same depth image as [`crate::render::render_depth`] by ray casting. Refreshes
/// the broad phase first (so it sees the current poses), hence `&mut`.
pub fn raycast_depth(scene: &mut Scene, view: &View, hidden: &[RigidBodyHandle]) -> Vec<f32> {
    scene.world.detect_collisions(&(), &());
    let n = view.size;
    let mut out = vec![0.0; n * n];
    let predicate =
        |_: ColliderHandle, c: &Collider| c.parent().is_some_and(|p| !hidden.contains(&p));
    let filter = QueryFilter::default().predicate(&predicate);
    let query = scene.world.query_pipeline_with_filter(filter);
    let start = view.camera_z + 1.0;
    for row in 0..n {
        for col in 0..n {
            let origin = Vector::new(
                view.centre[0] + view.col_offset(col),
                view.centre[1] + view.row_offset(row),
                start,
            );
            let ray = Ray::new(origin, Vector::NEG_Z);
            let depth = match query.cast_ray(&ray, 10.0, true) {
                Some((_, toi)) => toi - 1.0,
                None => MAX_DEPTH,
            };
            out[row * n + col] = depth.clamp(0.0, MAX_DEPTH);
        }
    }
    out
}

/// Side count of the polygons that stand in for cylinders in [`raycast_side_depth`]: their
/// faces lie within 1 µm of a 5 cm-radius cylinder.
const CYLINDER_SUBDIVISIONS: u32 = 512;

/// The side view's depth image by ray casting (colliders only: no drawn-only props such as
/// the palm; the table as its collider): for every pixel a unit ray from the eye through the
/// pixel centre, cast with parry (which rapier's query pipeline runs) against every collider
/// and compound part, its hit distance converted to depth along the optical axis
/// (distance × cos of the ray's angle to the axis); `far` where nothing is hit within `far`
/// along the axis.
///
/// Without the broad phase (refreshing it would touch the physics state). A cylinder is cast
/// against as a triangle mesh of [`CYLINDER_SUBDIVISIONS`] sides: parry's own cylinder ray
/// cast (a support-map iteration) is off by up to centimetres on oblique rays through the
/// bowl's base disc.
pub fn raycast_side_depth(scene: &Scene, camera: &SideCamera) -> Vec<f32> {
    let mut parts: Vec<(Pose, SharedShape)> = Vec::new();
    let mut push = |pose: Pose, shape: &SharedShape| {
        let shape = match shape.as_cylinder() {
            Some(c) => {
                let (vertices, indices) = c.to_trimesh(CYLINDER_SUBDIVISIONS);
                SharedShape::trimesh(vertices, indices).expect("a cylinder's mesh is valid")
            }
            None => shape.clone(),
        };
        parts.push((pose, shape));
    };
    for (_, collider) in scene.world.colliders.iter() {
        let pose = *collider.position();
        match collider.shape().as_compound() {
            Some(compound) => {
                for (local, part) in compound.shapes() {
                    push(pose * *local, part);
                }
            }
            None => push(pose, collider.shared_shape()),
        }
    }
    let n = camera.size;
    let forward = Vector::from(camera.frame().forward);
    let eye = Vector::from(camera.eye);
    let mut out = vec![camera.far; n * n];
    for row in 0..n {
        for col in 0..n {
            let dir = Vector::from(camera.pixel_ray(row, col)).normalize();
            let cos = dir.dot(forward);
            let ray = Ray::new(eye, dir);
            let nearest = parts
                .iter()
                .filter_map(|(pose, shape)| shape.cast_ray(pose, &ray, camera.far / cos, true))
                .fold(f32::INFINITY, f32::min);
            if nearest.is_finite() {
                out[row * n + col] = nearest * cos;
            }
        }
    }
    out
}
