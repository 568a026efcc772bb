//! SO(2) augmentation consistent with the networks' symmetry (SPEC §4).
//!
//! Rotating a scene by θ about the gripper rotates its gripper-centred,
//! world-aligned observation by θ about the image centre and the action's
//! (dx, dy) by ρ1(θ), leaving p, dz and dθ unchanged (docs/conventions.md).
//! So a transition `(s, a, r, s')` augmented by θ is another valid
//! transition of the same MDP, up to pixel resampling.
//!
//! Conventions: "rotate by θ" is counter-clockwise as displayed (row 0 at
//! the top); at θ = 90° the image rotation equals `numpy.rot90(img, k=1)`
//! exactly: `out[r][c] = in[c][H − 1 − r]`. Resampling is bilinear about the
//! image centre, and points that fall outside the image take the nearest
//! edge value. Angles within 1e-9 rad of a multiple of π/2 use exact sines
//! and cosines, so right-angle rotations (all of C4, and C8's even elements)
//! are exact permutations of the pixels.
//!
//! # Side-view data is refused
//! All of this holds for the top-down view only. The side view
//! ([`ObsView::Side`]) is a fixed, skewed perspective camera: rotating the
//! scene about the gripper (or anywhere about the vertical) shows the camera
//! the objects from another angle, foreshortened differently, with the
//! table's far edge and the gripper's wrist still where the camera puts
//! them; it never rotates the image about its centre. An image-rotated side
//! view is no observation the task can produce, and rotating (dx, dy) with
//! it pairs it with an action in the wrong frame, so SO(2) augmentation of
//! side-view data would teach the networks a symmetry the MDP does not have
//! (the latent-symmetry setting relies on the networks' equivariance to a
//! symmetry acting through the world, not on image rotations).
//! [`rotate_batch`], [`expand_cn`] and [`Augmenter`] therefore refuse a
//! side-view batch with [`DataError::SideViewAugmentation`]; an experiment
//! that wants exactly that wrong augmentation (say, as an ablation) asks for
//! it explicitly with [`Augmenter::force_side_view`] or
//! [`SideViewRotation::Force`]. Forced, every image channel (R, G, B and
//! depth) is rotated alike and the holding channel kept.

use std::f64::consts::{FRAC_PI_2, TAU};

use equirl_sim::ObsView;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::buffer::Batch;
use crate::episode::ACTION_DIM;
use crate::error::{DataError, Result};

/// Whether augmentation may rotate a side-view batch (see the
/// [module documentation](self) for why it refuses by default).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub enum SideViewRotation {
    /// Refuse with [`DataError::SideViewAugmentation`] (default): an image
    /// rotation of a side view is not a symmetry of the scene.
    #[default]
    Refuse,
    /// Rotate anyway: every image channel about the image centre, as for
    /// top-down data, knowing the result is no valid observation.
    Force,
}

impl SideViewRotation {
    /// `Ok` for a top-down batch or when forced, else the refusal naming `what`.
    fn check(self, batch: &Batch, what: &'static str) -> Result<()> {
        match (batch.view, self) {
            (ObsView::Side, Self::Refuse) => Err(DataError::SideViewAugmentation { what }),
            _ => Ok(()),
        }
    }
}

/// What augmentation the training loop applies to each sampled batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    /// Rotate every transition by its own random θ ~ U[0, 2π) (default: true,
    /// the paper's setting for every method; `--no-augment` turns it off).
    pub random_rotation: bool,
    /// Expand each batch of B into N·B by the N rotations 2πk/N (default: off;
    /// the paper's baseline variant uses N = 8).
    pub cn_expansion: Option<usize>,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            random_rotation: true,
            cn_expansion: None,
        }
    }
}

impl AugmentConfig {
    /// No augmentation at all.
    pub fn off() -> Self {
        Self {
            random_rotation: false,
            cn_expansion: None,
        }
    }
}

/// Applies an [`AugmentConfig`] with its own seeded generator (stream 1 of
/// ChaCha8, so it never shares draws with a [`crate::Sampler`] of the same seed).
///
/// It refuses side-view batches unless built with
/// [`Augmenter::force_side_view`] (see the [module documentation](self)).
#[derive(Debug, Clone)]
pub struct Augmenter {
    config: AugmentConfig,
    rng: ChaCha8Rng,
    side_view: SideViewRotation,
}

