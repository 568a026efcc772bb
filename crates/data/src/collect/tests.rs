use std::f32::consts::FRAC_PI_2;

use equirl_sim::{Env, EnvConfig, ExpertPlanner, SceneLayout, TaskKind};

use super::*;
use crate::augment::{Rotation, rotate_batch};
use crate::buffer::Batch;
use crate::episode::{ACTION_DIM, GAMMA, Truncation};
use crate::minari::{Expect, read_dataset, write_dataset};
use crate::testutil::TempDir;

/// Observation side of the collection tests (small: they test bookkeeping).
const H: usize = 32;
/// Observation side of the rotated-scene test: the paper's.
const SCENE_H: usize = 128;

fn config(task: TaskKind, limit: Limit, seed: u64, threads: usize) -> CollectConfig {
    CollectConfig {
        env: EnvConfig {
            obs_size: H,
            ..EnvConfig::for_task(task)
        },
        limit,
        protocol: Protocol::WholeEpisodes,
        seed,
        threads,
        dataset_id: None,
        description: "test".into(),
    }
}

#[test]
fn expert_collection_round_trips_and_ignores_thread_count() {
    let mut calls = Vec::new();
    let ds = collect_expert(
        &config(TaskKind::BlockInBowl, Limit::Episodes(3), 40, 2),
        |d, t| calls.push((d, t)),
    )
    .unwrap();
    assert_eq!(calls.last(), Some(&(3, 3)));
    assert_eq!(ds.episodes().len(), 3);
    for (i, ep) in ds.episodes().iter().enumerate() {
        assert_eq!(ep.seed(), Some(40 + i as u64), "episode i is seeded s + i");
        assert!(ep.is_success(), "the expert succeeds");
        assert!(ep.len() < 50);
        assert!((ep.discounted_return(GAMMA) - GAMMA.powi(ep.len() as i32 - 1)).abs() < 1e-12);
    }
    let meta = ds.meta();
    assert_eq!(meta.task, TaskKind::BlockInBowl);
    assert_eq!(meta.policy, "expert");
    assert_eq!(meta.env_config["obs_size"], H);
    // Same seed, one thread: the same numbers.
    let single = collect_expert(
        &config(TaskKind::BlockInBowl, Limit::Episodes(3), 40, 1),
        |_, _| {},
    )
    .unwrap();
    assert_eq!(single, ds);
    // Written and read back unchanged, with the task checked.
    let dir = TempDir::new("collect");
    let path = dir.path().join("bowl");
    write_dataset(&path, &ds, false).unwrap();
    let expect = Expect {
        task: Some(TaskKind::BlockInBowl),
        obs_size: Some(H),
        ..Expect::default()
    };
    assert_eq!(read_dataset(&path, &expect).unwrap(), ds);
}

#[test]
fn transition_budget_cuts_the_last_episode() {
    let ds = collect_expert(
        &config(TaskKind::DrawerOpening, Limit::Transitions(13), 0, 2),
        |_, _| {},
    )
    .unwrap();
    assert_eq!(ds.total_steps(), 13);
    let eps = ds.episodes();
    let last = eps.last().unwrap();
    assert!(eps[..eps.len() - 1].iter().all(|e| e.is_success()));
    // The expert needs more than 13 − (earlier episodes) steps here, so the last one is cut.
    assert_eq!(
        last.truncation(),
        Some(Truncation::Budget),
        "lengths {:?}",
        eps.iter().map(|e| e.len()).collect::<Vec<_>>()
    );
    assert!(!last.is_success() && last.transition(last.len() - 1).truncated);
    // The cut episode is the prefix of the full one.
    let full = collect_expert(
        &config(TaskKind::DrawerOpening, Limit::Episodes(eps.len()), 0, 1),
        |_, _| {},
    )
    .unwrap();
    let whole = &full.episodes()[eps.len() - 1];
    let hh = H * H;
    assert_eq!(
        last.parts().actions[..],
        whole.parts().actions[..last.len()]
    );
    assert_eq!(
        last.parts().depth[..],
        whole.parts().depth[..(last.len() + 1) * hh]
    );
    assert!(
        collect_expert(
            &config(TaskKind::DrawerOpening, Limit::Episodes(0), 0, 1),
            |_, _| {}
        )
        .is_err()
    );
}

