//! The latent-symmetry gap: how far the actor's output on the observation
//! of a *rotated scene* is from its rotated output.
//!
//! The equivariance checks ([`super::check`]) rotate the image. That is the
//! symmetry of the scene only for the top-down, gripper-centred view: there
//! a scene turned about the gripper's vertical axis is seen as the turned
//! image. In the side view the camera is fixed in the world, so the turned
//! scene is a different image altogether and the symmetry is *latent* (Wang
//! et al. 2023): a D4 network is exactly equivariant to the image's quarter
//! turns and mirrors, and only approximately — by what it learns — to the
//! scene's. This module measures that gap on real scenes: for each scene s
//! and quarter turn g, π(obs(g·s)) against g·π(obs(s)), with g acting on the
//! action as the rotation augmentation does (ρ1 on (dx, dy); p, dz and dθ
//! unchanged) and the scene turned by [`SceneLayout::rotated_about_gripper`]
//! (which, in the top-down view, turns the observation by the same angle:
//! there the gap of an equivariant actor is float rounding).
//!
//! [`SceneLayout::rotated_about_gripper`]: equirl_sim::SceneLayout::rotated_about_gripper

use std::f64::consts::FRAC_PI_2;

use burn::tensor::{Device, Tensor, TensorData};
use equirl_data::augment::Rotation;
use equirl_sim::{Env, Observation};

use super::{ACTION_DIM, Actor};
use crate::config::RunConfig;
use crate::error::AgentError;
use crate::eval::sim_env_config;
use crate::run::RunError;

/// The gap at one quarter turn, over every scene.
#[derive(Debug, Clone, PartialEq)]
pub struct LatentGap {
    /// The scene's turn, counter-clockwise seen from above (90, 180, 270).
    pub degrees: usize,
    /// max |π(obs(g·s)) − g·π(obs(s))| over the mean's components and the
    /// scenes, over max |g·π(obs(s))|.
    pub max_rel: f64,
    /// The same with each side's mean over the scenes removed first (so a
    /// constant part of the output cannot hide the gap; needs ≥ 2 scenes).
    pub spread_rel: f64,
}

/// The gap of `actor`'s mean (before the tanh squashing) at the scene's
/// quarter turns, on the scenes reset with `seeds` in `config`'s task and
/// view (the view decides what the gap is about: see the module docs).
pub fn latent_symmetry_gap(
    actor: &Actor,
    config: &RunConfig,
    seeds: &[u64],
    device: &Device,
) -> Result<Vec<LatentGap>, RunError> {
    if seeds.len() < 2 {
        return Err(AgentError::Shape {
            what: "latent-symmetry gap scenes".into(),
            expected: "at least 2 (the spread is taken over them)".into(),
            got: seeds.len().to_string(),
        }
        .into());
    }
    let env_config = sim_env_config(&config.env);
    let h = env_config.obs_size;
    let mut env = Env::new(env_config)?;
    let mut layouts = Vec::with_capacity(seeds.len());
    let mut originals = Vec::with_capacity(seeds.len());
    for &seed in seeds {
        env.reset(Some(seed));
        // Rebuilt like the turned scenes, so both sides go through `reset_to`
        // (which clamps the physics' rounding slack, LAYOUT_TOLERANCE).
        let layout = env.layout();
        originals.push(env.reset_to(&layout)?.0);
        layouts.push(layout);
    }
    let base = actor_means(actor, &originals, h, device)?;
    let mut gaps = Vec::new();
    for quarter in 1..4 {
        let theta = quarter as f64 * FRAC_PI_2;
        let turned: Vec<Observation> = layouts
            .iter()
            .map(|l| Ok(env.reset_to(&l.rotated_about_gripper(theta as f32))?.0))
            .collect::<Result<_, RunError>>()?;
        let seen = actor_means(actor, &turned, h, device)?;
        let rotation = Rotation::new(theta);
        let expected: Vec<[f32; ACTION_DIM]> = base
            .iter()
            .map(|a| {
                let [dx, dy] = rotation.rotate_vector([a[1], a[2]]);
                [a[0], dx, dy, a[3], a[4]]
            })
            .collect();
        gaps.push(LatentGap {
            degrees: 90 * quarter,
            max_rel: relative_gap(&seen, &expected),
            spread_rel: relative_gap(&centred(&seen), &centred(&expected)),
        });
    }
    Ok(gaps)
}