impl Augmenter {
    /// An augmenter for `config`, seeded with `seed`.
    ///
    /// # Errors
    /// [`DataError::Usage`] if `cn_expansion` is `Some(0)`.
    pub fn new(config: AugmentConfig, seed: u64) -> Result<Self> {
        if config.cn_expansion == Some(0) {
            return Err(DataError::Usage("C_N expansion needs N ≥ 1".into()));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(1);
        Ok(Self {
            config,
            rng,
            side_view: SideViewRotation::Refuse,
        })
    }

    /// The same augmenter, rotating side-view batches too instead of
    /// refusing them: an explicit request for an augmentation that is not a
    /// symmetry of the side-view scene (an ablation, say), see the [module
    /// documentation](self). Top-down batches are augmented as before.
    #[must_use]
    pub fn force_side_view(self) -> Self {
        Self {
            side_view: SideViewRotation::Force,
            ..self
        }
    }

    /// The configuration applied.
    pub fn config(&self) -> &AugmentConfig {
        &self.config
    }

    /// Random rotation (if on) and then C_N expansion (if set). With both
    /// off the batch comes back unchanged (side view included).
    ///
    /// # Errors
    /// [`DataError::Usage`] if the batch's arrays have inconsistent lengths;
    /// [`DataError::SideViewAugmentation`] for a side-view batch with either
    /// on, unless [forced](Augmenter::force_side_view).
    pub fn apply(&mut self, mut batch: Batch) -> Result<Batch> {
        if self.config.random_rotation {
            self.rotate_randomly(&mut batch)?;
        }
        match self.config.cn_expansion {
            Some(n) => expand_cn_with(&batch, n, self.side_view),
            None => Ok(batch),
        }
    }

    /// Rotates each transition of `batch` by its own θ ~ U[0, 2π) and returns
    /// the angles drawn.
    ///
    /// # Errors
    /// As [`rotate_batch`].
    pub fn rotate_randomly(&mut self, batch: &mut Batch) -> Result<Vec<f64>> {
        self.side_view.check(batch, "a random rotation")?;
        let angles: Vec<f64> = (0..batch.len())
            .map(|_| self.rng.random::<f64>() * TAU)
            .collect();
        rotate_batch_with(batch, &angles, self.side_view)?;
        Ok(angles)
    }
}

/// Rotates transition `b` of `batch` by `angles[b]` (radians, CCW): obs and
/// next obs about the image centre, (dx, dy) by ρ1, clipped to [-1, 1].
/// The holding channel is constant, so it is left as it is.
///
/// # Errors
/// [`DataError::Usage`] if `angles` does not have one angle per transition or
/// the batch is inconsistent; [`DataError::SideViewAugmentation`] for a
/// side-view batch (see [`rotate_batch_with`] to force it).
pub fn rotate_batch(batch: &mut Batch, angles: &[f64]) -> Result<()> {
    rotate_batch_with(batch, angles, SideViewRotation::Refuse)
}

/// [`rotate_batch`], with `side_view` saying whether a side-view batch is
/// refused or rotated anyway (all of its image channels, R, G, B and depth,
/// by the same angle; the holding channel kept).
///
/// # Errors
/// As [`rotate_batch`], the side-view refusal only with
/// [`SideViewRotation::Refuse`].
pub fn rotate_batch_with(
    batch: &mut Batch,
    angles: &[f64],
    side_view: SideViewRotation,
) -> Result<()> {
    side_view.check(batch, "a rotation")?;
    batch.check()?;
    if angles.len() != batch.len() {
        return Err(DataError::Usage(format!(
            "{} rotation angles for a batch of {}",
            angles.len(),
            batch.len()
        )));
    }
    let h = batch.obs_size;
    let hh = h * h;
    let frame = batch.frame_len();
    // Every channel but the last (the constant holding flag) is an image.
    let images = batch.channels() - 1;
    let mut pads = [Vec::new(), Vec::new()];
    for (b, &theta) in angles.iter().enumerate() {
        let rot = Rotation::new(theta);
        if rot.is_identity() {
            // Resampling would reproduce the images and action bit for bit.
            continue;
        }
        for c in 0..images {
            let at = b * frame + c * hh;
            let range = at..at + hh;
            // obs and next obs share the angle, so they share sample positions.
            rot.rotate_in_place(
                [&mut batch.obs[range.clone()], &mut batch.next_obs[range]],
                h,
                &mut pads,
            );
        }
        let a = &mut batch.actions[b * ACTION_DIM..(b + 1) * ACTION_DIM];
        let [dx, dy] = rot.rotate_vector([a[1], a[2]]);
        a[1] = dx.clamp(-1.0, 1.0);
        a[2] = dy.clamp(-1.0, 1.0);
    }
    Ok(())
}

/// Expands a batch of B into N·B: row `k·B + b` is transition `b` rotated by
/// 2πk/N (so the first B rows are the batch itself).
///
/// # Errors
/// [`DataError::Usage`] if `n` is 0 or the batch is inconsistent;
/// [`DataError::SideViewAugmentation`] for a side-view batch (see
/// [`expand_cn_with`] to force it).
pub fn expand_cn(batch: &Batch, n: usize) -> Result<Batch> {
    expand_cn_with(batch, n, SideViewRotation::Refuse)
}

/// [`expand_cn`], with `side_view` saying whether a side-view batch is
/// refused or expanded anyway (as [`rotate_batch_with`] rotates it).
///
/// # Errors
/// As [`expand_cn`], the side-view refusal only with [`SideViewRotation::Refuse`].
pub fn expand_cn_with(batch: &Batch, n: usize, side_view: SideViewRotation) -> Result<Batch> {
    side_view.check(batch, "a C_N expansion")?;
    if n == 0 {
        return Err(DataError::Usage("C_N expansion needs N ≥ 1".into()));
    }
    batch.check()?;
    let b = batch.len();
    let mut out = Batch::for_view(batch.view, batch.obs_size, n * b);
    for _ in 0..n {
        for row in 0..b {
            out.push_row_of(batch, row);
        }
    }
    let angles: Vec<f64> = (0..n)
        .flat_map(|k| std::iter::repeat_n(TAU * k as f64 / n as f64, b))
        .collect();
    rotate_batch_with(&mut out, &angles, side_view)?;
    Ok(out)
}

/// A rotation by θ, with exact sines and cosines at multiples of π/2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotation {
    cos: f64,
    sin: f64,
}