#[test]
fn lock_step_plan_stops_at_the_first_finished_episode() {
    // Five envs from step 0; seeds 0, 2 and 3 end at step 8.
    let plan = lock_step_plan(&[9, 12, 9, 9, 11], 5, 1).unwrap();
    assert_eq!(plan.stop_step, 8);
    assert_eq!(plan.starts, [0; 5]);
    assert_eq!(plan.keep, [9; 5], "0, 2, 3 whole; 1 and 4 cut at 9 steps");
    // Extra lengths past the N + 4 needed change nothing.
    assert_eq!(
        lock_step_plan(&[9, 12, 9, 9, 11, 1, 1], 5, 1).unwrap(),
        plan
    );
    // One env: N whole episodes back to back.
    let one = lock_step_plan(&[3, 4, 2], 1, 3).unwrap();
    assert_eq!(
        (one.stop_step, one.starts, one.keep),
        (8, vec![0, 3, 7], vec![3, 4, 2])
    );
}

#[test]
fn lock_step_plan_resets_freed_slots_with_the_next_seeds() {
    // Ends of the first five: 2, 4, 3, 5, 6. Seed 5 starts at step 3 in
    // slot 0 (ends at 4), seed 6 at step 4 in slot 2 (would end at 5).
    // Finished by step 3: 2 episodes; by step 4: 4 (seeds 0, 2, 1, 5).
    let lengths = [3, 5, 4, 6, 7, 2, 2];
    let plan = lock_step_plan(&lengths, 5, 3).unwrap();
    assert_eq!(plan.stop_step, 4);
    assert_eq!(plan.starts, [0, 0, 0, 0, 0, 3, 4]);
    assert_eq!(plan.keep, [3, 5, 4, 5, 5, 2, 1]);
    // N = 2 stops at step 3, before seed 6 starts (seed 5 starts at 3).
    let plan = lock_step_plan(&lengths, 5, 2).unwrap();
    assert_eq!(plan.stop_step, 3);
    assert_eq!(plan.starts, [0, 0, 0, 0, 0, 3]);
    assert_eq!(plan.keep, [3, 4, 4, 4, 4, 1]);
    // Several slots freed on one step start consecutive seeds together.
    let plan = lock_step_plan(&[1, 1, 5, 5, 5, 1, 3], 5, 3).unwrap();
    assert_eq!(plan.starts, [0, 0, 0, 0, 0, 1, 1]);
    assert_eq!((plan.stop_step, plan.keep), (1, vec![1, 1, 2, 2, 2, 1, 1]));

    for (lengths, envs, n, what) in [
        (&[3, 4][..], 5, 1, "5 are needed"),
        (&[3, 0, 1, 1, 1][..], 5, 1, "episode 1 has no steps"),
        (&[3][..], 0, 1, "at least one environment"),
        (&[3][..], 1, 0, "at least one environment"),
    ] {
        let e = lock_step_plan(lengths, envs, n).unwrap_err().to_string();
        assert!(e.contains(what), "{e}");
    }
}

