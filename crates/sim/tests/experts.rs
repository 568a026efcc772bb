//! The expert planners' success and returns over 100 episodes (seed 0) against the reference
//! benchmark's figures, and a random policy's success rate. Slow in debug builds, so ignored
//! by default; CI runs them with `--include-ignored` in release mode.

use equirl_sim::{
    EnvConfig, PolicyInput, RandomPolicy, SimError, TaskKind, VecEnv, expert_policy, run_episodes,
};

/// Mean discounted returns of the reference expert (drot π/8), to be matched within ±0.03.
fn reference_return(task: TaskKind) -> f64 {
    match task {
        TaskKind::DrawerOpening => 0.919,
        TaskKind::BlockInBowl => 0.894,
        TaskKind::BlockStacking => 0.895,
    }
}

#[test]
#[ignore = "100 episodes per task: run in release (CI does)"]
fn experts_succeed_with_reference_returns() {
    for task in TaskKind::ALL {
        let config = EnvConfig::for_task(task);
        let mut envs = VecEnv::new(config.clone(), 2, 2).unwrap();
        let seeds: Vec<u64> = (0..100).collect();
        let eps = run_episodes(
            &mut envs,
            &seeds,
            false,
            expert_policy(&config, 2),
            |_, _| {},
        )
        .unwrap();
        let successes = eps.iter().filter(|e| e.terminated).count();
        let ret = eps.iter().map(|e| e.discounted_return(0.99)).sum::<f64>() / 100.0;
        eprintln!("{task}: {successes}/100, mean return {ret:.3}");
        assert!(successes >= 98, "{task}: expert succeeded {successes}/100");
        assert!(
            (ret - reference_return(task)).abs() <= 0.03,
            "{task}: mean return {ret:.3}, reference {}",
            reference_return(task)
        );
    }
}

#[test]
#[ignore = "100 random episodes per task: run in release (CI does)"]
fn random_policy_rarely_succeeds() {
    for task in TaskKind::ALL {
        let config = EnvConfig {
            obs_size: 32,
            ..EnvConfig::for_task(task)
        };
        let mut envs = VecEnv::new(config, 2, 2).unwrap();
        let seeds: Vec<u64> = (0..100).collect();
        let mut rngs = [RandomPolicy::new(1), RandomPolicy::new(2)];
        let policy = |input: &PolicyInput<'_>| -> Result<_, SimError> {
            Ok(input.slots.iter().map(|&k| rngs[k].act()).collect())
        };
        let eps = run_episodes(&mut envs, &seeds, false, policy, |_, _| {}).unwrap();
        let successes = eps.iter().filter(|e| e.terminated).count();
        eprintln!("{task}: random policy {successes}/100");
        assert!(
            successes <= 2,
            "{task}: random policy succeeded {successes}/100"
        );
        assert!(
            eps.iter()
                .all(|e| e.terminated || (e.truncated && e.len() == 50))
        );
    }
}
