//! Gripper-centred heightmap rasteriser.
//!
//! For every collider (every part of a compound), the pixels under its bounding box are
//! visited and the top of the collider above each pixel centre is found analytically (a
//! vertical line against a box's slabs or a cylinder's quadric). The line's local
//! coordinates are affine in the pixel centre, so a box costs a few multiply-adds per pixel
//! in a branch-free loop instead of a ray cast. [`crate::raycast`] keeps the ray-cast version
//! as a test oracle.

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

/// One slab `|a| ≤ half` of a box, seen by the vertical line through a pixel centre: the
/// line's coordinate along the slab's axis is `a = ax·u + ay·v + a0 + z/inv` at world
/// height z, where `(u, v)` is the pixel centre relative to the collider's origin. All but
/// `u` and `v` is fixed per collider and frame, so a pixel costs a few multiply-adds.
#[derive(Debug, Clone, Copy)]
struct Slab {
    ax: f32,
    ay: f32,
    a0: f32,
    half: f32,
    /// `1 / d` for the slab coordinate's growth `d` per metre up, or 0 where the line runs
    /// (nearly) parallel to the slab.
    inv: f32,
}

impl Slab {
    /// The slab along local axis `axis` (half width `half`) of a collider whose inverse
    /// rotation maps world x, y, z to `ex`, `ey`, `ez`, its origin at height `origin_z`.
    fn new(axis: usize, [ex, ey, ez]: [Vector; 3], origin_z: f32, half: f32) -> Self {
        Self {
            ax: ex[axis],
            ay: ey[axis],
            a0: -origin_z * ez[axis],
            half,
            inv: inverse_or_zero(ez[axis]),
        }
    }

    /// Narrows the height interval `lo..hi` to where a line with slab coordinate `a` at
    /// z = 0 is inside the slab; false if it misses the slab.
    #[inline]
    fn clip(&self, a: f32, lo: &mut f32, hi: &mut f32) -> bool {
        if self.inv == 0.0 {
            return a.abs() <= self.half;
        }
        let (t1, t2) = ((-self.half - a) * self.inv, (self.half - a) * self.inv);
        let (t1, t2) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
        *lo = lo.max(t1);
        *hi = hi.min(t2);
        *lo <= *hi
    }
}

/// `1 / d`, or 0 for |d| < 1e-9 (a line parallel to the slab).
fn inverse_or_zero(d: f32) -> f32 {
    if d.abs() < 1e-9 { 0.0 } else { 1.0 / d }
}

/// How the top surface of one collider above a pixel centre is found.
enum TopSurface {
    /// A box: where the line leaves the intersection of its three slabs ([`draw_box`]).
    Cuboid([Slab; 3]),
    /// Any other shape, one pixel at a time.
    Curved(Curved),
}

/// Shapes whose top surface is found per pixel by [`Curved::top`].
enum Curved {
    /// A cylinder about its local y axis: local coordinates `au·u + av·v + a0` at z = 0,
    /// growing by `d` per metre up.
    Cylinder {
        au: Vector,
        av: Vector,
        a0: Vector,
        d: Vector,
        axis: Slab,
        radius: f32,
    },
    /// Anything else: a ray cast against the shape.
    Other { pose: Pose },
}

impl TopSurface {
    fn new(shape: &dyn Shape, pose: &Pose) -> Self {
        let inv = pose.rotation.inverse();
        let frame = [inv * Vector::X, inv * Vector::Y, inv * Vector::Z];
        let tz = pose.translation.z;
        if let Some(c) = shape.as_cuboid() {
            let h = c.half_extents;
            Self::Cuboid([
                Slab::new(0, frame, tz, h.x),
                Slab::new(1, frame, tz, h.y),
                Slab::new(2, frame, tz, h.z),
            ])
        } else if let Some(c) = shape.as_cylinder() {
            Self::Curved(Curved::Cylinder {
                au: frame[0],
                av: frame[1],
                a0: -tz * frame[2],
                d: frame[2],
                axis: Slab::new(1, frame, tz, c.half_height),
                radius: c.radius,
            })
        } else {
            Self::Curved(Curved::Other { pose: *pose })
        }
    }
}

