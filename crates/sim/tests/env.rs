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
    for task in TaskKind::ALL {
        for model in [FingerModel::Dynamic, FingerModel::Kinematic] {
            let cfg = EnvConfig {
                finger_model: model,
                ..config(task, 48)
            };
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
}

/// Tolerance 0.2 mm: float rounding of the rotated poses on tilted surfaces, far below one
/// 8-bit depth level (1.6 mm); a pixel landing on the wrong side of an edge would differ by
/// centimetres.
/// `numpy.rot90(img, k=1)`: `out[r][c] = in[c][H − 1 − r]`.
fn rot90(img: &[f32], n: usize) -> Vec<f32> {
    let mut out = vec![0.0; n * n];
    for r in 0..n {
        for c in 0..n {
            out[r * n + c] = img[c * n + (n - 1 - r)];
        }
    }
    out
}

#[test]
fn rotating_the_scene_by_90_degrees_rotates_the_observation() {
    let n = 96;
    for task in TaskKind::ALL {
        let mut env = Env::new(config(task, n)).unwrap();
        let mut rotated_env = Env::new(config(task, n)).unwrap();
        let mut planner = ExpertPlanner::for_env(&env);
        env.reset(Some(3));
        // Check at reset and after a few expert steps (gripper turned, lowered, closing).
        for step in 0..4 {
            let layout = env.layout();
            let (original, _) = env.reset_to(&layout).unwrap();
            let (rotated, _) = rotated_env
                .reset_to(&layout.rotated_about_gripper(std::f32::consts::FRAC_PI_2))
                .unwrap();
            let expected = rot90(&original.depth, n);
            let worst = expected
                .iter()
                .zip(&rotated.depth)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(
                worst < 2e-4,
                "{task} step {step}: rotated observation differs by up to {worst} m"
            );
            // The image must not be trivially symmetric: something besides the table shows.
            assert!(
                original.depth.iter().any(|&d| d < 0.3 && d > 0.0),
                "{task}: no object in view"
            );
            let a = planner.act(&env);
            env.step(&a).unwrap();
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

fn serde_json_like(layout: &equirl_sim::SceneLayout) -> String {
    format!("{layout:?}")
}