/// The check: an authors'-protocol 1-demo dataset holds all
/// transitions of the 5 environments up to the step where the first episode
/// finished, the unfinished ones marked truncated; and it depends on the
/// seed only, not on the thread count.
#[test]
fn authors_one_demo_keeps_five_lock_step_environments_up_to_the_first_finish() {
    let authors = |threads| CollectConfig {
        protocol: Protocol::Authors,
        ..config(TaskKind::BlockInBowl, Limit::Episodes(1), 0, threads)
    };
    let ds = collect_expert(&authors(1), |_, _| {}).unwrap();
    // The same five seeds played independently as whole episodes.
    let whole = collect_expert(
        &config(TaskKind::BlockInBowl, Limit::Episodes(5), 0, 2),
        |_, _| {},
    )
    .unwrap();
    let lengths: Vec<usize> = whole.episodes().iter().map(Episode::len).collect();
    assert!(
        whole.episodes().iter().all(Episode::is_success),
        "{lengths:?}"
    );
    let t_stop = lengths.iter().min().unwrap() - 1;
    let expect: usize = lengths.iter().map(|&l| l.min(t_stop + 1)).sum();
    assert_eq!(ds.total_steps(), expect, "lengths {lengths:?}");
    assert_eq!(ds.episodes().len(), 5);
    let mut terminated = 0;
    for (i, (ep, full)) in ds.episodes().iter().zip(whole.episodes()).enumerate() {
        assert_eq!(ep.seed(), Some(i as u64));
        let last = ep.transition(ep.len() - 1);
        if lengths[i] > t_stop + 1 {
            assert_eq!(ep.len(), t_stop + 1, "seed {i}: cut at T_stop");
            assert_eq!(ep.truncation(), Some(Truncation::Budget), "seed {i}");
            assert!(last.truncated && !last.terminated, "seed {i}");
            // The prefix of the whole episode.
            let hh = H * H;
            assert_eq!(ep.parts().actions[..], full.parts().actions[..ep.len()]);
            assert_eq!(
                ep.parts().depth[..],
                full.parts().depth[..(ep.len() + 1) * hh]
            );
        } else {
            assert_eq!(ep, full, "seed {i} finished by T_stop: whole");
            assert!(last.terminated && !last.truncated, "seed {i}");
            terminated += 1;
        }
    }
    assert!(terminated >= 1, "lengths {lengths:?}");
    assert_eq!(
        ds.meta().collection,
        Collection::Authors {
            envs: 5,
            until_finished: 1
        }
    );
    assert_eq!(ds.summary().budget_truncations, 5 - terminated);
    assert_eq!(collect_expert(&authors(3), |_, _| {}).unwrap(), ds);

    // Written and read back with the protocol.
    let dir = TempDir::new("authors");
    write_dataset(dir.path(), &ds, true).unwrap();
    let back = read_dataset(dir.path(), &Expect::default()).unwrap();
    assert_eq!(back, ds);

    // The authors' protocol counts finished episodes, not transitions.
    let e = collect_expert(
        &CollectConfig {
            limit: Limit::Transitions(100),
            ..authors(1)
        },
        |_, _| {},
    )
    .unwrap_err();
    assert!(matches!(e, DataError::Usage(_)), "{e:?}");
    assert!(e.to_string().contains("authors' protocol"), "{e}");
}

#[test]
fn protocol_names_parse() {
    for p in Protocol::ALL {
        assert_eq!(p.cli_name().parse::<Protocol>().unwrap(), p);
        assert_eq!(p.name().parse::<Protocol>().unwrap(), p);
        assert_eq!(
            serde_json::to_value(p).unwrap(),
            serde_json::Value::String(p.name().into())
        );
        assert_eq!(Collection::default().protocol(), Protocol::WholeEpisodes);
    }
    let e = "lockstep".parse::<Protocol>().unwrap_err().to_string();
    assert!(
        e.contains("lockstep") && e.contains("whole-episodes or authors"),
        "{e}"
    );
}

/// A one-transition batch holding observation `depth` and action `a` (the
/// next observation is a copy; only obs and action matter here).
fn batch_of(depth: &[f32], holding: bool, a: [f32; ACTION_DIM]) -> Batch {
    let mut b = Batch::with_capacity(SCENE_H, 1);
    let flag = if holding { 1.0 } else { 0.0 };
    for obs in [&mut b.obs, &mut b.next_obs] {
        obs.extend_from_slice(depth);
        obs.extend(std::iter::repeat_n(flag, depth.len()));
    }
    b.actions.extend_from_slice(&a);
    b.rewards.push(0.0);
    b.terminated.push(false);
    b.truncated.push(false);
    b.expert.push(true);
    b
}

struct Scene {
    depth: Vec<f32>,
    action: [f32; ACTION_DIM],
}

/// The observation of `layout` and the expert's first action in it.
fn observe(env: &mut Env, layout: &SceneLayout) -> Scene {
    let (obs, info) = env.reset_to(layout).unwrap();
    let mut planner = ExpertPlanner::for_env(env);
    let action = planner.act_on(layout, info.holding, 0).0;
    Scene {
        depth: obs.depth,
        action,
    }
}