impl Rotation {
    /// The rotation by `theta` radians, counter-clockwise.
    pub fn new(theta: f64) -> Self {
        let quarter = theta / FRAC_PI_2;
        let nearest = quarter.round();
        if (quarter - nearest).abs() * FRAC_PI_2 < 1e-9 {
            let (cos, sin) = match (nearest as i64).rem_euclid(4) {
                0 => (1.0, 0.0),
                1 => (0.0, 1.0),
                2 => (-1.0, 0.0),
                _ => (0.0, -1.0),
            };
            return Self { cos, sin };
        }
        Self {
            cos: theta.cos(),
            sin: theta.sin(),
        }
    }

    /// Whether this is the identity (θ a multiple of 2π, to 1e-9 rad).
    pub fn is_identity(&self) -> bool {
        self.cos == 1.0 && self.sin == 0.0
    }

    /// ρ1(θ)·v = (cos θ·x − sin θ·y, sin θ·x + cos θ·y).
    pub fn rotate_vector(&self, [x, y]: [f32; 2]) -> [f32; 2] {
        let (x, y) = (f64::from(x), f64::from(y));
        [
            (self.cos * x - self.sin * y) as f32,
            (self.sin * x + self.cos * y) as f32,
        ]
    }

    /// Writes `src` (`h × h`, row-major) rotated about its centre into `out`.
    ///
    /// Output pixel centre p (x right, y up, origin at the image centre)
    /// samples the input at R(−θ)·p: with `u = c + ½ − h/2`, `v = h/2 − r − ½`,
    /// source column `cos θ·u + sin θ·v + h/2 − ½` and source row
    /// `h/2 − ½ + sin θ·u − cos θ·v`, clamped to the image (edge extension).
    ///
    /// # Panics
    /// If `src` or `out` does not hold `h²` values.
    pub fn rotate_image(&self, src: &[f32], h: usize, out: &mut [f32]) {
        assert_eq!(src.len(), h * h, "source image size");
        assert_eq!(out.len(), h * h, "output image size");
        let mut pad = Vec::new();
        pad_edges(src, h, &mut pad);
        self.resample([&pad], h, [out]);
    }

