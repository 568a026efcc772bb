//! The side-view RGB-D observation of the paper's appendix (the "latent symmetry" setting):
//! a fixed, skewed pinhole camera ([`SideCamera`]) looking at the workspace from beyond its
//! far edge, rendering colour and depth.
//!
//! Unlike the top-down heightmap ([`crate::render`]), the camera does not follow the
//! gripper, a rotation of the scene about the vertical axis is not an image rotation, and
//! the gripper (pads, and the palm and wrist, which have no collider) is drawn as geometry
//! instead of being hidden and painted.
//!
//! # How it renders
//! Like the heightmap rasteriser: for every collider (every part of a compound), the pixels
//! whose centres may see it — the bounding rectangle of its oriented box's eight projected
//! corners — are visited, and the pixel's ray is intersected with the shape in the shape's
//! own frame (a box's slabs, a cylinder's quadric and end slab; any other shape through
//! parry's ray cast). The ray direction is affine in the pixel's image-plane coordinates,
//! so it costs a few multiply-adds per pixel; the nearest hit wins. The table is the plane
//! z = 0 (its 2 m × 2 m top fills the whole image). [`crate::raycast::raycast_side_depth`]
//! is the per-pixel ray-cast oracle it is tested against.
//!
//! # Colour
//! Each surface has a fixed base colour ([`colours`]: table grey, cubes red and green, bowl
//! blue, cabinet dark and drawer light wood, handle metal grey, gripper dark grey), shaded
//! by a fixed directional light (Lambert: `AMBIENT + DIFFUSE · max(0, n·L)`, [`LIGHT`]), so
//! the image depends on the scene's state alone. Values lie in [0, 1].
//!
//! # No hit
//! A pixel whose ray meets nothing within `far` gets depth `far` (3 m: what a cleared
//! OpenGL depth buffer linearises to) and colour [`colours::BACKGROUND`]; with the default
//! camera every ray meets the table, so this does not happen in the tasks' scenes. Surfaces
//! nearer than `near` (0.1 m) are dropped; nothing in the workspace comes within 0.4 m of
//! the eye.

pub mod camera;

use rapier3d::prelude::*;

pub use camera::SideCamera;

use crate::scene::Scene;

/// An RGB colour, components in [0, 1].
pub type Rgb = [f32; 3];

/// The fixed base colours of the side view.
pub mod colours {
    use super::Rgb;
    /// The table (plane z = 0).
    pub const TABLE: Rgb = [0.62, 0.62, 0.6];
    /// Pixels that see nothing (none with the default camera).
    pub const BACKGROUND: Rgb = [0.7, 0.8, 0.9];
    /// A collider the palette does not name.
    pub const DEFAULT: Rgb = [0.8, 0.8, 0.8];
    /// Block in bowl's cube; block stacking's cube A.
    pub const CUBE_RED: Rgb = [0.85, 0.15, 0.12];
    /// Block stacking's cube B.
    pub const CUBE_GREEN: Rgb = [0.15, 0.7, 0.2];
    /// The bowl.
    pub const BOWL_BLUE: Rgb = [0.2, 0.38, 0.85];
    /// The cabinet (dark wood).
    pub const CABINET_WOOD: Rgb = [0.5, 0.32, 0.17];
    /// The drawer box (light wood).
    pub const DRAWER_WOOD: Rgb = [0.8, 0.6, 0.38];
    /// The drawer's handle bar and standoffs (metal).
    pub const HANDLE_METAL: Rgb = [0.78, 0.78, 0.82];
    /// The gripper: pads, palm and wrist.
    pub const GRIPPER: Rgb = [0.22, 0.22, 0.25];
}

/// Unit direction toward the light (world), (0.5, 0.3, 1)/‖…‖: above, slightly toward the
/// camera and +y, so top faces, faces toward the camera and the two sideways faces all shade
/// differently.
pub const LIGHT: [f32; 3] = [0.431_934_2, 0.259_160_5, 0.863_868_4];
/// Ambient share of the shading.
pub const AMBIENT: f32 = 0.4;
/// Diffuse share of the shading (AMBIENT + DIFFUSE = 1: a face toward the light shows its
/// base colour).
pub const DIFFUSE: f32 = 0.6;

