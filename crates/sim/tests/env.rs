//! Behaviour of one environment: determinism, the rotation symmetry of observations, the
//! rasteriser against the ray-cast oracle, input validation, grasping.

use equirl_sim::render::encode_depth;
use equirl_sim::{Action, Env, EnvConfig, ExpertPlanner, FingerModel, SimError, TaskKind};

fn config(task: TaskKind, size: usize) -> EnvConfig {
    EnvConfig {
        obs_size: size,
        ..EnvConfig::for_task(task)
    }
}

/// Every task with each finger model, at observation side `size`.
fn every_task_and_finger_model(size: usize) -> Vec<(TaskKind, FingerModel, EnvConfig)> {
    let models = [FingerModel::Dynamic, FingerModel::Kinematic];
    TaskKind::ALL
        .into_iter()
        .flat_map(|task| {
            models.map(|finger_model| {
                let cfg = EnvConfig {
                    finger_model,
                    ..config(task, size)
                };
                (task, finger_model, cfg)
            })
        })
        .collect()
}

/// Plays `steps` expert steps (or to the episode's end), recording every observation's bytes,
/// rewards and flags.
/// Observation bits, rewards and (terminated, truncated, holding) flags of an episode.
type Recording = (Vec<u32>, Vec<f32>, Vec<(bool, bool, bool)>);

fn record(env: &mut Env, seed: u64, steps: usize) -> Recording {
    let mut planner = ExpertPlanner::for_env(env);
    let (obs, _) = env.reset(Some(seed));
    let mut bits: Vec<u32> = obs.depth.iter().map(|v| v.to_bits()).collect();
    let (mut rewards, mut flags) = (Vec::new(), Vec::new());
    for _ in 0..steps {
        let s = env.step(&planner.act(env)).unwrap();
        bits.extend(s.obs.depth.iter().map(|v| v.to_bits()));
        rewards.push(s.reward);
        flags.push((s.terminated, s.truncated, s.obs.holding));
        if s.terminated || s.truncated {
            break;
        }
    }
    (bits, rewards, flags)
}

#[test]
fn same_seed_gives_bitwise_identical_episodes() {
    for (task, model, cfg) in every_task_and_finger_model(48) {
        let a = record(&mut Env::new(cfg.clone()).unwrap(), 7, 50);
        let b = record(&mut Env::new(cfg.clone()).unwrap(), 7, 50);
        assert_eq!(a, b, "{task} {model}: two runs of seed 7 differ");
        let c = record(&mut Env::new(cfg).unwrap(), 8, 50);
        assert_ne!(
            a.0, c.0,
            "{task} {model}: seeds 7 and 8 gave the same observations"
        );
    }
}

/// `numpy.rot90(img, k)`: `k` quarter-turns counter-clockwise as displayed; one turn is
/// `out[r][c] = in[c][H − 1 − r]`.
fn rot90(img: &[f32], n: usize, k: usize) -> Vec<f32> {
    let mut img = img.to_vec();
    for _ in 0..k % 4 {
        let mut out = vec![0.0; n * n];
        for r in 0..n {
            for c in 0..n {
                out[r * n + c] = img[c * n + (n - 1 - r)];
            }
        }
        img = out;
    }
    img
}

/// Pixels where `b` is not `a` up to float rounding: a painted finger pixel (exactly 0) on
/// one side only, or depths more than 0.2 mm apart. The tolerance covers the rounding of the
/// rotated poses on tilted surfaces, far below one 8-bit depth level (1.6 mm); a pixel that
/// switched object or fell on the other side of an edge would differ by centimetres.
fn mismatches(a: &[f32], b: &[f32], n: usize) -> Vec<(usize, usize, f32, f32)> {
    (0..n * n)
        .filter(|&i| (a[i] == 0.0) != (b[i] == 0.0) || (a[i] - b[i]).abs() > 2e-4)
        .map(|i| (i / n, i % n, a[i], b[i]))
        .collect()
}

