//! The vector environment and the episode runner: independence of the thread count, seed
//! order, SAME_STEP auto-reset.

use equirl_sim::{
    Action, Env, EnvConfig, ExpertPlanner, TaskKind, VecEnv, expert_policy, run_episodes,
    stack_observations,
};

#[test]
fn run_episodes_is_independent_of_threads_and_slots() {
    let config = EnvConfig {
        obs_size: 32,
        ..EnvConfig::for_task(TaskKind::BlockStacking)
    };
    let seeds: Vec<u64> = (100..106).collect();
    let run = |slots: usize, threads: usize| {
        let mut envs = VecEnv::new(config.clone(), slots, threads).unwrap();
        let mut calls = 0;
        let eps = run_episodes(
            &mut envs,
            &seeds,
            true,
            expert_policy(&config, slots),
            |done, total| {
                calls += 1;
                assert!(done <= total);
            },
        )
        .unwrap();
        assert_eq!(calls, seeds.len());
        eps
    };
    let one = run(1, 1);
    assert_eq!(one, run(3, 3), "3 slots on 3 threads differ from 1 on 1");
    assert_eq!(one, run(4, 2), "4 slots on 2 threads differ from 1 on 1");
    assert_eq!(one.iter().map(|e| e.seed).collect::<Vec<_>>(), seeds);
    // Each episode equals a plain single-env run of its seed.
    let mut env = Env::new(config.clone()).unwrap();
    let mut planner = ExpertPlanner::for_env(&env);
    let (obs, _) = env.reset(Some(103));
    let mut observations = vec![obs];
    loop {
        let s = env.step(&planner.act(&env)).unwrap();
        observations.push(s.obs);
        if s.terminated || s.truncated {
            break;
        }
    }
    assert_eq!(one[3].observations, observations);
    assert_eq!(one[3].observations.len(), one[3].len() + 1);
}

#[test]
fn vec_env_auto_resets_in_the_same_step() {
    let config = EnvConfig {
        obs_size: 24,
        max_steps: 2,
        ..EnvConfig::for_task(TaskKind::BlockInBowl)
    };
    let run = |threads: usize| {
        let mut envs = VecEnv::new(config.clone(), 3, threads).unwrap();
        let (obs0, _) = envs.reset(40);
        let hover = vec![Action::new(1.0, 0.3, -0.2, 0.0, 0.1); 3];
        let s1 = envs.step(&hover).unwrap();
        assert!(s1.final_obs.iter().all(Option::is_none));
        let s2 = envs.step(&hover).unwrap();
        (obs0, s1, s2)
    };
    let (obs0, s1, s2) = run(1);
    assert!(s2.truncated.iter().all(|&t| t));
    // The returned observation is the reset of the next episode (seed 40 + 3 + k)…
    for k in 0..3 {
        let mut env = Env::new(config.clone()).unwrap();
        let (fresh, _) = env.reset(Some(43 + k as u64));
        assert_eq!(s2.obs[k], fresh);
        assert_eq!(s2.infos[k].episode_step, 0);
        assert_eq!(s2.final_info[k].unwrap().episode_step, 2);
        assert_ne!(s2.final_obs[k].as_ref().unwrap(), &s2.obs[k]);
    }
    assert_eq!(stack_observations(&s2.obs).len(), 3 * 2 * 24 * 24);
    assert_eq!(
        run(3),
        (obs0, s1, s2),
        "VecEnv results depend on the thread count"
    );
}