/// Pixels within the disc the rotation keeps inside the image (outside it
/// the augmentation extends edges while the rotated scene shows more table).
fn in_disc(i: usize) -> bool {
    let (r, c) = (
        (i / SCENE_H) as f32 + 0.5 - SCENE_H as f32 / 2.0,
        (i % SCENE_H) as f32 + 0.5 - SCENE_H as f32 / 2.0,
    );
    r * r + c * c <= (0.45 * SCENE_H as f32).powi(2)
}

/// The drawer expert wraps its grip yaw to ±π/2 (the two-finger gripper is
/// symmetric under a half turn), so a rotation that crosses the wrap yields
/// an equally good expert action with dθ of the other sign. Pick the sense
/// of rotation that stays clear of the wrap; the other tasks are unaffected.
fn rotation_sense(task: TaskKind, target_yaw: f32, magnitude: f32) -> f32 {
    if task == TaskKind::DrawerOpening && target_yaw + magnitude > FRAC_PI_2 - 1e-3 {
        -magnitude
    } else {
        magnitude
    }
}

/// The augmentation rotates an observation and its expert action the way the
/// simulator's rotated scene does: at 90° the images agree to float rounding
/// of the rotated poses and the actions exactly; at a non-right angle (where
/// the expert's per-axis clipping is inactive) the actions agree in
/// direction and length and the images up to resampling at edges.
///
/// At the paper's 128 px; the threshold figures were measured there (seed 5:
/// mean |Δdepth| ≤ 1 mm in the disc at 0.6 rad, ≤ 2.4 % of pixels off by
/// more than 1 cm, all at object edges).
#[test]
fn augmentation_matches_the_simulators_rotated_scene() {
    for task in TaskKind::ALL {
        let cfg = EnvConfig {
            obs_size: SCENE_H,
            ..EnvConfig::for_task(task)
        };
        let mut env = Env::new(cfg.clone()).unwrap();
        let mut rotated_env = Env::new(cfg).unwrap();
        env.reset(Some(5));
        let mut reset_layout = env.layout();
        // `Env::layout` measures the drawer joint, which can read a hair
        // below 0 (−4e-9 m) that `reset_to` then rejects; clamp it.
        reset_layout.drawer_extension = reset_layout.drawer_extension.max(0.0);
        let mut probe = ExpertPlanner::for_env(&env);
        probe.act_on(&reset_layout, false, 0);
        let waypoint = probe.target().expect("the expert heads for a waypoint");

        // 1. Right angle, in the reset scene (its actions may be clipped: a
        //    quarter turn permutes the axes, so clipping commutes with it).
        let theta = rotation_sense(task, waypoint.yaw, FRAC_PI_2);
        let original = observe(&mut env, &reset_layout);
        let rotated = observe(&mut rotated_env, &reset_layout.rotated_about_gripper(theta));
        let mut batch = batch_of(&original.depth, false, original.action);
        rotate_batch(&mut batch, &[f64::from(theta)]).unwrap();
        let worst = batch.obs[..SCENE_H * SCENE_H]
            .iter()
            .zip(&rotated.depth)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst < 2e-4,
            "{task}: 90° observations differ by up to {worst} m"
        );
        assert!(
            original.depth.iter().any(|&d| d > 0.0 && d < 0.3),
            "{task}: something in view"
        );
        let a = batch.action_row(0);
        for k in 0..ACTION_DIM {
            assert!(
                (a[k] - rotated.action[k]).abs() < 1e-4,
                "{task} 90°: augmented action {a:?}, expert in rotated scene {:?}",
                rotated.action
            );
        }

        // 2. Non-right angle near the first waypoint, so no action component
        //    saturates and the expert is exactly equivariant.
        let mut near = reset_layout.clone();
        let w = waypoint.position;
        near.gripper.position = [w[0] + 0.018, w[1] - 0.012, w[2] + 0.01];
        near.gripper.yaw = waypoint.yaw - 0.1;
        let theta = rotation_sense(task, waypoint.yaw, 0.6);
        let original = observe(&mut env, &near);
        let rotated = observe(&mut rotated_env, &near.rotated_about_gripper(theta));
        let a0 = original.action;
        assert!(
            a0[1..3].iter().all(|v| v.abs() < 0.99),
            "{task}: (dx, dy) = {:?} saturated",
            &a0[1..3]
        );
        let mut batch = batch_of(&original.depth, false, a0);
        rotate_batch(&mut batch, &[f64::from(theta)]).unwrap();
        let a = batch.action_row(0);
        let b = rotated.action;
        let (len_a, len_b) = (a[1].hypot(a[2]), b[1].hypot(b[2]));
        assert!(len_a > 0.2, "{task}: a real move, |(dx, dy)| = {len_a}");
        let angle = (a[1] * b[2] - a[2] * b[1]).atan2(a[1] * b[1] + a[2] * b[2]);
        assert!(
            angle.abs() < 1e-3,
            "{task}: rotated action off by {angle} rad: {a:?} vs {b:?}"
        );
        assert!(
            (len_a - len_b).abs() < 1e-4,
            "{task}: lengths {len_a} vs {len_b}"
        );
        for k in [0, 3, 4] {
            assert!(
                (a[k] - b[k]).abs() < 1e-4,
                "{task}: invariant component {k}: {a:?} vs {b:?}"
            );
        }
        // The rotated image also matches the rotated scene away from edges.
        let (mut sum, mut n, mut far) = (0.0f64, 0usize, 0usize);
        for (i, (x, y)) in batch.obs[..SCENE_H * SCENE_H]
            .iter()
            .zip(&rotated.depth)
            .enumerate()
        {
            if in_disc(i) {
                let d = (x - y).abs();
                sum += f64::from(d);
                n += 1;
                far += usize::from(d > 0.01);
            }
        }
        let mean = sum / n as f64;
        assert!(
            mean < 2e-3,
            "{task}: mean |Δdepth| {mean} m inside the disc"
        );
        assert!(
            far * 20 < n,
            "{task}: {far} of {n} pixels differ by more than 1 cm"
        );
        // And it is a real rotation: the unrotated image is much further off.
        let unrotated: f64 = original
            .depth
            .iter()
            .zip(&rotated.depth)
            .enumerate()
            .filter(|(i, _)| in_disc(*i))
            .map(|(_, (x, y))| f64::from((x - y).abs()))
            .sum::<f64>()
            / n as f64;
        assert!(
            unrotated > 3.0 * mean,
            "{task}: rotation changes little ({unrotated} vs {mean})"
        );
        // ρ1 is what `Rotation` applies.
        let expect = Rotation::new(f64::from(theta)).rotate_vector([a0[1], a0[2]]);
        assert_eq!([a[1], a[2]], expect);
    }
}