impl Curved {
    /// The highest z at which the vertical line through `(u, v)` (relative to the collider's
    /// origin) meets `shape`, or `None`.
    #[inline]
    fn top(&self, shape: &dyn Shape, u: f32, v: f32) -> Option<f32> {
        match self {
            Self::Cylinder {
                au,
                av,
                a0,
                d,
                axis,
                radius,
            } => {
                let a = *au * u + *av * v + *a0;
                let (mut lo, mut hi) = (f32::NEG_INFINITY, f32::INFINITY);
                if !axis.clip(a.y, &mut lo, &mut hi) {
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
                let t = pose.translation;
                let ray = Ray::new(Vector::new(t.x + u, t.y + v, 10.0), Vector::NEG_Z);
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
    rasterise(scene, view, hidden, out);
}

/// [`render_depth`] into a new buffer (written once instead of zeroed, then filled).
pub fn render_depth_vec(scene: &Scene, view: &View, hidden: &[RigidBodyHandle]) -> Vec<f32> {
    let mut out = vec![view.camera_z.clamp(0.0, MAX_DEPTH); view.size * view.size];
    rasterise(scene, view, hidden, &mut out);
    out
}

/// Draws the top surface of every visible collider over what `out` holds.
fn rasterise(scene: &Scene, view: &View, hidden: &[RigidBodyHandle], out: &mut [f32]) {
    let n = view.size;
    // World x of each column's and y of each row's pixel centres.
    let xs: Vec<f32> = (0..n)
        .map(|c| view.centre[0] + view.col_offset(c))
        .collect();
    let ys: Vec<f32> = (0..n)
        .map(|r| view.centre[1] + view.row_offset(r))
        .collect();
    for (_, collider) in scene.world.colliders.iter() {
        let Some(parent) = collider.parent() else {
            continue;
        };
        if parent == scene.table || hidden.contains(&parent) {
            continue;
        }
        let (shape, pose) = (collider.shape(), collider.position());
        match shape.as_compound() {
            Some(compound) => {
                for (local, part) in compound.shapes() {
                    draw_shape(part.as_ref(), &(*pose * *local), view, &xs, &ys, out);
                }
            }
            None => draw_shape(shape, pose, view, &xs, &ys, out),
        }
    }
}

/// Draws one convex shape at `pose` (pixel centres at world `xs` × `ys`).
fn draw_shape(
    shape: &dyn Shape,
    pose: &Pose,
    view: &View,
    xs: &[f32],
    ys: &[f32],
    out: &mut [f32],
) {
    let Some(([r0, r1], [c0, c1])) = view.pixel_range(&shape.compute_aabb(pose)) else {
        return;
    };
    let region = Region {
        rows: r0..=r1,
        cols: c0..=c1,
        xs,
        ys,
        origin: [pose.translation.x, pose.translation.y],
        camera_z: view.camera_z,
        n: view.size,
    };
    match TopSurface::new(shape, pose) {
        TopSurface::Cuboid(slabs) => draw_box(&slabs, &region, out),
        TopSurface::Curved(surface) => region.draw(out, |u, v| surface.top(shape, u, v)),
    }
}

/// The pixels under one collider's bounding box and what is needed to visit them.
struct Region<'a> {
    rows: std::ops::RangeInclusive<usize>,
    cols: std::ops::RangeInclusive<usize>,
    /// World x of every column's and y of every row's pixel centres.
    xs: &'a [f32],
    ys: &'a [f32],
    /// The collider's origin in xy; `top` gets pixel centres relative to it.
    origin: [f32; 2],
    camera_z: f32,
    n: usize,
}

impl Region<'_> {
    /// Lowers every pixel to the depth of `top(u, v)` where that is nearer.
    fn draw(&self, out: &mut [f32], top: impl Fn(f32, f32) -> Option<f32>) {
        let (c0, c1) = (*self.cols.start(), *self.cols.end());
        for row in self.rows.clone() {
            let v = self.ys[row] - self.origin[1];
            let line = &mut out[row * self.n + c0..=row * self.n + c1];
            for (px, &x) in line.iter_mut().zip(&self.xs[c0..=c1]) {
                if let Some(top) = top(x - self.origin[0], v) {
                    let d = (self.camera_z - top).clamp(0.0, MAX_DEPTH);
                    if d < *px {
                        *px = d;
                    }
                }
            }
        }
    }
}

/// A box, with the loop specialised on which slabs the vertical lines run parallel to (an
/// upright box's side slabs), so that its body has no branches and vectorises.
fn draw_box(slabs: &[Slab; 3], region: &Region<'_>, out: &mut [f32]) {
    let parallel = slabs.map(|s| s.inv == 0.0);
    match parallel {
        [false, false, false] => draw_box_as::<false, false, false>(slabs, region, out),
        [true, false, false] => draw_box_as::<true, false, false>(slabs, region, out),
        [false, true, false] => draw_box_as::<false, true, false>(slabs, region, out),
        [false, false, true] => draw_box_as::<false, false, true>(slabs, region, out),
        [true, true, false] => draw_box_as::<true, true, false>(slabs, region, out),
        [true, false, true] => draw_box_as::<true, false, true>(slabs, region, out),
        [false, true, true] => draw_box_as::<false, true, true>(slabs, region, out),
        // A unit direction cannot be parallel to all three slabs.
        [true, true, true] => region.draw(out, |_, _| None),
    }
}

/// [`draw_box`] for one pattern of parallel slabs (`P0..P2`): the same arithmetic as
/// [`Slab::clip`], written as selects.
fn draw_box_as<const P0: bool, const P1: bool, const P2: bool>(
    slabs: &[Slab; 3],
    region: &Region<'_>,
    out: &mut [f32],
) {
    #[inline(always)]
    fn slab<const P: bool>(s: &Slab, a: f32, lo: &mut f32, hi: &mut f32, inside: &mut bool) {
        if P {
            *inside &= a.abs() <= s.half;
        } else {
            let (t1, t2) = ((-s.half - a) * s.inv, (s.half - a) * s.inv);
            *lo = lo.max(t1.min(t2));
            *hi = hi.min(t1.max(t2));
        }
    }
    let [s0, s1, s2] = slabs;
    let (c0, c1) = (*region.cols.start(), *region.cols.end());
    let camera_z = region.camera_z;
    for row in region.rows.clone() {
        let v = region.ys[row] - region.origin[1];
        let b = [s0.ay * v + s0.a0, s1.ay * v + s1.a0, s2.ay * v + s2.a0];
        let line = &mut out[row * region.n + c0..=row * region.n + c1];
        for (px, &x) in line.iter_mut().zip(&region.xs[c0..=c1]) {
            let u = x - region.origin[0];
            let (mut lo, mut hi, mut inside) = (f32::NEG_INFINITY, f32::INFINITY, true);
            slab::<P0>(s0, s0.ax * u + b[0], &mut lo, &mut hi, &mut inside);
            slab::<P1>(s1, s1.ax * u + b[1], &mut lo, &mut hi, &mut inside);
            slab::<P2>(s2, s2.ax * u + b[2], &mut lo, &mut hi, &mut inside);
            let d = (camera_z - hi).clamp(0.0, MAX_DEPTH);
            *px = if inside && lo <= hi && d < *px {
                d
            } else {
                *px
            };
        }
    }
}

/// How far a painted finger square reaches beyond its nominal half side (m). Where a nominal
/// edge falls exactly on a row of pixel centres (H = 64·odd, e.g. 64: a 3 px square whose
/// sides sit 1.5 px from its centre), the membership test of those pixels is a tie that the
/// rounding of a rotated pose would break either way, so the same scene turned by 90°
/// painted a different square. Growing the square by far more than that rounding (≤ 4e-8 m)
/// and far less than a pixel (≥ 4.4e-4 m) decides every such tie inward, on both sides.
pub const FINGER_TIE_MARGIN: f32 = 1e-6;

/// Paints the two finger squares (value 0) into `out`: squares of side 6 px at 128 px
/// (scaled with H), centred `offsets[i]` metres from the image centre along the closing axis
/// (world y rotated by `yaw`), rotated by `yaw` — so the image shows yaw and opening. A pixel
/// is painted when its centre lies in a square grown by [`FINGER_TIE_MARGIN`].
pub fn paint_fingers(view: &View, yaw: f32, offsets: [f32; 2], out: &mut [f32]) {
    let n = view.size;
    let half = 0.5 * FINGER_SQUARE_PX_128 * (n as f32 / 128.0) * view.res + FINGER_TIE_MARGIN;
    let (s, c) = yaw.sin_cos();
    // Pixels whose centres may lie in a square: its circumscribed box plus one pixel.
    let reach = half * std::f32::consts::SQRT_2 + view.res;
    // Closing axis = R(yaw)·e_y = (−sin, cos).
    for (i, sign) in [1.0f32, -1.0].into_iter().enumerate() {
        let (fx, fy) = (-s * sign * offsets[i], c * sign * offsets[i]);
        let (x, y) = (view.centre[0] + fx, view.centre[1] + fy);
        let bounds = Aabb::new(
            Vector::new(x - reach, y - reach, 0.0),
            Vector::new(x + reach, y + reach, 0.0),
        );
        let Some(([r0, r1], [c0, c1])) = view.pixel_range(&bounds) else {
            continue;
        };
        for row in r0..=r1 {
            let v = view.row_offset(row) - fy;
            for col in c0..=c1 {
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
