//! [`SideCamera`]: the fixed pinhole camera of the side view, as OpenGL's `lookAt` and
//! `perspective` (and PyBullet's `computeViewMatrix` / `computeProjectionMatrixFOV`) define
//! it.

use crate::tasks::WORKSPACE_CENTRE;

/// Eye position of the side camera relative to the workspace: x (m, absolute) and height
/// above the table (m); its y is the workspace centre's. The authors' camera: eye
/// (1, 0, 0.6) looking at the workspace centre (0.45, 0, 0) on the table.
pub const EYE_X: f32 = 1.0;
/// Eye height above the table (m).
pub const EYE_Z: f32 = 0.6;
/// The camera's up hint: world −x (the far side of the workspace is up in the image).
pub const UP: [f32; 3] = [-1.0, 0.0, 0.0];
/// Vertical (= horizontal: the image is square) field of view (degrees).
pub const FOV_Y_DEG: f32 = 40.0;
/// Near clipping distance along the optical axis (m).
pub const NEAR: f32 = 0.1;
/// Far clipping distance along the optical axis (m); also the depth of a pixel that sees
/// nothing.
pub const FAR: f32 = 3.0;

/// A pinhole camera with a square image of `size` pixels.
///
/// Image convention: pixel `(row, col)` has its centre at normalised device coordinates
/// `x = 2(col + 0.5)/H − 1`, `y = 1 − 2(row + 0.5)/H`, so row 0 is the **top** of the
/// image (the camera's up side), as in the image arrays PyBullet returns. The camera frame
/// is `lookAt`'s: forward `f = (target − eye)/|…|`, right `s = f × up / |…|`, up `u = s × f`.
/// For the default camera `s` is world +y (image columns grow with world y) and image up
/// leans toward world −x, away from the camera.
///
/// Depth convention: the distance along the optical axis `f` (eye-space −z), which is what
/// linearising an OpenGL depth-buffer value gives ([`SideCamera::depth_from_zbuffer`]); not
/// the Euclidean length of the ray.
///
/// # Example
/// ```
/// use equirl_sim::side_view::SideCamera;
/// let cam = SideCamera::new(128);
/// // The target (workspace centre on the table) projects to the image centre…
/// let [col, row, depth] = cam.project([0.45, 0.0, 0.0]).unwrap();
/// assert!((col - 64.0).abs() < 1e-3 && (row - 64.0).abs() < 1e-3);
/// // …at the distance from the eye (1, 0, 0.6).
/// assert!((depth - (0.55f32.powi(2) + 0.36).sqrt()).abs() < 1e-5);
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SideCamera {
    /// Image side H in pixels.
    pub size: usize,
    /// Eye position in the world (m).
    pub eye: [f32; 3],
    /// The point the optical axis goes through (m).
    pub target: [f32; 3],
    /// Up hint (need not be orthogonal to the optical axis).
    pub up: [f32; 3],
    /// Vertical field of view (rad).
    pub fov_y: f32,
    /// Near clipping distance (m, along the axis): nearer surfaces are not drawn.
    pub near: f32,
    /// Far clipping distance (m, along the axis): the depth where nothing is hit.
    pub far: f32,
}

/// The camera's orthonormal frame in the world: forward, right, up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFrame {
    /// Unit optical axis, from the eye toward the target.
    pub forward: [f32; 3],
    /// Unit image right (+col).
    pub right: [f32; 3],
    /// Unit image up (−row).
    pub up: [f32; 3],
}

impl SideCamera {
    /// The side camera of the paper's appendix at image side `size`: eye (1, ȳ, 0.6), target
    /// (x̄, ȳ, 0) with (x̄, ȳ) the workspace centre, up −x, 40° field of view, near 0.1 m,
    /// far 3 m.
    pub fn new(size: usize) -> Self {
        let [cx, cy] = WORKSPACE_CENTRE;
        Self {
            size,
            eye: [EYE_X, cy, EYE_Z],
            target: [cx, cy, 0.0],
            up: UP,
            fov_y: FOV_Y_DEG.to_radians(),
            near: NEAR,
            far: FAR,
        }
    }

    /// `tan(fov_y / 2)`: the image half-height at unit depth.
    pub fn tan_half_fov(&self) -> f32 {
        (0.5 * self.fov_y).tan()
    }

    /// The `lookAt` frame (forward, right, up).
    pub fn frame(&self) -> CameraFrame {
        let f = normalize(sub(self.target, self.eye));
        let s = normalize(cross(f, self.up));
        let u = cross(s, f);
        CameraFrame {
            forward: f,
            right: s,
            up: u,
        }
    }

    /// Image-plane coordinate at unit depth of every column's pixel centres (along right).
    pub fn column_coords(&self) -> Vec<f32> {
        let (t, n) = (self.tan_half_fov(), self.size as f32);
        (0..self.size)
            .map(|c| t * (2.0 * (c as f32 + 0.5) / n - 1.0))
            .collect()
    }