/// The online agent's path: simulator steps pushed one by one into a buffer.
#[test]
fn simulator_steps_push_into_a_buffer() {
    use crate::buffer::ReplayBuffer;
    use crate::episode::{Frame, Transition};
    let mut env = Env::new(EnvConfig {
        obs_size: H,
        ..EnvConfig::for_task(TaskKind::BlockStacking)
    })
    .unwrap();
    let mut planner = ExpertPlanner::for_env(&env);
    let (mut obs, _) = env.reset(Some(1));
    let mut buffer = ReplayBuffer::with_capacity(H, 3).unwrap();
    for _ in 0..4 {
        let action = planner.act(&env);
        let step = env.step(&action).unwrap();
        let t = Transition {
            obs: Frame::from(&obs),
            action: action.clamped().unwrap(),
            reward: step.reward,
            next_obs: Frame::from(&step.obs),
            terminated: step.terminated,
            truncated: step.truncated,
        };
        buffer.push(&t, true).unwrap();
        obs = step.obs;
    }
    assert_eq!(buffer.len(), 3, "capacity 3 keeps the latest three");
    // Slot 0 was overwritten by the fourth step, whose next obs is the current one.
    assert_eq!(buffer.get(0).0.next_obs.depth, obs.depth.as_slice());
    assert_eq!(buffer.get(0).0.next_obs.holding, obs.holding);
}