    /// Rotates `N` images of side `h` in place by the same angle; `pads` is
    /// scratch space reused across calls.
    ///
    /// # Panics
    /// If an image does not hold `h²` values.
    pub fn rotate_in_place<const N: usize>(
        &self,
        images: [&mut [f32]; N],
        h: usize,
        pads: &mut [Vec<f32>; N],
    ) {
        for (img, pad) in images.iter().zip(pads.iter_mut()) {
            assert_eq!(img.len(), h * h, "image size");
            pad_edges(img, h, pad);
        }
        let pads: [&[f32]; N] = std::array::from_fn(|k| pads[k].as_slice());
        self.resample(pads, h, images);
    }

    /// The bilinear kernel over edge-padded sources (see [`pad_edges`]):
    /// sample positions are computed once and applied to every image.
    fn resample<const N: usize>(&self, pads: [&[f32]; N], h: usize, outs: [&mut [f32]; N]) {
        if h == 0 {
            return;
        }
        let stride = h + 1;
        let half = h as f64 / 2.0 - 0.5;
        let max = (h - 1) as f32;
        let (cos, sin) = (self.cos as f32, self.sin as f32);
        let mut rows = outs.map(|o| o.chunks_exact_mut(h));
        for r in 0..h {
            let mut out_rows: [&mut [f32]; N] =
                std::array::from_fn(|k| rows[k].next().expect("an output image holds h rows"));
            let v = half - r as f64;
            // Source coordinates of column 0 (in f64, so they are exact
            // integers at right angles); each column adds (cos θ, sin θ).
            let x0 = (-self.cos * half + self.sin * v + half) as f32;
            let y0 = (half - self.sin * half - self.cos * v) as f32;
            for c in 0..h {
                let cf = c as f32;
                let x = (x0 + cf * cos).clamp(0.0, max);
                let y = (y0 + cf * sin).clamp(0.0, max);
                // In [0, h − 1] after the clamp: the casts truncate exactly.
                let (xi, yi) = (x as i32 as usize, y as i32 as usize);
                let (fx, fy) = (x - xi as f32, y - yi as f32);
                let base = yi * stride + xi;
                for (pad, out) in pads.iter().zip(out_rows.iter_mut()) {
                    // The padding makes (xi + 1, yi + 1) valid even at the last pixel.
                    let w = &pad[base..base + stride + 2];
                    let top = w[0] + (w[1] - w[0]) * fx;
                    let bottom = w[stride] + (w[stride + 1] - w[stride]) * fx;
                    out[c] = top + (bottom - top) * fy;
                }
            }
        }
    }
}

