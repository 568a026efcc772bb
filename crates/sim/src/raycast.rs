//! Ray-cast heightmap: one downward ray per pixel through rapier's query pipeline. Far
//! slower than [`crate::render`]; kept as the oracle the rasteriser is tested against.

use rapier3d::prelude::*;

use crate::render::{MAX_DEPTH, View};
use crate::scene::Scene;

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