    /// Image-plane coordinate at unit depth of every row's pixel centres (along up).
    pub fn row_coords(&self) -> Vec<f32> {
        let (t, n) = (self.tan_half_fov(), self.size as f32);
        (0..self.size)
            .map(|r| t * (1.0 - 2.0 * (r as f32 + 0.5) / n))
            .collect()
    }

    /// Direction of the ray through pixel `(row, col)`'s centre, scaled so that its
    /// component along the optical axis is 1: the point `eye + λ·dir` has depth `λ`.
    pub fn pixel_ray(&self, row: usize, col: usize) -> [f32; 3] {
        let CameraFrame { forward, right, up } = self.frame();
        let (t, n) = (self.tan_half_fov(), self.size as f32);
        let x = t * (2.0 * (col as f32 + 0.5) / n - 1.0);
        let y = t * (1.0 - 2.0 * (row as f32 + 0.5) / n);
        std::array::from_fn(|i| forward[i] + x * right[i] + y * up[i])
    }

    /// Continuous image coordinates `[col, row, depth]` of world point `p` (pixel `(r, c)`
    /// spans `[c, c + 1] × [r, r + 1]`, its centre at `(c + 0.5, r + 0.5)`), or `None` for a
    /// point not in front of the eye.
    pub fn project(&self, p: [f32; 3]) -> Option<[f32; 3]> {
        let CameraFrame { forward, right, up } = self.frame();
        let v = sub(p, self.eye);
        let depth = dot(v, forward);
        if depth <= 0.0 {
            return None;
        }
        let (t, n) = (self.tan_half_fov(), self.size as f32);
        let x = dot(v, right) / (depth * t);
        let y = dot(v, up) / (depth * t);
        Some([0.5 * (x + 1.0) * n, 0.5 * (1.0 - y) * n, depth])
    }

    /// Depth along the optical axis (m) of world point `p` (negative behind the eye).
    pub fn axial_depth(&self, p: [f32; 3]) -> f32 {
        dot(sub(p, self.eye), self.frame().forward)
    }

    /// The depth a standard OpenGL depth-buffer value `d` ∈ [0, 1] stands for:
    /// `far·near / (far − (far − near)·d)` (so `d` = 0 is `near`, 1 is `far`).
    pub fn depth_from_zbuffer(&self, d: f32) -> f32 {
        self.far * self.near / (self.far - (self.far - self.near) * d)
    }

    /// The depth-buffer value of a depth (m): the inverse of
    /// [`SideCamera::depth_from_zbuffer`].
    pub fn zbuffer_from_depth(&self, depth: f32) -> f32 {
        (self.far - self.far * self.near / depth) / (self.far - self.near)
    }
}

pub(crate) fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalize(a: [f32; 3]) -> [f32; 3] {
    let l = dot(a, a).sqrt();
    [a[0] / l, a[1] / l, a[2] / l]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_frame_is_lookat_from_beyond_the_workspace() {
        let cam = SideCamera::new(128);
        let CameraFrame { forward, right, up } = cam.frame();
        let l = (0.55f32 * 0.55 + 0.36).sqrt();
        for (got, want) in [
            (forward, [-0.55 / l, 0.0, -0.6 / l]),
            (right, [0.0, 1.0, 0.0]),
            (up, [-0.6 / l, 0.0, 0.55 / l]),
        ] {
            for i in 0..3 {
                assert!((got[i] - want[i]).abs() < 1e-6, "{got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn projection_inverts_the_pixel_rays_and_the_zbuffer() {
        let cam = SideCamera::new(32);
        for (row, col, depth) in [(0, 0, 0.5), (31, 7, 1.2), (16, 31, 0.8)] {
            let d = cam.pixel_ray(row, col);
            let p = std::array::from_fn(|i| cam.eye[i] + depth * d[i]);
            let [c, r, z] = cam.project(p).unwrap();
            assert!((c - (col as f32 + 0.5)).abs() < 1e-3, "{c} {col}");
            assert!((r - (row as f32 + 0.5)).abs() < 1e-3, "{r} {row}");
            assert!((z - depth).abs() < 1e-5 && (cam.axial_depth(p) - depth).abs() < 1e-5);
        }
        assert!((cam.depth_from_zbuffer(0.0) - NEAR).abs() < 1e-6);
        // f32: 0.3 / (3 − 2.9) rounds a few ulps off 3.
        assert!((cam.depth_from_zbuffer(1.0) - FAR).abs() < 1e-5);
        assert!((cam.depth_from_zbuffer(cam.zbuffer_from_depth(0.7)) - 0.7).abs() < 1e-5);
    }
}