/// Copies an `h × h` image into `pad` as `(h + 1) × (h + 1)` with the last
/// row and column repeated, so the bilinear kernel's right and lower
/// neighbours always exist and equal the edge (edge extension).
fn pad_edges(src: &[f32], h: usize, pad: &mut Vec<f32>) {
    pad.clear();
    if h == 0 {
        return;
    }
    for r in 0..=h {
        let row = &src[r.min(h - 1) * h..r.min(h - 1) * h + h];
        pad.extend_from_slice(row);
        pad.push(row[h - 1]);
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::PI;

    use super::*;
    use crate::buffer::{ReplayBuffer, Sampler};
    use crate::testutil::random_dataset;
    use equirl_sim::ObsView;
    use equirl_sim::TaskKind;

    fn rot90(img: &[f32], h: usize) -> Vec<f32> {
        // numpy.rot90(img, k=1): out[r][c] = in[c][h - 1 - r].
        let mut out = vec![0.0; h * h];
        for r in 0..h {
            for c in 0..h {
                out[r * h + c] = img[c * h + (h - 1 - r)];
            }
        }
        out
    }

    fn ramp(h: usize) -> Vec<f32> {
        (0..h * h)
            .map(|i| (i as f32 * 0.37).sin() * 0.1 + 0.15)
            .collect()
    }

    fn rotated(img: &[f32], h: usize, theta: f64) -> Vec<f32> {
        let mut out = vec![0.0; h * h];
        Rotation::new(theta).rotate_image(img, h, &mut out);
        out
    }

    #[test]
    fn quarter_turns_equal_numpy_rot90_exactly() {
        for h in [1, 2, 5, 8, 31, 128] {
            let img = ramp(h);
            let once = rot90(&img, h);
            assert_eq!(rotated(&img, h, FRAC_PI_2), once, "h = {h}");
            assert_eq!(rotated(&img, h, PI), rot90(&once, h), "h = {h}");
            assert_eq!(
                rotated(&img, h, 3.0 * FRAC_PI_2),
                rot90(&rot90(&once, h), h)
            );
            assert_eq!(rotated(&img, h, 0.0), img);
            assert_eq!(rotated(&img, h, TAU), img);
            assert_eq!(rotated(&img, h, -FRAC_PI_2), rot90(&rot90(&once, h), h));
        }
    }

    #[test]
    fn rotation_is_counter_clockwise_as_displayed() {
        // A bright pixel right of centre (world +x) moves to above centre (+y).
        let h = 8;
        let mut img = vec![0.0; h * h];
        img[4 * h + 6] = 1.0; // row 4 (just below centre line), col 6 (right)
        let out = rotated(&img, h, FRAC_PI_2);
        let (i, _) = out
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap();
        assert_eq!(
            (i / h, i % h),
            (1, 4),
            "moved up, just right of the centre line"
        );
        // The action (dx, dy) = (1, 0) (toward +x) rotates to (0, 1) (+y).
        let [x, y] = Rotation::new(FRAC_PI_2).rotate_vector([1.0, 0.0]);
        assert_eq!((x, y), (0.0, 1.0));
    }

    #[test]
    fn bilinear_with_edge_extension() {
        // A linear ramp along columns stays linear inside after 45°, and
        // a constant image stays exactly constant (edge extension, no zeros).
        let h = 16;
        let constant = vec![0.2f32; h * h];
        assert!(
            rotated(&constant, h, 0.7)
                .iter()
                .all(|&v| (v - 0.2).abs() < 1e-7)
        );
        let ramp: Vec<f32> = (0..h * h).map(|i| (i % h) as f32).collect();
        let theta = PI / 4.0;
        let out = rotated(&ramp, h, theta);
        let half = h as f64 / 2.0 - 0.5;
        for r in 5..11 {
            for c in 5..11 {
                // Expected: source column cos θ·u + sin θ·v + half.
                let (u, v) = (c as f64 - half, half - r as f64);
                let expect = theta.cos() * u + theta.sin() * v + half;
                assert!(
                    (f64::from(out[r * h + c]) - expect).abs() < 1e-4,
                    "({r}, {c})"
                );
            }
        }
        // Samples beyond the border clamp to the edge column's value.
        let corner = out[0];
        assert!((0.0..=(h - 1) as f32).contains(&corner));
    }

    #[test]
    fn rotation_then_inverse_is_close_to_identity_inside() {
        let h = 64;
        let smooth: Vec<f32> = (0..h * h)
            .map(|i| {
                let (r, c) = ((i / h) as f32, (i % h) as f32);
                0.16 + 0.1 * (r / 9.0).sin() * (c / 7.0).cos()
            })
            .collect();
        let back = rotated(&rotated(&smooth, h, 0.9), h, -0.9);
        let centre = h / 2;
        for r in centre - 16..centre + 16 {
            for c in centre - 16..centre + 16 {
                assert!((back[r * h + c] - smooth[r * h + c]).abs() < 2e-3);
            }
        }
    }

    fn sample_batch(h: usize, n: usize) -> Batch {
        let ds = random_dataset(8, TaskKind::BlockInBowl, h, 6);
        Sampler::new(1)
            .sample(&ReplayBuffer::from_dataset(&ds, true), n)
            .unwrap()
    }

    #[test]
    fn batch_rotation_moves_obs_next_obs_and_action_together() {
        let h = 6;
        let batch = sample_batch(h, 4);
        let mut rot = batch.clone();
        rotate_batch(&mut rot, &[FRAC_PI_2, 0.0, PI, 1.0]).unwrap();
        let hh = h * h;
        // Row 0 at 90°: depth = rot90, holding channel untouched, (dx, dy) ↦ (−dy, dx).
        assert_eq!(
            &rot.obs_row(0)[..hh],
            rot90(&batch.obs_row(0)[..hh], h).as_slice()
        );
        assert_eq!(
            &rot.next_obs_row(0)[..hh],
            rot90(&batch.next_obs_row(0)[..hh], h).as_slice()
        );
        assert_eq!(&rot.obs_row(0)[hh..], &batch.obs_row(0)[hh..]);
        let (a, r) = (batch.action_row(0), rot.action_row(0));
        assert_eq!(
            [r[0], r[1], r[2], r[3], r[4]],
            [a[0], -a[2], a[1], a[3], a[4]]
        );
        // Row 1 at 0°: unchanged.
        assert_eq!(rot.obs_row(1), batch.obs_row(1));
        assert_eq!(rot.action_row(1), batch.action_row(1));
        // Row 3 at 1 rad: (dx, dy) rotated and clipped to [-1, 1].
        let (a, r) = (batch.action_row(3), rot.action_row(3));
        let expect = Rotation::new(1.0)
            .rotate_vector([a[1], a[2]])
            .map(|v| v.clamp(-1.0, 1.0));
        assert_eq!([r[1], r[2]], expect);
        assert!(r.iter().all(|v| (-1.0..=1.0).contains(v)));
        assert_eq!(rot.rewards, batch.rewards);
        assert_eq!(rot.terminated, batch.terminated);
        assert!(rotate_batch(&mut rot, &[0.0]).is_err());
    }

    #[test]
    fn clipping_keeps_actions_in_range() {
        let [x, y] = Rotation::new(PI / 4.0).rotate_vector([1.0, 1.0]);
        assert!((f64::from(y) - 2f64.sqrt()).abs() < 1e-6 && x.abs() < 1e-6);
        let mut batch = sample_batch(4, 1);
        batch.actions[1] = 1.0;
        batch.actions[2] = 1.0;
        rotate_batch(&mut batch, &[PI / 4.0]).unwrap();
        assert_eq!(batch.actions[2], 1.0);
    }

    #[test]
    fn cn_expansion_holds_the_n_fixed_rotations() {
        let h = 8;
        let batch = sample_batch(h, 3);
        let out = expand_cn(&batch, 4).unwrap();
        assert_eq!(out.len(), 12);
        let hh = h * h;
        for b in 0..3 {
            let mut expect = batch.obs_row(b)[..hh].to_vec();
            let mut action = [batch.action_row(b)[1], batch.action_row(b)[2]];
            for k in 0..4 {
                let row = k * 3 + b;
                assert_eq!(&out.obs_row(row)[..hh], expect.as_slice(), "k {k} b {b}");
                assert_eq!([out.action_row(row)[1], out.action_row(row)[2]], action);
                assert_eq!(out.rewards[row], batch.rewards[b]);
                expect = rot90(&expect, h);
                action = [-action[1], action[0]];
            }
        }
        let c8 = expand_cn(&batch, 8).unwrap();
        assert_eq!(c8.len(), 24);
        // Odd elements of C8 are 45° rotations.
        let mut manual = batch.clone();
        rotate_batch(&mut manual, &[PI / 4.0; 3]).unwrap();
        assert_eq!(
            &c8.obs[3 * c8.frame_len()..6 * c8.frame_len()],
            manual.obs.as_slice()
        );
        assert!(expand_cn(&batch, 0).is_err());
    }

    #[test]
    fn augmenter_is_seeded_and_switchable() {
        let batch = sample_batch(8, 5);
        let mut a = Augmenter::new(AugmentConfig::default(), 3).unwrap();
        let mut b = Augmenter::new(AugmentConfig::default(), 3).unwrap();
        let mut c = Augmenter::new(AugmentConfig::default(), 4).unwrap();
        let (x, y, z) = (
            a.apply(batch.clone()).unwrap(),
            b.apply(batch.clone()).unwrap(),
            c.apply(batch.clone()).unwrap(),
        );
        assert_eq!(x, y);
        assert_ne!(x, z);
        assert_ne!(x, batch);
        let mut off = Augmenter::new(AugmentConfig::off(), 3).unwrap();
        assert_eq!(off.apply(batch.clone()).unwrap(), batch);
        // Angles are per transition and spread over [0, 2π).
        let mut many = sample_batch(2, 2000);
        let angles = a.rotate_randomly(&mut many).unwrap();
        assert!(angles.iter().all(|t| (0.0..TAU).contains(t)));
        let mean = angles.iter().sum::<f64>() / angles.len() as f64;
        assert!((mean - PI).abs() < 0.15, "{mean}");
        let expanded = Augmenter::new(
            AugmentConfig {
                random_rotation: false,
                cn_expansion: Some(8),
            },
            0,
        )
        .unwrap()
        .apply(batch.clone())
        .unwrap();
        assert_eq!(expanded, expand_cn(&batch, 8).unwrap());
        // Config round-trips through TOML-like serde with defaults.
        let cfg: AugmentConfig = serde_json::from_str("{}").unwrap();
        assert_eq!(cfg, AugmentConfig::default());
        assert!(
            Augmenter::new(
                AugmentConfig {
                    random_rotation: true,
                    cn_expansion: Some(0)
                },
                0
            )
            .is_err()
        );
    }

    fn side_batch(h: usize, n: usize) -> Batch {
        let ds = crate::testutil::random_dataset_of(9, ObsView::Side, TaskKind::BlockInBowl, h, 4);
        Sampler::new(1)
            .sample(&ReplayBuffer::from_dataset(&ds, true), n)
            .unwrap()
    }

    #[test]
    fn side_view_batches_are_refused_unless_forced() {
        let batch = side_batch(4, 3);
        let refusal = "SO(2) rotation of a side-view image is not a symmetry of the scene: ";
        let expect_refusal = |r: Result<Batch>, what: &str| {
            let e = r.unwrap_err();
            assert!(matches!(e, DataError::SideViewAugmentation { .. }), "{e:?}");
            let text = e.to_string();
            assert!(text.starts_with(refusal) && text.contains(what), "{text}");
            assert!(text.contains("Augmenter::force_side_view"), "{text}");
        };
        let mut rotated = batch.clone();
        expect_refusal(
            rotate_batch(&mut rotated, &[0.5; 3]).map(|()| rotated.clone()),
            "a rotation",
        );
        assert_eq!(rotated, batch, "a refused batch is left as it was");
        expect_refusal(expand_cn(&batch, 4), "a C_N expansion");
        let mut aug = Augmenter::new(AugmentConfig::default(), 0).unwrap();
        expect_refusal(aug.apply(batch.clone()), "a random rotation");
        let mut expanding = Augmenter::new(
            AugmentConfig {
                random_rotation: false,
                cn_expansion: Some(8),
            },
            0,
        )
        .unwrap();
        expect_refusal(expanding.apply(batch.clone()), "a C_N expansion");
        // No augmentation asked for: nothing to refuse.
        let mut off = Augmenter::new(AugmentConfig::off(), 0).unwrap();
        assert_eq!(off.apply(batch.clone()).unwrap(), batch);
        // Forced, the augmenter rotates as for top-down data, seeded alike.
        let mut forced = Augmenter::new(AugmentConfig::default(), 3)
            .unwrap()
            .force_side_view();
        let mut again = Augmenter::new(AugmentConfig::default(), 3)
            .unwrap()
            .force_side_view();
        let out = forced.apply(batch.clone()).unwrap();
        assert_eq!(out, again.apply(batch.clone()).unwrap());
        assert_ne!(out, batch);
        assert_eq!((out.view, out.len()), (ObsView::Side, 3));
        let expanded = Augmenter::new(
            AugmentConfig {
                random_rotation: false,
                cn_expansion: Some(4),
            },
            0,
        )
        .unwrap()
        .force_side_view()
        .apply(batch.clone())
        .unwrap();
        assert_eq!(
            expanded,
            expand_cn_with(&batch, 4, SideViewRotation::Force).unwrap()
        );
        assert_eq!(expanded.len(), 12);
    }

    #[test]
    fn a_forced_side_view_rotation_turns_every_image_channel() {
        let h = 5;
        let hh = h * h;
        let batch = side_batch(h, 2);
        let mut rot = batch.clone();
        rotate_batch_with(&mut rot, &[FRAC_PI_2, 0.0], SideViewRotation::Force).unwrap();
        // R, G, B and depth are each turned by rot90; holding is kept.
        for c in 0..4 {
            let plane = c * hh..(c + 1) * hh;
            assert_eq!(
                &rot.obs_row(0)[plane.clone()],
                rot90(&batch.obs_row(0)[plane.clone()], h).as_slice(),
                "channel {c}"
            );
            assert_eq!(
                &rot.next_obs_row(0)[plane.clone()],
                rot90(&batch.next_obs_row(0)[plane], h).as_slice()
            );
        }
        assert_eq!(&rot.obs_row(0)[4 * hh..], &batch.obs_row(0)[4 * hh..]);
        let (a, r) = (batch.action_row(0), rot.action_row(0));
        assert_eq!([r[1], r[2]], [-a[2], a[1]]);
        assert_eq!(rot.obs_row(1), batch.obs_row(1));
    }
}