/// The side view records 5-channel RGB-D episodes; the expert plans on the
/// state, never on the observation, so a seed's actions (and rewards, ends)
/// are the top-down collection's.
#[test]
fn side_view_collection_has_the_top_down_actions() {
    use equirl_sim::ObsView;
    let h = 24;
    let collect_view = |view| {
        let mut c = config(TaskKind::BlockInBowl, Limit::Episodes(2), 7, 2);
        c.env.obs_size = h;
        c.env.view = view;
        collect_expert(&c, |_, _| {}).unwrap()
    };
    let (top, side) = (collect_view(ObsView::TopDown), collect_view(ObsView::Side));
    assert_eq!(side.meta().view, ObsView::Side);
    assert_eq!(side.meta().env_config["view"], "side");
    assert!(top.meta().env_config.get("view").is_none());
    assert_eq!(side.summary().obs_shape, [5, h, h]);
    for (s, t) in side.episodes().iter().zip(top.episodes()) {
        assert_eq!(s.view(), ObsView::Side);
        assert_eq!(s.seed(), t.seed());
        let (sp, tp) = (s.parts(), t.parts());
        assert_eq!(sp.actions, tp.actions);
        assert_eq!(sp.rewards, tp.rewards);
        assert_eq!(sp.terminations, tp.terminations);
        assert_eq!(sp.truncations, tp.truncations);
        assert_eq!(sp.holding, tp.holding);
        assert_eq!(sp.rgb.len(), (s.len() + 1) * 3 * h * h);
        // Side depth is metres from the camera, not the clipped heightmap.
        assert!(sp.depth.iter().all(|&d| d > 0.4 && d < 1.5), "side depths");
        assert!(s.is_success());
    }
    // Written and read back bit for bit.
    let dir = TempDir::new("collect-side");
    let path = dir.path().join("side");
    write_dataset(&path, &side, false).unwrap();
    assert_eq!(read_dataset(&path, &Expect::default()).unwrap(), side);
}

/// A batch from a side-view buffer is `[B, 5, H, H]` and each observation's
/// channels are the simulator's own `write_channels` of it.
#[test]
fn side_view_batches_hold_the_simulators_channels() {
    use crate::buffer::ReplayBuffer;
    use equirl_sim::{ObsView, VecEnv, expert_policy, run_episodes};
    let h = 24;
    let env = EnvConfig {
        obs_size: h,
        view: ObsView::Side,
        ..EnvConfig::for_task(TaskKind::DrawerOpening)
    };
    let mut vec_env = VecEnv::new(env.clone(), 1, 1).unwrap();
    let played = run_episodes(&mut vec_env, &[3], true, expert_policy(&env, 1), |_, _| {}).unwrap();
    let sim = &played[0];
    let ep = from_sim(sim, h, None).unwrap();
    let mut buffer = ReplayBuffer::for_view(ObsView::Side, h);
    buffer.push_episode(&ep, true).unwrap();
    let all: Vec<usize> = (0..buffer.len()).collect();
    let batch = buffer.gather(&all).unwrap();
    let frame = 5 * h * h;
    assert_eq!((batch.len(), batch.channels()), (sim.len(), 5));
    assert_eq!(batch.obs.len(), sim.len() * frame);
    let mut expected = vec![0.0; frame];
    for t in 0..sim.len() {
        sim.observations[t].write_channels(&mut expected);
        assert_eq!(batch.obs_row(t), expected.as_slice(), "obs {t}");
        sim.observations[t + 1].write_channels(&mut expected);
        assert_eq!(batch.next_obs_row(t), expected.as_slice(), "next obs {t}");
    }
    // A top-down buffer refuses the episode, and a top-down recording of a
    // side-view observation is named by its seed.
    assert!(ReplayBuffer::new(h).push_episode(&ep, true).is_err());
    let mut mixed = sim.clone();
    mixed.observations[1].rgb = None;
    let err = from_sim(&mixed, h, None).unwrap_err().to_string();
    assert!(
        err.contains("episode of seed 3: observation 1 is a top-down frame"),
        "{err}"
    );
}