/// The actor's mean for each observation, in one batch.
fn actor_means(
    actor: &Actor,
    obs: &[Observation],
    h: usize,
    device: &Device,
) -> Result<Vec<[f32; ACTION_DIM]>, RunError> {
    let mut stacked = Vec::new();
    let channels = Observation::stack(obs, &mut stacked);
    let x = Tensor::<4>::from_data(
        TensorData::new(stacked, [obs.len(), channels, h, h]),
        device,
    );
    let mean = actor.forward(x).mean.into_data();
    let values = mean.try_to_vec::<f32>().map_err(|e| AgentError::Shape {
        what: "actor mean".into(),
        expected: format!("[{}, {ACTION_DIM}] f32", obs.len()),
        got: format!("{e:?}"),
    })?;
    Ok(values
        .chunks_exact(ACTION_DIM)
        .map(|row| std::array::from_fn(|k| row[k]))
        .collect())
}

/// Each row minus the rows' mean.
fn centred(rows: &[[f32; ACTION_DIM]]) -> Vec<[f32; ACTION_DIM]> {
    let n = rows.len() as f64;
    let mean: [f64; ACTION_DIM] =
        std::array::from_fn(|k| rows.iter().map(|r| f64::from(r[k])).sum::<f64>() / n);
    rows.iter()
        .map(|r| std::array::from_fn(|k| (f64::from(r[k]) - mean[k]) as f32))
        .collect()
}

/// max |a − b| over max |b| (at least 1e-12).
fn relative_gap(a: &[[f32; ACTION_DIM]], b: &[[f32; ACTION_DIM]]) -> f64 {
    let (mut diff, mut scale) = (0.0f64, 1e-12f64);
    for (ra, rb) in a.iter().zip(b) {
        for (&x, &y) in ra.iter().zip(rb) {
            diff = diff.max((f64::from(x) - f64::from(y)).abs());
            scale = scale.max(f64::from(y).abs());
        }
    }
    diff / scale
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::load_config;
    use crate::nets::NetShape;
    use crate::nets::check::initial_actor;

    fn gaps(overrides: &[&str]) -> Vec<LatentGap> {
        let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        let config = load_config("tiny", &overrides).unwrap();
        let device = Device::flex();
        let actor = initial_actor(&config, NetShape::of_run(&config), &device).unwrap();
        latent_symmetry_gap(&actor, &config, &[0, 1, 2], &device).unwrap()
    }

    /// Top-down, a turned scene is the turned image: an equivariant actor
    /// has no gap (float rounding of the turned poses), a CNN has one.
    #[test]
    fn the_top_down_view_has_no_latent_gap_for_an_equivariant_actor() {
        for g in gaps(&["env.task=block_in_bowl"]) {
            assert!(g.spread_rel < 1e-3, "{g:?}");
        }
        let cnn = gaps(&["env.task=block_in_bowl", "nets.actor=cnn"]);
        assert!(cnn.iter().any(|g| g.spread_rel > 1e-2), "{cnn:?}");
    }

    /// In the side view the turned scene is another image: even a D4
    /// actor, exact on image symmetries, is off.
    #[test]
    fn the_side_view_has_a_latent_gap() {
        let side = gaps(&[
            "env.task=block_in_bowl",
            "env.view=side",
            "augment.enabled=false",
            "augment.expand_cn=false",
            "nets.group=dihedral",
            "nets.group_order=4",
        ]);
        assert_eq!(side.len(), 3);
        assert!(side.iter().all(|g| g.spread_rel > 1e-2), "{side:?}");
    }
}
