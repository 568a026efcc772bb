//! Gripper-centred heightmap rasteriser.
//!
//! For every collider, the pixels under its bounding box are visited and the top of the
//! collider above each pixel centre is found analytically (a vertical line against a box's
//! slabs or a cylinder's quadric), so a frame costs a few thousand cheap evaluations instead
//! of one ray cast per pixel. [`crate::raycast`] keeps the ray-cast version as a test oracle.

use rapier3d::prelude::*;

use crate::scene::Scene;

/// Side of the square area an observation covers (m): workspace 0.3 m × view scale 1.5.
pub const VIEW_SIZE: f32 = 0.45;
/// Height of the camera plane above the gripper's grasp point (m).
pub const CAMERA_HEIGHT: f32 = 0.12;
/// Depths are clipped to [0, MAX_DEPTH] (m).
pub const MAX_DEPTH: f32 = 0.32;
/// Scale of the reference 8-bit encoding: u8 = depth · 255 / 0.4.
pub const U8_SCALE: f32 = 255.0 / 0.4;
/// Side of a painted finger square at 128 px (pixels); it scales with H.
pub const FINGER_SQUARE_PX_128: f32 = 6.0;
/// Smallest supported observation side (pixels): below it a finger square is under 1 px.
pub const MIN_SIZE: usize = 24;
/// Largest supported observation side (pixels).
pub const MAX_SIZE: usize = 1024;

/// The reference 8-bit encoding of a depth: `clip(depth, 0, 0.32) · 255 / 0.4`, rounded.
pub fn encode_depth(depth: f32) -> u8 {
    (depth.clamp(0.0, MAX_DEPTH) * U8_SCALE).round() as u8
}

/// Pixel geometry of a gripper-centred view: pixel `(row, col)` has its centre at
/// `((col + 0.5) − H/2, H/2 − (row + 0.5)) · res` from the gripper's xy.
#[derive(Debug, Clone, Copy)]
pub struct View {
    /// Image side H.
    pub size: usize,
    /// Metres per pixel.
    pub res: f32,
    /// Gripper xy.
    pub centre: [f32; 2],
    /// Height of the camera plane (m).
    pub camera_z: f32,
}

impl View {
    /// The view of a gripper at `grasp_point`.
    pub fn new(size: usize, grasp_point: [f32; 3]) -> Self {
        Self {
            size,
            res: VIEW_SIZE / size as f32,
            centre: [grasp_point[0], grasp_point[1]],
            camera_z: grasp_point[2] + CAMERA_HEIGHT,
        }
    }

    /// Offset of a column's pixel centres from the gripper along x (m).
    #[inline]
    pub fn col_offset(&self, col: usize) -> f32 {
        ((col as f32 + 0.5) - 0.5 * self.size as f32) * self.res
    }

    /// Offset of a row's pixel centres from the gripper along y (m).
    #[inline]
    pub fn row_offset(&self, row: usize) -> f32 {
        (0.5 * self.size as f32 - (row as f32 + 0.5)) * self.res
    }

    /// Inclusive pixel ranges `(rows, cols)` whose centres may lie inside `aabb`, or `None`.
    fn pixel_range(&self, aabb: &Aabb) -> Option<([usize; 2], [usize; 2])> {
        let h = 0.5 * self.size as f32;
        let to_col = |x: f32| (x - self.centre[0]) / self.res + h - 0.5;
        let to_row = |y: f32| h - 0.5 - (y - self.centre[1]) / self.res;
        let c0 = to_col(aabb.mins.x).ceil().max(0.0);
        let c1 = to_col(aabb.maxs.x).floor().min(self.size as f32 - 1.0);
        let r0 = to_row(aabb.maxs.y).ceil().max(0.0);
        let r1 = to_row(aabb.mins.y).floor().min(self.size as f32 - 1.0);
        (c0 <= c1 && r0 <= r1).then_some(([r0 as usize, r1 as usize], [c0 as usize, c1 as usize]))
    }
}

/// The highest z at which the vertical line through world `(x, y)` meets a solid, or `None`.
enum TopSurface {
    Cuboid {
        pose: Pose,
        half: Vector,
    },
    Cylinder {
        pose: Pose,
        half_height: f32,
        radius: f32,
    },
    Other {
        pose: Pose,
    },
}

/// Intersects `lo..hi` with the `t` range where `|a + t d| ≤ h`; false if empty.
#[inline]
fn slab(a: f32, d: f32, h: f32, lo: &mut f32, hi: &mut f32) -> bool {
    if d.abs() < 1e-9 {
        return a.abs() <= h;
    }
    let inv = 1.0 / d;
    let (t1, t2) = ((-h - a) * inv, (h - a) * inv);
    let (t1, t2) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
    *lo = lo.max(t1);
    *hi = hi.min(t2);
    *lo <= *hi
}

