//! Which way the world's plane lies in the image the equivariant nets see.
//!
//! An equivariant net carries (dx, dy) as a ρ1 field whose two channels are
//! the vector's components along the image's +column and −row directions
//! (docs/conventions.md). Actions are in the world frame (what the planner
//! and the simulator use), so the nets must be told how world x and y lie in
//! the image; the group's rotations do not care (a fixed turn of the frame
//! commutes with them) but its mirrors do: a D_N mirror reverses the
//! image's columns, and that is the world's mirror only along the axis the
//! columns run along.
//!
//! - Top-down ([`PlaneFrame::Aligned`]): columns grow with world +x, rows
//!   with −y, so the fibre is (dx, dy) itself.
//! - Side view ([`PlaneFrame::QuarterTurn`]): the fixed camera looks along
//!   −x from x = 1 m, so columns grow with world +y and the image's up is the
//!   far side of the table, world −x (docs/side_view.md). The fibre is
//!   (u, v) = (dy, −dx), the world frame turned by 90°. The scene mirrored
//!   across the camera's vertical plane (y ↦ −y), an exact symmetry of this
//!   view's geometry, is then the image with its columns reversed and
//!   (dx, dy, dθ) ↦ (dx, −dy, −dθ), which the D4 net's mirror gives. Left
//!   aligned, the net's mirror would map (dx, dy) ↦ (−dx, dy) instead, and
//!   a D4 actor would be held to the wrong action on every mirrored pair of
//!   scenes.
//!
//! Only the equivariant nets convert; the CNNs read and write world-frame
//! actions as they are.

use burn::tensor::Tensor;
use equirl_sim::ObsView;

use super::ACTION_DIM;

/// How world (x, y) lie in the image: the frame of the (dx, dy) fibre.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlaneFrame {
    /// Image right = world +x, image up = world +y (the top-down heightmap).
    #[default]
    Aligned,
    /// Image right = world +y, image up = world −x (the side camera): the
    /// world frame turned by 90° counter-clockwise seen from above.
    QuarterTurn,
}

impl PlaneFrame {
    /// The frame of `view`'s images.
    pub fn of_view(view: ObsView) -> Self {
        match view {
            ObsView::TopDown => PlaneFrame::Aligned,
            ObsView::Side => PlaneFrame::QuarterTurn,
        }
    }

    /// World-frame action rows (p, dx, dy, dz, dθ) → the image frame's
    /// (p, u, v, dz, dθ) that the equivariant nets' fields carry.
    ///
    /// # Shapes
    /// - actions: `[N, 5]` → `[N, 5]`
    pub fn to_image(self, actions: Tensor<2>) -> Tensor<2> {
        match self {
            PlaneFrame::Aligned => actions,
            // (u, v) = (dy, −dx).
            PlaneFrame::QuarterTurn => regroup(actions, |[dx, dy]| [dy, -dx]),
        }
    }

    /// The inverse of [`PlaneFrame::to_image`]: image-frame rows → world.
    ///
    /// # Shapes
    /// - actions: `[N, 5]` → `[N, 5]`
    pub fn to_world(self, actions: Tensor<2>) -> Tensor<2> {
        match self {
            PlaneFrame::Aligned => actions,
            // (dx, dy) = (−v, u).
            PlaneFrame::QuarterTurn => regroup(actions, |[u, v]| [-v, u]),
        }
    }
}

