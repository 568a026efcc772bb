use equirl_sim::*;
fn main() {
    let task: TaskKind = std::env::args()
        .nth(1)
        .unwrap_or("block_in_bowl".into())
        .parse()
        .unwrap();
    let n: u64 = std::env::args()
        .nth(2)
        .map(|s| s.parse().unwrap())
        .unwrap_or(20);
    let model = std::env::args()
        .nth(3)
        .map(|s| s.parse().unwrap())
        .unwrap_or(FingerModel::Dynamic);
    let mut env = Env::new(EnvConfig {
        finger_model: model,
        ..EnvConfig::for_task(task)
    })
    .unwrap();
    let mut planner = ExpertPlanner::for_env(&env);
    let t0 = std::time::Instant::now();
    let (mut succ, mut steps, mut ret) = (0, 0, 0.0);
    for ep in 0..n {
        env.reset(Some(ep));
        loop {
            let a = planner.act(&env);
            let s = env.step(&a).unwrap();
            steps += 1;
            if std::env::var("V").is_ok() {
                println!(
                    "ep{ep} st{} a={:?} hold={} g={:?} lay={:?}",
                    s.info.episode_step,
                    a.0,
                    s.info.holding,
                    s.info.gripper,
                    env.layout().objects
                );
            }
            if s.terminated || s.truncated {
                if s.terminated {
                    succ += 1;
                    ret += 0.99f64.powi(s.info.episode_step as i32 - 1);
                } else {
                    println!("ep {ep} failed: {:?}", env.layout());
                }
                break;
            }
        }
    }
    let dt = t0.elapsed().as_secs_f64();
    println!(
        "{task}: success {succ}/{n} mean len {:.2} ret {:.3} steps/s {:.0}",
        steps as f64 / n as f64,
        ret / n as f64,
        steps as f64 / dt
    );
}
