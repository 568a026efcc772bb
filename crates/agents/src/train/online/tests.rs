use std::sync::atomic::Ordering;

use super::*;
use crate::eval::EvalSettings;
use crate::eval::evaluate;
use crate::testutil::online::{plan, quiet, run_dir, spec};
use crate::testutil::{csv_without_time, fixed_batch, jsonl_without_time, read, weight_tensors};

/// SACfD improves its greedy evaluation return over a fixed budget from
/// the start: drawer opening (the shortest expert episodes, 9 steps) at
/// 32 px with kinematic fingers and a 15-step limit, 30 expert episodes
/// of which the 20 evaluation scenes are the first (the same seeds), one
/// environment, 1600 environment steps = 1600 updates at lr 1e-3, no
/// augmentation. Deterministic (one thread, fixed seeds). When written
/// (6 evaluation scenes): 0 at the start, 0.155 (1 success in 6) at the
/// end; with the capped tanh log-det and Xavier CNN init (issue 12) those
/// 6 scenes gave 0 and 0, and 20 scenes give 0 → 0.094 (2 in 20). Slow
/// (1600 updates: about a minute on an idle core), hence ignored by default.
#[test]
#[ignore]
fn sacfd_improves_its_evaluation_return_from_the_start() {
    let dir = run_dir("improves");
    let overrides = [
        "env.task=drawer_opening",
        "env.finger_model=kinematic",
        "env.max_steps=15",
        "online.envs=1",
        "online.batch_size=32",
        "online.expert_episodes=30",
        "online.expert_seed_base=1000000",
        "online.buffer_capacity=5000",
        "online.eval_every=1600",
        "online.log_every=400",
        "online.max_env_steps=1600",
        "eval.episodes=20",
        "eval.envs=10",
        "train.lr=1e-3",
        "augment.enabled=false",
    ];
    let plan = plan(spec(&dir, &overrides, StartMode::Fresh, None));
    assert_eq!(
        plan.config.eval.seed_base, plan.config.online.expert_seed_base,
        "the evaluation scenes are demonstrated"
    );
    let fresh = Agent::new(&plan.config, &plan.launch.device).unwrap();
    let env = sim_env_config(&plan.config.env);
    let settings = EvalSettings::from_config(&plan.config, 1);
    let start = evaluate(&fresh.policy(), &env, &settings, |_, _| {}).unwrap();
    let s = train_online(&plan, &mut quiet).unwrap();
    assert_eq!((s.status, s.updates), (OnlineStatus::Complete, 1600));
    let end = s.last_eval.unwrap();
    assert!(
        end.mean_return > start.mean_return,
        "return {} at the start, {} after 1600 env steps",
        start.mean_return,
        end.mean_return
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Timers and parameter ids out of a checkpoint's state.json.
fn state_without_times(dir: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_str(&read(&dir.join("state.json"))).unwrap();
    v.as_object_mut().unwrap().remove("param_ids").unwrap();
    let extra = v["extra"].as_object_mut().unwrap();
    for key in [
        "window_train_s",
        "window_wall_s",
        "train_s",
        "env_s",
        "eval_s",
        "wall_s",
    ] {
        extra.remove(key).expect("a timer");
    }
    v
}

fn without_times(mut s: OnlineSummary) -> OnlineSummary {
    (s.wall_s, s.train_s, s.env_s, s.eval_s) = (0.0, 0.0, 0.0, 0.0);
    s
}

/// Settings of the loop tests: 2 environments, 2 expert episodes, a
/// buffer small enough to wrap (the expert episodes are evicted).
const LOOP: &[&str] = &[
    "online.max_env_steps=40",
    "online.eval_every=20",
    "online.log_every=10",
    "online.buffer_capacity=40",
    "eval.episodes=2",
];

/// A run stopped mid-episode (and with a wrapped buffer) and resumed
/// from its directory alone ends bitwise as the uninterrupted run: the
/// metrics, the summary, the buffer log, the checkpoint's weights and
/// loop state, and — Adam's moments included — the losses of further
/// updates.
#[test]
fn a_resumed_online_run_ends_identical_to_an_uninterrupted_one() {
    let whole = run_dir("whole");
    let a = train_online(
        &plan(spec(&whole, LOOP, StartMode::Fresh, None)),
        &mut quiet,
    )
    .unwrap();
    assert_eq!(a.status, OnlineStatus::Complete);
    assert_eq!((a.env_steps, a.evaluations), (40, 2));
    assert!(
        a.buffer_transitions == 40 && a.expert_transitions < 40,
        "{a:?}"
    );

    let split = run_dir("split");
    let flag = Arc::new(AtomicBool::new(false));
    let first = plan(spec(&split, LOOP, StartMode::Fresh, None)).with_stop(flag.clone());
    let stopped = train_online(&first, &mut |p: &OnlineProgress| {
        if p.env_steps >= 14 {
            flag.store(true, Ordering::SeqCst);
        }
    })
    .unwrap();
    assert_eq!(stopped.status, OnlineStatus::Interrupted);
    assert_eq!(stopped.env_steps, 14);
    let resumed = OnlinePlan::new(OnlineSpec::of_run_dir(&split).unwrap(), Device::flex()).unwrap();
    let b = train_online(&resumed, &mut quiet).unwrap();

    assert_eq!(without_times(a), without_times(b));
    assert_eq!(csv_without_time(&whole), csv_without_time(&split));
    assert_eq!(jsonl_without_time(&whole), jsonl_without_time(&split));
    let log = |d: &Path| std::fs::read(d.join(BUFFER_FILE)).unwrap();
    assert!(log(&whole) == log(&split), "buffer logs differ");
    let latest = |d: &Path| Checkpoints::new(d, 1).latest().unwrap().unwrap();
    let (la, lb) = (latest(&whole), latest(&split));
    assert_eq!(la.file_name(), lb.file_name());
    assert_eq!(weight_tensors(&la), weight_tensors(&lb));
    assert_eq!(state_without_times(&la), state_without_times(&lb));
    let device = Device::flex();
    let continued = |dir: &Path| {
        let loaded = crate::checkpoint::load_checkpoint(dir, &device).unwrap();
        let (bs, h) = (loaded.config.online.batch_size, loaded.config.env.obs_size);
        let mut agent = loaded.agent;
        (0..2)
            .map(|k| {
                let (batch, _) = fixed_batch(50 + k, bs, h, &device);
                let flags: Vec<bool> = (0..bs).map(|i| i % 2 == 0).collect();
                agent.update(&batch.with_expert(&flags).unwrap()).unwrap()
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(continued(&la), continued(&lb), "losses of further updates");
    for d in [whole, split] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// The online loop runs the side view too: 5-channel observations act,
/// fill a side-view buffer and its log (which used to be top-down only,
/// so the first stored transition failed), and a run stopped and resumed
/// from its log ends as the uninterrupted one.
#[test]
fn a_side_view_online_run_stores_and_resumes_its_buffer() {
    let side: Vec<&str> = [LOOP, &["env.view=side", "augment.enabled=false"]].concat();
    let whole = run_dir("side-whole");
    let a = train_online(
        &plan(spec(&whole, &side, StartMode::Fresh, None)),
        &mut quiet,
    )
    .unwrap();
    assert_eq!((a.status, a.env_steps), (OnlineStatus::Complete, 40));
    let split = run_dir("side-split");
    let flag = Arc::new(AtomicBool::new(false));
    let first = plan(spec(&split, &side, StartMode::Fresh, None)).with_stop(flag.clone());
    let stopped = train_online(&first, &mut |p: &OnlineProgress| {
        if p.env_steps >= 14 {
            flag.store(true, Ordering::SeqCst);
        }
    })
    .unwrap();
    assert_eq!(stopped.status, OnlineStatus::Interrupted);
    let resumed = OnlinePlan::new(OnlineSpec::of_run_dir(&split).unwrap(), Device::flex()).unwrap();
    let b = train_online(&resumed, &mut quiet).unwrap();
    assert_eq!(without_times(a), without_times(b));
    let log = |d: &Path| std::fs::read(d.join(BUFFER_FILE)).unwrap();
    assert!(log(&whole) == log(&split), "buffer logs differ");
    assert_eq!(&log(&whole)[..8], b"EQRLBUFS", "a side-view log");
    for d in [whole, split] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// A run stopped at a low threshold and resumed with a higher one ends
/// bitwise as a run started for the higher one (so one run yields the
/// near-random and then the medium policy); the checkpoint that reached
/// the low one is kept aside, and lowering a threshold is refused.
#[test]
fn raising_the_threshold_continues_as_a_run_started_for_it() {
    let (low, high) = (-1.0, 1e9);
    let direct = run_dir("high");
    let a = train_online(
        &plan(spec(&direct, LOOP, StartMode::Fresh, Some(high))),
        &mut quiet,
    )
    .unwrap();
    assert_eq!((a.status, a.env_steps), (OnlineStatus::Exhausted, 40));

    let raised = run_dir("raised");
    let first = train_online(
        &plan(spec(&raised, LOOP, StartMode::Fresh, Some(low))),
        &mut quiet,
    )
    .unwrap();
    assert_eq!((first.status, first.env_steps), (OnlineStatus::Reached, 20));
    let mut lower = OnlineSpec::of_run_dir(&raised).unwrap();
    lower.threshold = Some(low - 1.0);
    let err = OnlinePlan::new(lower, Device::flex()).unwrap_err();
    assert!(err.to_string().contains("can only be raised"), "{err}");

    let mut higher = OnlineSpec::of_run_dir(&raised).unwrap();
    higher.threshold = Some(high);
    let resumed = OnlinePlan::new(higher, Device::flex()).unwrap();
    assert!(
        resumed.launch.notes.iter().any(|n| n.contains("rises")),
        "{:?}",
        resumed.launch.notes
    );
    let b = train_online(&resumed, &mut quiet).unwrap();
    assert_eq!(without_times(a), without_times(b));
    assert_eq!(csv_without_time(&direct), csv_without_time(&raised));
    let log = |d: &Path| std::fs::read(d.join(BUFFER_FILE)).unwrap();
    assert!(log(&direct) == log(&raised), "buffer logs differ");
    let latest = |d: &Path| Checkpoints::new(d, 1).latest().unwrap().unwrap();
    assert_eq!(
        weight_tensors(&latest(&direct)),
        weight_tensors(&latest(&raised))
    );
    assert!(!raised.join(REACHED_DIR).exists());
    let aside = raised_reached_dir(&raised, low);
    assert!(Checkpoints::new(&aside, 1).latest().unwrap().is_some());
    for d in [direct, raised] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// A raised threshold that the stopping evaluation exceeds too is not
/// reached by that evaluation again but by a later one, so the two levels
/// record different policies.
#[test]
fn a_raised_threshold_is_reached_by_a_later_policy() {
    // Returns are at least 0: the first evaluation exceeds both.
    let (low, higher_but_passed) = (-1.0, -0.5);
    let dir = run_dir("later-policy");
    let first = train_online(
        &plan(spec(&dir, LOOP, StartMode::Fresh, Some(low))),
        &mut quiet,
    )
    .unwrap();
    let reached_low = first.reached.unwrap();
    assert!(reached_low.mean_return > higher_but_passed);
    assert_eq!(
        (first.status, reached_low.step),
        (OnlineStatus::Reached, 20)
    );
    let mut raised = OnlineSpec::of_run_dir(&dir).unwrap();
    raised.threshold = Some(higher_but_passed);
    let plan = OnlinePlan::new(raised, Device::flex()).unwrap();
    assert!(
        plan.launch.notes.iter().any(|n| n.contains("later policy")),
        "{:?}",
        plan.launch.notes
    );
    let second = train_online(&plan, &mut quiet).unwrap();
    assert_eq!(second.status, OnlineStatus::Reached);
    assert_eq!(second.reached.unwrap().step, 40, "the next evaluation");
    assert!(dir.join(REACHED_DIR).is_dir());
    assert!(raised_reached_dir(&dir, low).is_dir());
    std::fs::remove_dir_all(dir).unwrap();
}

/// The buffer log holds every transition pushed, the expert ones first
/// and flagged; resuming it at a record count rebuilds the same buffer and
/// cuts the records after it.
#[test]
fn the_buffer_log_rebuilds_the_buffer_and_cuts_the_rest() {
    let dir = run_dir("log");
    let s = train_online(
        &plan(spec(
            &dir,
            &["online.max_env_steps=6", "online.eval_every=100"],
            StartMode::Fresh,
            None,
        )),
        &mut quiet,
    )
    .unwrap();
    let path = dir.join(BUFFER_FILE);
    let total = s.buffer_transitions as u64;
    let experts = s.expert_transitions as u64;
    assert_eq!(total, experts + 6);
    let rec = ReplayLog::record_len(32);
    assert_eq!(
        std::fs::metadata(&path).unwrap().len(),
        equirl_data::replay_log::HEADER_LEN + total * rec
    );
    let mut full = ReplayBuffer::new(32);
    ReplayLog::resume(&path, total, &mut full).unwrap();
    assert_eq!(
        (full.len(), full.expert_count()),
        (total as usize, experts as usize)
    );
    assert!((0..full.len()).all(|i| full.get(i).1 == (i < experts as usize)));
    let mut part = ReplayBuffer::new(32);
    let log = ReplayLog::resume(&path, experts + 2, &mut part).unwrap();
    assert_eq!(log.records(), experts + 2);
    assert_eq!(
        std::fs::metadata(&path).unwrap().len(),
        equirl_data::replay_log::HEADER_LEN + (experts + 2) * rec
    );
    for i in 0..part.len() {
        assert_eq!(part.get(i), full.get(i), "transition {i}");
    }
    let e = ReplayLog::resume(&path, experts + 3, &mut ReplayBuffer::new(32))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("fewer than"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