/// Replaces columns 1 and 2 of `[N, 5]` rows by `plane` of them.
fn regroup(actions: Tensor<2>, plane: impl Fn([Tensor<2>; 2]) -> [Tensor<2>; 2]) -> Tensor<2> {
    let [n, a] = actions.dims();
    assert_eq!(
        a, ACTION_DIM,
        "action rows must have {ACTION_DIM} components"
    );
    let col = |c: usize| actions.clone().slice([0..n, c..c + 1]);
    let [first, second] = plane([col(1), col(2)]);
    Tensor::cat(
        vec![
            col(0),
            first,
            second,
            actions.clone().slice([0..n, 3..ACTION_DIM]),
        ],
        1,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, TensorData};

    fn rows(device: &Device) -> Tensor<2> {
        Tensor::from_data(
            TensorData::new(
                vec![0.1f32, 0.2, 0.3, 0.4, 0.5, -1.0, 0.7, -0.8, 0.9, 0.6],
                [2, 5],
            ),
            device,
        )
    }

    fn values(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn the_side_frame_turns_the_plane_and_back() {
        let device = Device::flex();
        let a = rows(&device);
        let image = values(PlaneFrame::QuarterTurn.to_image(a.clone()));
        assert_eq!(
            image,
            vec![0.1, 0.3, -0.2, 0.4, 0.5, -1.0, -0.8, -0.7, 0.9, 0.6]
        );
        let back = PlaneFrame::QuarterTurn.to_world(PlaneFrame::QuarterTurn.to_image(a.clone()));
        assert_eq!(values(back), values(a.clone()));
        assert_eq!(values(PlaneFrame::Aligned.to_image(a.clone())), values(a));
    }

    /// The frames agree with the side camera's geometry: on the table around
    /// the workspace centre a step along world +y moves the projection right
    /// (+column) and a step along world −x moves it up (−row), which is
    /// (u, v) = (dy, −dx); the camera sits in the plane y = 0, so mirroring a
    /// point across it mirrors its column about the image's centre.
    #[test]
    fn the_side_frame_is_the_cameras() {
        use equirl_sim::side_view::SideCamera;
        let camera = SideCamera::new(128);
        let at = |x: f32, y: f32| camera.project([x, y, 0.02]).unwrap();
        let centre = at(0.45, 0.0);
        let step = 0.01;
        let plus_y = at(0.45, step);
        let minus_x = at(0.45 - step, 0.0);
        // +y: along +column, no row change.
        assert!(plus_y[0] - centre[0] > 1.0, "{centre:?} {plus_y:?}");
        assert!((plus_y[1] - centre[1]).abs() < 1e-3 * 128.0, "{plus_y:?}");
        // −x: along −row (up), no column change.
        assert!(centre[1] - minus_x[1] > 1.0, "{centre:?} {minus_x:?}");
        assert!((minus_x[0] - centre[0]).abs() < 1e-4, "{minus_x:?}");
        for (x, y) in [(0.35, 0.1), (0.55, -0.12), (0.42, 0.03)] {
            let (p, m) = (at(x, y), at(x, -y));
            assert!((p[0] + m[0] - 128.0).abs() < 1e-3, "{p:?} {m:?}");
            assert!((p[1] - m[1]).abs() < 1e-4, "{p:?} {m:?}");
        }
        assert_eq!(PlaneFrame::of_view(ObsView::Side), PlaneFrame::QuarterTurn);
        assert_eq!(PlaneFrame::of_view(ObsView::TopDown), PlaneFrame::Aligned);
    }

    /// Reversing the image's columns (the nets' mirror: (u, v) ↦ (−u, v) on
    /// the fibre) is, through the side frame, the world's y ↦ −y mirror:
    /// (dx, dy) ↦ (dx, −dy); through the aligned frame it is x ↦ −x.
    #[test]
    fn the_image_mirror_is_the_world_mirror_across_the_cameras_plane() {
        let device = Device::flex();
        let a = rows(&device);
        let image_mirror = |t: Tensor<2>| {
            let signs = Tensor::<1>::from_floats([1.0, -1.0, 1.0, 1.0, 1.0], &device);
            t * signs.unsqueeze_dim::<2>(0).repeat_dim(0, 2)
        };
        let side = PlaneFrame::QuarterTurn;
        let mirrored = values(side.to_world(image_mirror(side.to_image(a.clone()))));
        assert_eq!(
            mirrored,
            vec![0.1, 0.2, -0.3, 0.4, 0.5, -1.0, 0.7, 0.8, 0.9, 0.6]
        );
        let top = PlaneFrame::Aligned;
        let mirrored = values(top.to_world(image_mirror(top.to_image(a))));
        assert_eq!(
            mirrored,
            vec![0.1, -0.2, 0.3, 0.4, 0.5, -1.0, -0.7, -0.8, 0.9, 0.6]
        );
    }
}