/// Which colour each collider is drawn in: a collider entry wins over its body's entry,
/// anything unnamed is [`colours::DEFAULT`], the table body is [`Palette::table`].
#[derive(Debug, Clone, PartialEq)]
pub struct Palette {
    /// Colour of the table plane.
    pub table: Rgb,
    /// Colours by body.
    pub bodies: Vec<(RigidBodyHandle, Rgb)>,
    /// Colours by collider (overriding their body's).
    pub colliders: Vec<(ColliderHandle, Rgb)>,
}

impl Default for Palette {
    fn default() -> Self {
        Self {
            table: colours::TABLE,
            bodies: Vec::new(),
            colliders: Vec::new(),
        }
    }
}

impl Palette {
    /// The base colour of `collider` (attached to `parent`).
    pub fn colour(&self, handle: ColliderHandle, parent: Option<RigidBodyHandle>) -> Rgb {
        if let Some(&(_, c)) = self.colliders.iter().find(|(h, _)| *h == handle) {
            return c;
        }
        parent
            .and_then(|p| self.bodies.iter().find(|(b, _)| *b == p))
            .map_or(colours::DEFAULT, |&(_, c)| c)
    }
}

/// A box drawn without being a collider (the gripper's palm and wrist, which the physics
/// leaves out).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prop {
    /// Pose of the box's centre in the world.
    pub pose: Pose,
    /// Half extents along the box's local axes (m).
    pub half_extents: [f32; 3],
    /// Base colour.
    pub colour: Rgb,
}

/// A rendered side-view image.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdImage {
    /// Image side H.
    pub size: usize,
    /// Colour, `3·H·H` values in [0, 1], channel-major (R plane, G plane, B plane), each
    /// plane row-major with row 0 at the top.
    pub rgb: Vec<f32>,
    /// Depth along the optical axis (m), `H·H`, row-major.
    pub depth: Vec<f32>,
}

/// Renders `scene` through `camera`: every collider (the table body as the plane z = 0) and
/// `props`, coloured by `palette`.
pub fn render(scene: &Scene, camera: &SideCamera, palette: &Palette, props: &[Prop]) -> RgbdImage {
    let n = camera.size;
    let mut image = RgbdImage {
        size: n,
        rgb: vec![0.0; 3 * n * n],
        depth: vec![0.0; n * n],
    };
    render_into(
        scene,
        camera,
        palette,
        props,
        &mut image.rgb,
        &mut image.depth,
    );
    image
}

/// [`render`] into caller buffers: `rgb` (`3·H·H`) and `depth` (`H·H`), overwritten.
pub fn render_into(
    scene: &Scene,
    camera: &SideCamera,
    palette: &Palette,
    props: &[Prop],
    rgb: &mut [f32],
    depth: &mut [f32],
) {
    let n = camera.size;
    assert_eq!(rgb.len(), 3 * n * n, "colour buffer must hold 3·H·H values");
    assert_eq!(depth.len(), n * n, "depth buffer must hold H·H values");
    let mut target = Target::new(camera, rgb, depth);
    target.draw_table(palette.table);
    for (handle, collider) in scene.world.colliders.iter() {
        let Some(parent) = collider.parent() else {
            continue;
        };
        if parent == scene.table {
            continue;
        }
        let colour = palette.colour(handle, Some(parent));
        let (shape, pose) = (collider.shape(), collider.position());
        match shape.as_compound() {
            Some(compound) => {
                for (local, part) in compound.shapes() {
                    target.draw_shape(part.as_ref(), &(*pose * *local), colour);
                }
            }
            None => target.draw_shape(shape, pose, colour),
        }
    }
    for prop in props {
        let [x, y, z] = prop.half_extents;
        target.draw_shape(&Cuboid::new(Vector::new(x, y, z)), &prop.pose, prop.colour);
    }
}