/// Observation sides the presets and tests use; at 64 (the cpu preset) the sides of the
/// painted finger squares fall exactly on columns of pixel centres at yaw 0.
const SIZES: [usize; 5] = [32, 48, 64, 96, 128];

#[test]
fn rotating_the_scene_by_quarter_turns_rotates_the_observation() {
    use std::f32::consts::FRAC_PI_2;
    for n in SIZES {
        for task in TaskKind::ALL {
            let mut live = Env::new(config(task, n)).unwrap();
            let mut original_env = Env::new(config(task, n)).unwrap();
            let mut rotated_env = Env::new(config(task, n)).unwrap();
            let mut planner = ExpertPlanner::for_env(&live);
            for seed in [3, 5] {
                live.reset(Some(seed));
                // At reset and along the expert's episode (turned, lowered, closed, carrying).
                for step in 0..10 {
                    let layout = live.layout();
                    let (original, _) = original_env.reset_to(&layout).unwrap();
                    for k in 1..4 {
                        let turned = layout.rotated_about_gripper(k as f32 * FRAC_PI_2);
                        let (rotated, _) = rotated_env.reset_to(&turned).unwrap();
                        let bad = mismatches(&rot90(&original.depth, n, k), &rotated.depth, n);
                        assert!(
                            bad.is_empty(),
                            "{task} {n} px seed {seed} step {step}, {k} quarter-turns: {} \
                             pixels differ (row, col, expected, got): {:?}",
                            bad.len(),
                            &bad[..bad.len().min(8)]
                        );
                        assert_eq!(original.holding, rotated.holding);
                    }
                    // Not trivially symmetric: an object and both fingers are in view.
                    assert!(original.depth.iter().any(|&d| d < 0.3 && d > 0.0));
                    assert!(original.depth.contains(&0.0));
                    let s = live.step(&planner.act(&live)).unwrap();
                    if s.terminated || s.truncated {
                        break;
                    }
                }
            }
        }
    }
}

#[test]
fn rasteriser_matches_ray_casting() {
    for task in TaskKind::ALL {
        let mut env = Env::new(config(task, 64)).unwrap();
        let mut planner = ExpertPlanner::for_env(&env);
        env.reset(Some(11));
        for step in 0..8 {
            let raster = env.raster_depth_unpainted();
            let rays = env.raycast_depth();
            let bad = raster
                .iter()
                .zip(&rays)
                .filter(|(a, b)| (*a - *b).abs() > 1e-4)
                .count();
            assert_eq!(
                bad, 0,
                "{task} step {step}: {bad} pixels differ between rasteriser and ray casts"
            );
            let a = planner.act(&env);
            if env.step(&a).unwrap().terminated {
                break;
            }
        }
    }
}

#[test]
fn reset_observation_matches_the_reference_encoding() {
    let mut env = Env::new(config(TaskKind::BlockStacking, 128)).unwrap();
    let (obs, info) = env.reset(Some(0));
    assert_eq!(info.gripper.position, [0.45, 0.0, 0.2]);
    let bytes = obs.depth_u8();
    // The table at gripper z 0.2 is at 0.32 m → 204; the painted fingers are two 6×6 squares.
    let table = bytes.iter().filter(|&&b| b == 204).count();
    assert!(table > 128 * 128 * 3 / 4, "only {table} table pixels");
    let black: Vec<usize> = (0..bytes.len()).filter(|&i| bytes[i] == 0).collect();
    assert_eq!(black.len(), 72, "finger squares should cover 2 × 36 pixels");
    // At yaw 0 the fingers sit above and below the centre, symmetric about it.
    let rows: Vec<usize> = black.iter().map(|i| i / 128).collect();
    let cols: Vec<usize> = black.iter().map(|i| i % 128).collect();
    assert_eq!(
        (*cols.iter().min().unwrap(), *cols.iter().max().unwrap()),
        (61, 66)
    );
    assert_eq!(rows.iter().min().unwrap() + rows.iter().max().unwrap(), 127);
    // A resting cube's top (z 0.05) is 0.27 m below the camera plane.
    assert!(bytes.contains(&encode_depth(0.27)));
    assert_eq!(encode_depth(0.32), 204);
    assert_eq!(encode_depth(1.0), 204);
    assert_eq!(encode_depth(-0.1), 0);
}