impl TopSurface {
    #[inline]
    fn top(&self, shape: &dyn Shape, x: f32, y: f32) -> Option<f32> {
        match self {
            Self::Cuboid { pose, half } => {
                // Line (x, y, t) in local coordinates: a + t d.
                let a = pose.inverse_transform_point(Vector::new(x, y, 0.0));
                let d = pose.inverse_transform_vector(Vector::Z);
                let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
                (slab(a.x, d.x, half.x, &mut lo, &mut hi)
                    && slab(a.y, d.y, half.y, &mut lo, &mut hi)
                    && slab(a.z, d.z, half.z, &mut lo, &mut hi))
                .then_some(hi)
            }
            Self::Cylinder {
                pose,
                half_height,
                radius,
            } => {
                let a = pose.inverse_transform_point(Vector::new(x, y, 0.0));
                let d = pose.inverse_transform_vector(Vector::Z);
                let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
                if !slab(a.y, d.y, *half_height, &mut lo, &mut hi) {
                    return None;
                }
                let qa = d.x * d.x + d.z * d.z;
                let qb = 2.0 * (a.x * d.x + a.z * d.z);
                let qc = a.x * a.x + a.z * a.z - radius * radius;
                if qa < 1e-12 {
                    return (qc <= 0.0).then_some(hi);
                }
                let disc = qb * qb - 4.0 * qa * qc;
                if disc < 0.0 {
                    return None;
                }
                let s = disc.sqrt();
                lo = lo.max((-qb - s) / (2.0 * qa));
                hi = hi.min((-qb + s) / (2.0 * qa));
                (lo <= hi).then_some(hi)
            }
            Self::Other { pose } => {
                let ray = Ray::new(Vector::new(x, y, 10.0), Vector::NEG_Z);
                shape.cast_ray(pose, &ray, 20.0, true).map(|toi| 10.0 - toi)
            }
        }
    }
}

/// Renders the depth image of `scene` seen from `view` into `out` (`H·H`, row-major),
/// skipping the colliders of `hidden` bodies (the gripper) and treating the table body as
/// the plane z = 0. Depths are clipped to [0, [`MAX_DEPTH`]].
pub fn render_depth(scene: &Scene, view: &View, hidden: &[RigidBodyHandle], out: &mut [f32]) {
    let n = view.size;
    assert_eq!(out.len(), n * n, "depth buffer must hold H·H values");
    out.fill(view.camera_z.clamp(0.0, MAX_DEPTH));
    for (_, collider) in scene.world.colliders.iter() {
        let Some(parent) = collider.parent() else {
            continue;
        };
        if parent == scene.table || hidden.contains(&parent) {
            continue;
        }
        let shape = collider.shape();
        let pose = *collider.position();
        let Some(([r0, r1], [c0, c1])) = view.pixel_range(&shape.compute_aabb(&pose)) else {
            continue;
        };
        let surface = if let Some(c) = shape.as_cuboid() {
            TopSurface::Cuboid {
                pose,
                half: c.half_extents,
            }
        } else if let Some(c) = shape.as_cylinder() {
            TopSurface::Cylinder {
                pose,
                half_height: c.half_height,
                radius: c.radius,
            }
        } else {
            TopSurface::Other { pose }
        };
        for row in r0..=r1 {
            let y = view.centre[1] + view.row_offset(row);
            let line = &mut out[row * n..(row + 1) * n];
            for (col, px) in line.iter_mut().enumerate().take(c1 + 1).skip(c0) {
                let x = view.centre[0] + view.col_offset(col);
                if let Some(top) = surface.top(shape, x, y) {
                    let d = (view.camera_z - top).clamp(0.0, MAX_DEPTH);
                    if d < *px {
                        *px = d;
                    }
                }
            }
        }
    }
}

/// Paints the two finger squares (value 0) into `out`: squares of side 6 px at 128 px
/// (scaled with H), centred `offsets[i]` metres from the image centre along the closing axis
/// (world y rotated by `yaw`), rotated by `yaw` — so the image shows yaw and opening.
pub fn paint_fingers(view: &View, yaw: f32, offsets: [f32; 2], out: &mut [f32]) {
    let n = view.size;
    let half = 0.5 * FINGER_SQUARE_PX_128 * (n as f32 / 128.0) * view.res;
    let (s, c) = yaw.sin_cos();
    // Closing axis = R(yaw)·e_y = (−sin, cos).
    for (i, sign) in [1.0f32, -1.0].into_iter().enumerate() {
        let (fx, fy) = (-s * sign * offsets[i], c * sign * offsets[i]);
        let reach = half * std::f32::consts::SQRT_2;
        let cols = (((fx - reach) / view.res + 0.5 * n as f32 - 0.5)
            .ceil()
            .max(0.0) as usize)
            ..=(((fx + reach) / view.res + 0.5 * n as f32 - 0.5)
                .floor()
                .min(n as f32 - 1.0)
                .max(0.0) as usize);
        let rows = ((0.5 * n as f32 - 0.5 - (fy + reach) / view.res)
            .ceil()
            .max(0.0) as usize)
            ..=((0.5 * n as f32 - 0.5 - (fy - reach) / view.res)
                .floor()
                .min(n as f32 - 1.0)
                .max(0.0) as usize);
        for row in rows {
            let v = view.row_offset(row) - fy;
            for col in cols.clone() {
                let u = view.col_offset(col) - fx;
                // Rotate (u, v) by −yaw into the finger's frame.
                let (lu, lv) = (c * u + s * v, -s * u + c * v);
                if lu.abs() <= half && lv.abs() <= half {
                    out[row * n + col] = 0.0;
                }
            }
        }
    }
}