/// Lambert shading of base colour `colour` on a surface whose unit normal n has n · LIGHT = `nl`.
#[inline]
fn shade(colour: Rgb, nl: f32) -> Rgb {
    let k = AMBIENT + DIFFUSE * nl.max(0.0);
    colour.map(|c| (c * k).clamp(0.0, 1.0))
}

/// The image being drawn, and the camera quantities every shape needs.
struct Target<'a> {
    n: usize,
    eye: Vector,
    forward: Vector,
    right: Vector,
    up: Vector,
    near: f32,
    far: f32,
    /// Image-plane coordinates (at unit depth) of the columns' and rows' pixel centres.
    xs: Vec<f32>,
    ys: Vec<f32>,
    camera: &'a SideCamera,
    rgb: &'a mut [f32],
    depth: &'a mut [f32],
}

impl<'a> Target<'a> {
    fn new(camera: &'a SideCamera, rgb: &'a mut [f32], depth: &'a mut [f32]) -> Self {
        let frame = camera.frame();
        Self {
            n: camera.size,
            eye: Vector::from(camera.eye),
            forward: Vector::from(frame.forward),
            right: Vector::from(frame.right),
            up: Vector::from(frame.up),
            near: camera.near,
            far: camera.far,
            xs: camera.column_coords(),
            ys: camera.row_coords(),
            camera,
            rgb,
            depth,
        }
    }

    #[inline]
    fn put(&mut self, i: usize, depth: f32, colour: Rgb) {
        let nn = self.n * self.n;
        self.depth[i] = depth;
        self.rgb[i] = colour[0];
        self.rgb[nn + i] = colour[1];
        self.rgb[2 * nn + i] = colour[2];
    }

    /// Fills every pixel with the plane z = 0, or the background where the ray misses it
    /// within `far`.
    fn draw_table(&mut self, colour: Rgb) {
        let lit = shade(colour, LIGHT[2]);
        let ez = self.eye.z;
        for row in 0..self.n {
            let base = self.forward + self.up * self.ys[row];
            for col in 0..self.n {
                let dz = base.z + self.right.z * self.xs[col];
                // eye + λ·d reaches z = 0 at λ = −eye_z / d_z (in front only if d_z < 0).
                let lambda = if dz < 0.0 { -ez / dz } else { f32::INFINITY };
                let i = row * self.n + col;
                if lambda >= self.near && lambda <= self.far {
                    self.put(i, lambda, lit);
                } else {
                    self.put(i, self.far, colours::BACKGROUND);
                }
            }
        }
    }