#[test]
fn channel_layout_puts_the_holding_flag_in_channel_one() {
    let mut env = Env::new(config(TaskKind::BlockInBowl, 32)).unwrap();
    let (obs, _) = env.reset(Some(1));
    let ch = obs.to_channels();
    assert_eq!(ch.len(), 2 * 32 * 32);
    assert_eq!(&ch[..32 * 32], &obs.depth[..]);
    assert!(ch[32 * 32..].iter().all(|&v| v == 0.0));
}

#[test]
fn bad_input_gets_clear_errors_or_documented_clamps() {
    let err = "stack_blocks".parse::<TaskKind>().unwrap_err().to_string();
    for name in [
        "drawer_opening",
        "block_in_bowl",
        "block_stacking",
        "stack_blocks",
    ] {
        assert!(err.contains(name), "error {err:?} does not mention {name}");
    }
    for (round_trip, task) in TaskKind::ALL
        .iter()
        .map(|t| (t.to_string().parse::<TaskKind>().unwrap(), *t))
    {
        assert_eq!(round_trip, task);
    }
    let small = Env::new(EnvConfig {
        obs_size: 8,
        ..EnvConfig::default()
    });
    match small {
        Err(SimError::InvalidConfig {
            field: "obs_size",
            value,
            ..
        }) => assert_eq!(value, "8"),
        other => panic!("obs_size 8 accepted: {:?}", other.err()),
    }
    assert!(
        Env::new(EnvConfig {
            drot: f32::NAN,
            ..EnvConfig::default()
        })
        .is_err()
    );

    let mut env = Env::new(config(TaskKind::BlockInBowl, 32)).unwrap();
    assert_eq!(
        env.step(&Action::default()).unwrap_err(),
        SimError::NotReset
    );
    env.reset(Some(0));
    let err = env
        .step(&Action::new(0.0, f32::NAN, 0.0, 0.0, 0.0))
        .unwrap_err();
    assert!(
        matches!(err, SimError::NonFiniteAction { index: 1, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("dx"));
    assert!(Action::from_slice(&[0.0; 4]).is_err());

    // Out-of-range components are clamped: 7 behaves exactly like 1.
    let mut a = Env::new(config(TaskKind::BlockInBowl, 32)).unwrap();
    let mut b = Env::new(config(TaskKind::BlockInBowl, 32)).unwrap();
    a.reset(Some(5));
    b.reset(Some(5));
    let sa = a.step(&Action::new(7.0, -3.0, 9.0, -100.0, 2.0)).unwrap();
    let sb = b.step(&Action::new(1.0, -1.0, 1.0, -1.0, 1.0)).unwrap();
    assert_eq!(sa, sb);
    // And the gripper target is clipped to the workspace (z ≥ 0.01 after large descents).
    for _ in 0..6 {
        a.step(&Action::new(1.0, -1.0, 1.0, -1.0, 0.0)).unwrap();
    }
    let p = a.info().gripper.position;
    assert_eq!(p, [0.30, 0.15, 0.01]);
}

#[test]
fn time_limit_truncates_without_terminating() {
    let mut env = Env::new(EnvConfig {
        max_steps: 3,
        ..config(TaskKind::BlockStacking, 32)
    })
    .unwrap();
    env.reset(Some(0));
    let hover = Action::new(1.0, 0.0, 0.0, 0.0, 0.0);
    assert!(!env.step(&hover).unwrap().truncated);
    assert!(!env.step(&hover).unwrap().truncated);
    let last = env.step(&hover).unwrap();
    assert!(last.truncated && !last.terminated && last.reward == 0.0);
    assert!(matches!(
        env.step(&hover),
        Err(SimError::EpisodeOver { step: 3 })
    ));
}

#[test]
fn lifted_cube_stays_in_the_gripper() {
    for model in [FingerModel::Dynamic, FingerModel::Kinematic] {
        let mut env = Env::new(EnvConfig {
            finger_model: model,
            ..config(TaskKind::BlockInBowl, 32)
        })
        .unwrap();
        let mut planner = ExpertPlanner::for_env(&env);
        env.reset(Some(2));
        let mut lifted_steps = 0;
        for _ in 0..50 {
            let s = env.step(&planner.act(&env)).unwrap();
            let cube_z = env.layout().objects[0].position[2];
            if s.info.holding && cube_z > 0.08 {
                lifted_steps += 1;
                // Held: the cube moves with the grasp point.
                let gz = s.info.gripper.position[2];
                assert!(
                    (cube_z - gz).abs() < 0.01,
                    "{model}: cube at z {cube_z}, grasp point at {gz}"
                );
            }
            if s.terminated || s.truncated {
                assert!(s.terminated, "{model}: episode did not succeed");
                break;
            }
        }
        assert!(
            lifted_steps >= 2,
            "{model}: the cube was carried for only {lifted_steps} steps"
        );
    }
}

#[test]
fn layout_round_trip_rebuilds_the_same_scene() {
    let mut env = Env::new(config(TaskKind::DrawerOpening, 48)).unwrap();
    let (obs, _) = env.reset(Some(4));
    let layout = env.layout();
    let json = serde_json_like(&layout);
    let (again, _) = env.reset_to(&layout).unwrap();
    assert_eq!(
        obs, again,
        "rebuilding from the layout changed the observation ({json})"
    );
    let mut wrong = layout.clone();
    wrong.objects.push(wrong.objects[0]);
    assert!(matches!(
        env.reset_to(&wrong),
        Err(SimError::InvalidLayout { .. })
    ));
}

#[test]
fn layouts_of_live_scenes_rebuild_after_reset_and_steps() {
    for (task, model, cfg) in every_task_and_finger_model(24) {
        let mut env = Env::new(cfg.clone()).unwrap();
        let mut rebuilt = Env::new(cfg).unwrap();
        let mut planner = ExpertPlanner::for_env(&env);
        for seed in [0, 5, 12] {
            env.reset(Some(seed));
            for step in 0..50 {
                let layout = env.layout();
                rebuilt.reset_to(&layout).unwrap_or_else(|e| {
                    panic!("{task} {model} seed {seed} step {step}: {e} ({layout:?})")
                });
                // The rebuilt scene reads back as the layout it was built from (its
                // quaternions renormalised).
                let again = rebuilt.layout();
                assert_eq!(again.gripper.position, layout.gripper.position);
                assert_eq!(again.gripper.yaw, layout.gripper.yaw);
                assert!((again.gripper.open_ratio - layout.gripper.open_ratio).abs() < 1e-4);
                assert!((again.drawer_extension - layout.drawer_extension).abs() < 1e-5);
                for (a, b) in again.objects.iter().zip(&layout.objects) {
                    assert_eq!(a.position, b.position, "{task} {model} seed {seed}");
                    let turn = a.rotation.iter().zip(&b.rotation);
                    assert!(turn.map(|(p, q)| (p - q).abs()).all(|d| d < 1e-6));
                }
                let s = env.step(&planner.act(&env)).unwrap();
                if s.terminated || s.truncated {
                    break;
                }
            }
        }
    }
    // Rounding slack is accepted and clamped; a real excursion is not.
    let mut env = Env::new(config(TaskKind::DrawerOpening, 24)).unwrap();
    env.reset(Some(5));
    let mut layout = env.layout();
    layout.drawer_extension = -4e-9;
    layout.gripper.open_ratio = 1.0 + 1e-7;
    env.reset_to(&layout).unwrap();
    assert_eq!(env.layout().drawer_extension, 0.0);
    assert!(env.layout().gripper.open_ratio <= 1.0);
    layout.drawer_extension = -0.01;
    let err = env.reset_to(&layout).unwrap_err().to_string();
    assert!(err.contains("-0.01") && err.contains("[0, 0.2]"), "{err}");
}

fn serde_json_like(layout: &equirl_sim::SceneLayout) -> String {
    format!("{layout:?}")
}