    /// Inclusive pixel ranges `(rows, cols)` whose centres may see a box of half extents `h`
    /// at `pose`: the bounding rectangle of its projected corners, or the whole image when
    /// a corner is not in front of the near plane.
    fn pixel_range(&self, pose: &Pose, h: Vector) -> Option<([usize; 2], [usize; 2])> {
        let (mut c0, mut c1, mut r0, mut r1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
        for k in 0..8 {
            let sign = |bit: usize| if k & bit == 0 { -1.0 } else { 1.0 };
            let corner = pose * Vector::new(sign(1) * h.x, sign(2) * h.y, sign(4) * h.z);
            match self.camera.project(corner.into()) {
                Some([c, r, z]) if z >= self.near => {
                    c0 = c0.min(c);
                    c1 = c1.max(c);
                    r0 = r0.min(r);
                    r1 = r1.max(r);
                }
                _ => {
                    let last = self.n - 1;
                    return Some(([0, last], [0, last]));
                }
            }
        }
        // Pixel (r, c) has its centre at (c + 0.5, r + 0.5); a 0.01 px margin keeps rounding
        // of the projection from dropping a pixel whose centre sits on the silhouette.
        let m = 0.5 + 0.01;
        let last = (self.n - 1) as f32;
        let (c0, c1) = (
            (c0 - m).ceil().max(0.0),
            (c1 - 0.5 + 0.01).floor().min(last),
        );
        let (r0, r1) = (
            (r0 - m).ceil().max(0.0),
            (r1 - 0.5 + 0.01).floor().min(last),
        );
        (c0 <= c1 && r0 <= r1).then_some(([r0 as usize, r1 as usize], [c0 as usize, c1 as usize]))
    }

    /// Draws one convex shape at `pose` in base colour `colour` over what the image holds.
    fn draw_shape(&mut self, shape: &dyn Shape, pose: &Pose, colour: Rgb) {
        let local = Local::new(self, pose);
        if let Some(c) = shape.as_cuboid() {
            let h = c.half_extents;
            let Some(range) = self.pixel_range(pose, h) else {
                return;
            };
            // The six faces' shaded colours, indexed 2·axis + (0 for +, 1 for −).
            let faces: [Rgb; 6] = std::array::from_fn(|f| {
                let sign = if f % 2 == 0 { 1.0 } else { -1.0 };
                let mut n = [0.0; 3];
                n[f / 2] = sign;
                shade(colour, local.light.dot(Vector::from(n)))
            });
            self.fill(range, &local, |o, d| {
                box_hit(o, d, h).map(|(t, face)| (t, faces[face]))
            });
        } else if let Some(c) = shape.as_cylinder() {
            let (r, hh) = (c.radius, c.half_height);
            let Some(range) = self.pixel_range(pose, Vector::new(r, hh, r)) else {
                return;
            };
            let light = local.light;
            self.fill(range, &local, |o, d| {
                cylinder_hit(o, d, r, hh).map(|(t, n)| (t, shade(colour, light.dot(n))))
            });
        } else {
            let aabb = shape.compute_local_aabb();
            let (centre, half) = (aabb.center(), aabb.half_extents());
            let Some(range) = self.pixel_range(&(*pose * Pose::from_translation(centre)), half)
            else {
                return;
            };
            let light = local.light;
            let far = self.far;
            // In the local frame: parry's time of impact is in units of the (axially
            // normalised) direction, hence the depth itself.
            self.fill(range, &local, |o, d| {
                shape
                    .cast_local_ray_and_get_normal(&Ray::new(o, d), far, true)
                    .map(|hit| (hit.time_of_impact, shade(colour, light.dot(hit.normal))))
            });
        }
    }

    /// Visits the pixels of `range` and keeps `hit(origin, dir)` (local-frame eye and pixel
    /// ray, returning depth and shaded colour) where it is nearer than what is there.
    fn fill(
        &mut self,
        ([r0, r1], [c0, c1]): ([usize; 2], [usize; 2]),
        local: &Local,
        hit: impl Fn(Vector, Vector) -> Option<(f32, Rgb)>,
    ) {
        for row in r0..=r1 {
            let base = local.forward + local.up * self.ys[row];
            for col in c0..=c1 {
                let d = base + local.right * self.xs[col];
                let i = row * self.n + col;
                if let Some((t, colour)) = hit(local.eye, d)
                    && t >= self.near
                    && t < self.depth[i]
                {
                    self.put(i, t, colour);
                }
            }
        }
    }
}

/// The camera (eye, axes) and the light in a shape's local frame.
struct Local {
    eye: Vector,
    forward: Vector,
    right: Vector,
    up: Vector,
    light: Vector,
}

impl Local {
    fn new(target: &Target<'_>, pose: &Pose) -> Self {
        let inv = pose.rotation.inverse();
        Self {
            eye: inv * (target.eye - pose.translation),
            forward: inv * target.forward,
            right: inv * target.right,
            up: inv * target.up,
            light: inv * Vector::from(LIGHT),
        }
    }
}

/// Where the ray `o + t·d` enters the box `|x| ≤ h` (slab test): `t` and the face entered
/// (2·axis, + 1 for the negative side), or `None` if it misses or starts inside.
#[inline]
fn box_hit(o: Vector, d: Vector, h: Vector) -> Option<(f32, usize)> {
    let inv = d.recip();
    let t1 = (-h - o) * inv;
    let t2 = (h - o) * inv;
    let lo = t1.min(t2);
    let hi = t1.max(t2);
    let t_in = lo.max_element();
    let t_out = hi.min_element();
    // Written so that a NaN (a ray along a slab's boundary plane) is a miss.
    let hit = t_in <= t_out && t_in > 0.0;
    if !hit {
        return None;
    }
    let axis = if lo.x == t_in {
        0
    } else if lo.y == t_in {
        1
    } else {
        2
    };
    // Entering through the + face means travelling toward −.
    let negative_side = d[axis] > 0.0;
    Some((t_in, 2 * axis + usize::from(negative_side)))
}

/// Where the ray `o + t·d` enters the cylinder of radius `r` about the local y axis,
/// `|y| ≤ hh`: `t` and the outward unit normal there, or `None`.
#[inline]
fn cylinder_hit(o: Vector, d: Vector, r: f32, hh: f32) -> Option<(f32, Vector)> {
    // The end slab |y| ≤ hh.
    let (y_in, y_out) = if d.y.abs() < 1e-12 {
        if o.y.abs() > hh {
            return None;
        }
        (f32::NEG_INFINITY, f32::INFINITY)
    } else {
        let (a, b) = ((-hh - o.y) / d.y, (hh - o.y) / d.y);
        (a.min(b), a.max(b))
    };
    // The infinite cylinder x² + z² ≤ r².
    let qa = d.x * d.x + d.z * d.z;
    let qb = o.x * d.x + o.z * d.z;
    let qc = o.x * o.x + o.z * o.z - r * r;
    let (q_in, q_out) = if qa < 1e-12 {
        if qc > 0.0 {
            return None;
        }
        (f32::NEG_INFINITY, f32::INFINITY)
    } else {
        let disc = qb * qb - qa * qc;
        if disc < 0.0 {
            return None;
        }
        let s = disc.sqrt();
        ((-qb - s) / qa, (-qb + s) / qa)
    };
    let (t_in, t_out) = (y_in.max(q_in), y_out.min(q_out));
    // Written so that a NaN (a ray along a slab's boundary plane) is a miss.
    let hit = t_in <= t_out && t_in > 0.0;
    if !hit {
        return None;
    }
    let normal = if y_in >= q_in {
        Vector::new(0.0, -d.y.signum(), 0.0)
    } else {
        let p = o + d * t_in;
        Vector::new(p.x / r, 0.0, p.z / r)
    };
    Some((t_in, normal))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_light_is_a_unit_vector() {
        let l = Vector::from(LIGHT);
        assert!((l.length() - 1.0).abs() < 1e-6);
        assert!((l - Vector::new(0.5, 0.3, 1.0).normalize()).length() < 1e-6);
    }

    #[test]
    fn slab_and_quadric_hits() {
        let h = Vector::new(0.1, 0.2, 0.3);
        // Straight down onto the top face.
        let (t, face) = box_hit(Vector::new(0.0, 0.0, 1.0), Vector::NEG_Z, h).unwrap();
        assert!((t - 0.7).abs() < 1e-6 && face == 4);
        // From −x through the −x face.
        let (t, face) = box_hit(Vector::new(-1.0, 0.0, 0.0), Vector::X * 2.0, h).unwrap();
        assert!((t - 0.45).abs() < 1e-6 && face == 1);
        assert!(box_hit(Vector::new(0.0, 1.0, 1.0), Vector::NEG_Z, h).is_none());
        // Cylinder about y: the side from +x, the top cap from above.
        let (t, n) = cylinder_hit(Vector::new(1.0, 0.0, 0.0), Vector::NEG_X, 0.5, 0.1).unwrap();
        assert!((t - 0.5).abs() < 1e-6 && (n - Vector::X).length() < 1e-6);
        let (t, n) = cylinder_hit(Vector::new(0.2, 1.0, 0.0), Vector::NEG_Y, 0.5, 0.1).unwrap();
        assert!((t - 0.9).abs() < 1e-6 && (n - Vector::Y).length() < 1e-6);
        assert!(cylinder_hit(Vector::new(0.6, 1.0, 0.0), Vector::NEG_Y, 0.5, 0.1).is_none());
    }
}
