use std::sync::OnceLock;

use equirl_data::minari::write_dataset;

use super::*;
use crate::checkpoint::load_checkpoint;
use crate::config::{AlgoKind, load_config};
use std::sync::atomic::Ordering;

use crate::metrics::EVAL_RETURN;
use crate::run::{SUMMARY_FILE, read_run_config};
use crate::testutil::{
    bowl_expert_dataset, cnn_overrides, csv_without_time, fixed_batch, jsonl_without_time, read,
    weight_tensors,
};

/// Three expert episodes of block in bowl at 32 px, collected with the
/// data crate once per test binary.
fn tiny_dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("equirl-train-data-{}", std::process::id()));
        let dataset = bowl_expert_dataset(3, 0, "training-loop tests");
        write_dataset(&dir, &dataset, true).unwrap();
        dir
    })
}

fn run_dir(tag: &str) -> PathBuf {
    crate::testutil::absent_temp_dir(&format!("train-{tag}"))
}

/// The tiny preset with CNN networks (the equivariant ones are not needed
/// to test the loop) and `extra` overrides.
fn spec(dir: &Path, algo: AlgoKind, extra: &[&str], start: StartMode) -> RunSpec {
    RunSpec {
        source: "tiny".into(),
        overrides: cnn_overrides(algo, extra),
        dataset: tiny_dataset().to_path_buf(),
        run_dir: dir.to_path_buf(),
        start,
        threads: 1,
        skip_checksums: false,
    }
}

fn plan(spec: RunSpec) -> TrainPlan {
    TrainPlan::new(spec, Device::flex()).unwrap()
}

fn quiet(_: &TrainProgress) {}

fn without_times(mut summary: RunSummary) -> RunSummary {
    (summary.wall_s, summary.train_s, summary.updates_per_s) = (0.0, 0.0, 0.0);
    summary
}

/// state.json of a checkpoint folder without the loop's timers and the
/// parameter ids (random per fresh network; a resume restores its own).
fn state_without_times(dir: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_str(&read(&dir.join("state.json"))).unwrap();
    v.as_object_mut()
        .unwrap()
        .remove("param_ids")
        .expect("parameter ids");
    let extra = v["extra"].as_object_mut().unwrap();
    for key in ["wall_s", "train_s", "window_train_s"] {
        extra.remove(key).expect("a timer");
    }
    v
}

/// Two checkpoint folders hold the same agent: the same weights tensor by
/// tensor, the same state but for timers, and — since Adam's state files
/// are keyed by random parameter ids — the same optimizer state, shown by
/// two further updates on the same batches giving bitwise equal losses
/// and weights.
fn assert_same_checkpoint(a: &Path, b: &Path, what: &str) {
    let same_weights = |x: &Path, y: &Path, what: &str| {
        let (wx, wy) = (weight_tensors(x), weight_tensors(y));
        assert!(wx.len() >= 2, "{what}: {:?}", wx.keys());
        assert_eq!(
            wx.keys().collect::<Vec<_>>(),
            wy.keys().collect::<Vec<_>>(),
            "{what}"
        );
        for (name, tensor) in &wx {
            assert!(tensor == &wy[name], "{what}: {name} differs");
        }
    };
    same_weights(a, b, what);
    assert_eq!(state_without_times(a), state_without_times(b), "{what}");
    // `train.readback` says when scalars are read, never what they are.
    let config = |dir: &Path| {
        let mut c: serde_json::Value =
            serde_json::from_str(&read(&dir.join("config.json"))).unwrap();
        c["train"].as_object_mut().unwrap().remove("readback");
        c
    };
    assert_eq!(config(a), config(b), "{what}");

    let device = Device::flex();
    let continued: Vec<(Vec<_>, PathBuf)> = [a, b]
        .iter()
        .enumerate()
        .map(|(i, dir)| {
            let loaded = load_checkpoint(dir, &device).unwrap();
            let (bs, h) = (loaded.config.train.batch_size, loaded.config.env.obs_size);
            let mut agent = loaded.agent;
            let losses: Vec<_> = (0..2)
                .map(|k| {
                    agent
                        .update(&fixed_batch(40 + k, bs, h, &device).0)
                        .unwrap()
                })
                .collect();
            let out = dir.with_extension(format!("continued-{i}"));
            let saved = Checkpoints::new(&out, 1)
                .save(&agent, &loaded.config, &serde_json::Value::Null)
                .unwrap();
            (losses, saved)
        })
        .collect();
    assert_eq!(
        continued[0].0, continued[1].0,
        "{what}: losses after two more updates"
    );
    same_weights(
        &continued[0].1,
        &continued[1].1,
        &format!("{what}, two updates on"),
    );
    for (_, saved) in continued {
        std::fs::remove_dir_all(saved.parent().unwrap().parent().unwrap()).unwrap();
    }
}

/// Everything two run directories hold, but for wall-clock figures.
fn assert_same_run(a: &Path, b: &Path, what: &str) {
    assert_eq!(
        csv_without_time(a),
        csv_without_time(b),
        "{what}: metrics.csv"
    );
    assert_eq!(
        jsonl_without_time(a),
        jsonl_without_time(b),
        "{what}: metrics.jsonl"
    );
    assert_eq!(
        without_times(RunSummary::read(a).unwrap()),
        without_times(RunSummary::read(b).unwrap()),
        "{what}: summary.json"
    );
    let latest = |d: &Path| Checkpoints::new(d, 1).latest().unwrap().unwrap();
    let (la, lb) = (latest(a), latest(b));
    assert_eq!(la.file_name(), lb.file_name(), "{what}");
    assert_same_checkpoint(&la, &lb, what);
    let best = |d: &Path| {
        Checkpoints::new(&d.join(BEST_DIR), 1)
            .latest()
            .unwrap()
            .unwrap()
    };
    let (ba, bb) = (best(a), best(b));
    assert_eq!(ba.file_name(), bb.file_name(), "{what}: best");
    assert_same_checkpoint(&ba, &bb, &format!("{what} (best)"));
}

/// A whole tiny run per algorithm: the documented files, rows at the
/// logging, evaluation and checkpoint steps, a summary that agrees with
/// the metrics, and progress reports.
#[test]
fn tiny_runs_write_the_documented_run_directory() {
    for algo in [AlgoKind::Iql, AlgoKind::Cql, AlgoKind::Bc] {
        let dir = run_dir(&format!("e2e-{}", algo.name()));
        let plan = plan(spec(&dir, algo, &[], StartMode::Fresh));
        let mut reports = Vec::new();
        let summary = train(&plan, &mut |p: &TrainProgress| reports.push(p.clone())).unwrap();
        let cfg = &plan.config;
        assert_eq!(
            (cfg.train.updates, cfg.train.log_every, cfg.eval.every),
            (20, 5, 10)
        );

        let mut text = serde_json::to_string_pretty(&summary).unwrap();
        text.push('\n');
        assert_eq!(read(&dir.join(SUMMARY_FILE)), text);
        assert_eq!(summary.status, RunStatus::Complete);
        assert_eq!(
            (summary.step, summary.updates, summary.evaluations),
            (20, 20, 2)
        );
        assert_eq!(summary.algo, algo.name());
        assert_eq!(summary.task, "block_in_bowl");
        let last = summary.final_eval.expect("a final evaluation");
        let best = summary.best_eval.expect("a best evaluation");
        assert_eq!(last.step, 20);
        assert!(best.mean_return >= last.mean_return);
        assert!(summary.updates_per_s > 0.0 && summary.wall_s >= summary.train_s);

        let csv = csv_without_time(&dir);
        let mut header = vec!["step".to_string()];
        header.extend(
            columns(&Agent::new(cfg, &Device::flex()).unwrap(), &[], &[])
                .iter()
                .map(|c| c.to_string()),
        );
        assert_eq!(
            read(&dir.join("metrics.csv")).lines().next().unwrap(),
            header.join(",")
        );
        let col = |name: &str| csv[0].iter().position(|c| c == name).unwrap();
        let steps: Vec<&str> = csv[1..].iter().map(|r| r[0].as_str()).collect();
        assert_eq!(steps, ["5", "10", "15", "20"]);
        for row in &csv[1..] {
            let evaluated = row[0] == "10" || row[0] == "20";
            assert_eq!(!row[col(EVAL_RETURN)].is_empty(), evaluated, "{row:?}");
            let loss: f64 = row[col("losses/actor")].parse().unwrap();
            assert!(loss.is_finite(), "{row:?}");
        }
        let eval_rows: Vec<f64> = csv[1..]
            .iter()
            .filter(|r| !r[col(EVAL_RETURN)].is_empty())
            .map(|r| r[col(EVAL_RETURN)].parse().unwrap())
            .collect();
        assert_eq!(eval_rows.last().copied(), Some(last.mean_return));
        assert_eq!(
            eval_rows.iter().copied().fold(f64::MIN, f64::max),
            best.mean_return
        );
        assert_eq!(jsonl_without_time(&dir).len(), 4);

        // Checkpoints: the newest two regular ones, the best one, the config.
        let names: Vec<String> = {
            let mut v: Vec<String> = std::fs::read_dir(dir.join("checkpoints"))
                .unwrap()
                .map(|e| e.unwrap().file_name().into_string().unwrap())
                .collect();
            v.sort();
            v
        };
        assert_eq!(names, ["latest", "step-000000010", "step-000000020"]);
        let best_dir = Checkpoints::new(&dir.join(BEST_DIR), 1)
            .latest()
            .unwrap()
            .unwrap();
        assert_eq!(checkpoint_step(&best_dir), Some(best.step));
        let loaded =
            load_checkpoint(&dir.join("checkpoints/step-000000020"), &Device::flex()).unwrap();
        assert_eq!(loaded.agent.step(), 20);
        assert_eq!(&loaded.config, cfg);
        assert_eq!(&read_run_config(&dir).unwrap(), cfg);
        let origin = RunOrigin::read(&dir).unwrap();
        assert_eq!(origin.overrides, plan.spec.overrides);
        assert_eq!(origin.fingerprint.transitions, plan.dataset.total_steps());

        // Progress: every update once, evaluations counted episode by episode.
        let steps: Vec<u64> = reports
            .iter()
            .filter(|r| r.phase == Phase::Updating)
            .map(|r| r.step)
            .collect();
        assert_eq!(steps, (0..=20).collect::<Vec<_>>());
        let evals = reports
            .iter()
            .filter(|r| r.phase == Phase::Evaluating { done: 2, total: 2 })
            .count();
        assert_eq!(evals, 2);
        assert_eq!(reports.last().unwrap().last_eval, Some(last));

        // A second fresh start is refused; --force replaces the run.
        let e = TrainPlan::new(spec(&dir, algo, &[], StartMode::Fresh), Device::flex())
            .unwrap_err()
            .to_string();
        assert!(e.contains("not empty") && e.contains("--resume"), "{e}");
        let again = plan_replacing(&dir, algo);
        assert_eq!(
            without_times(train(&again, &mut quiet).unwrap()),
            without_times(summary)
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

fn plan_replacing(dir: &Path, algo: AlgoKind) -> TrainPlan {
    plan(spec(dir, algo, &[], StartMode::Replace))
}

/// Interrupted at an update that is neither a log, evaluation nor
/// checkpoint step, then resumed: the run ends bitwise identical to the
/// uninterrupted one (weights, Adam state, RNG, metrics, summary, best).
#[test]
fn a_resumed_run_ends_identical_to_an_uninterrupted_one() {
    // The third case is the tiny preset's own networks: equivariant.
    let equivariant = [
        "nets.actor=equivariant",
        "nets.critic=equivariant",
        "nets.value=equivariant",
    ];
    let cases: [(AlgoKind, &[&str]); 3] = [
        (AlgoKind::Cql, &["augment.rotation=cn"]),
        (
            AlgoKind::Iql,
            &["augment.expand_cn=true", "train.batch_size=2"],
        ),
        (AlgoKind::Iql, &equivariant),
    ];
    for (case, (algo, extra)) in cases.into_iter().enumerate() {
        let what = format!("{} {extra:?}", algo.name());
        let straight = run_dir(&format!("straight-{case}"));
        train(
            &plan(spec(&straight, algo, extra, StartMode::Fresh)),
            &mut quiet,
        )
        .unwrap();

        let split = run_dir(&format!("split-{case}"));
        let stop = Arc::new(AtomicBool::new(false));
        let first = plan(spec(&split, algo, extra, StartMode::Fresh)).with_stop(stop.clone());
        let flag = stop.clone();
        let summary = train(&first, &mut |p: &TrainProgress| {
            if p.step == 7 {
                flag.store(true, Ordering::SeqCst);
            }
        })
        .unwrap();
        assert_eq!(summary.status, RunStatus::Interrupted);
        assert_eq!(summary.step, 7);
        let latest = Checkpoints::new(&split, 1).latest().unwrap().unwrap();
        assert_eq!(checkpoint_step(&latest), Some(7));
        // Records of a crashed segment past the checkpoint are redone.
        let mut csv = read(&split.join("metrics.csv"));
        csv.push_str("9,1,2,3\n");
        std::fs::write(split.join("metrics.csv"), csv).unwrap();

        let resumed = RunSpec::of_run_dir(&split).unwrap();
        assert_eq!(resumed.overrides, first.spec.overrides);
        let summary = train(&plan(resumed), &mut quiet).unwrap();
        assert_eq!(summary.status, RunStatus::Complete);
        assert_same_run(&straight, &split, &what);

        // Resuming a finished run changes nothing; extending it continues.
        let again = train(&plan(RunSpec::of_run_dir(&split).unwrap()), &mut quiet).unwrap();
        assert_eq!(without_times(again), without_times(summary));
        let mut longer = RunSpec::of_run_dir(&split).unwrap();
        longer.overrides.push("train.updates=25".into());
        let extended = train(&plan(longer), &mut quiet).unwrap();
        assert_eq!((extended.step, extended.evaluations), (25, 3));
        std::fs::remove_dir_all(&straight).unwrap();
        std::fs::remove_dir_all(&split).unwrap();
    }
}

/// Same seed and threads: the same numbers, also with two threads; another
/// seed: other numbers.
#[test]
fn same_seed_and_threads_give_the_same_run() {
    let runs: Vec<PathBuf> = ["a", "b", "c"]
        .iter()
        .map(|tag| run_dir(&format!("det-{tag}")))
        .collect();
    for (dir, seed) in runs.iter().zip([0, 0, 1]) {
        let mut s = spec(
            dir,
            AlgoKind::Bc,
            &[&format!("seed={seed}")],
            StartMode::Fresh,
        );
        s.threads = 2;
        train(&plan(s), &mut quiet).unwrap();
    }
    assert_same_run(&runs[0], &runs[1], "seed 0 twice");
    assert_ne!(csv_without_time(&runs[0]), csv_without_time(&runs[2]));
    for dir in &runs {
        std::fs::remove_dir_all(dir).unwrap();
    }
}

#[test]
fn config_and_dataset_must_agree() {
    let dir = run_dir("mismatch");
    let err = |extra: &[&str]| {
        TrainPlan::new(
            spec(&dir, AlgoKind::Bc, extra, StartMode::Fresh),
            Device::flex(),
        )
        .unwrap_err()
        .to_string()
    };
    let e = err(&["env.task=drawer_opening"]);
    assert!(
        e.contains("env.task") && e.contains("drawer_opening") && e.contains("block_in_bowl"),
        "{e}"
    );
    let e = err(&["env.obs_size=64"]);
    assert!(
        e.contains("env.obs_size") && e.contains("64") && e.contains("32"),
        "{e}"
    );
    let e = err(&["env.drot=0.7853981633974483"]);
    assert!(e.contains("env.drot") && e.contains("0.3926991"), "{e}");

    // A preset's values give way to the dataset's, with a note.
    let mut s = spec(&dir, AlgoKind::Bc, &[], StartMode::Fresh);
    s.source = "paper".into();
    let p = plan(s);
    assert_eq!(p.config.env.obs_size, 32);
    assert!(
        p.launch
            .notes
            .iter()
            .any(|n| n.contains("env.obs_size = 32")),
        "{:?}",
        p.launch.notes
    );

    // Start modes.
    let e = TrainPlan::new(
        spec(&dir, AlgoKind::Bc, &[], StartMode::Resume),
        Device::flex(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("nothing to resume"), "{e}");
    let mut short = spec(
        &dir,
        AlgoKind::Bc,
        &["train.updates=2", "eval.every=2"],
        StartMode::Fresh,
    );
    train(&plan(short.clone()), &mut quiet).unwrap();
    short.start = StartMode::Resume;
    short.overrides.push("train.lr=3e-4".into());
    let e = TrainPlan::new(short, Device::flex())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cannot resume") && e.contains("train.lr: saved 0.0001, now 0.0003"),
        "{e}"
    );
    let e = TrainPlan::new(
        RunSpec {
            dataset: dir.join("missing"),
            ..spec(&dir, AlgoKind::Bc, &[], StartMode::Replace)
        },
        Device::flex(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("missing"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// One writer per run directory: while another holder has the lock, a
/// fresh start, a `--force` replacement and a resume all fail naming the
/// holder and write nothing; a plan made before another run filled the
/// directory is refused when it starts; a released lock (the holder's
/// exit) lets the resume through, and the lock file is never counted as
/// the run's or removed by a replacement.
#[test]
fn a_locked_run_directory_has_one_writer() {
    let dir = run_dir("locked");
    let short = ["train.updates=2", "eval.every=2"];
    let held = crate::lock::DirLock::acquire(&dir).unwrap();
    // The lock file alone does not make the directory "in use".
    let fresh = plan(spec(&dir, AlgoKind::Bc, &short, StartMode::Fresh));
    let pid = std::process::id().to_string();
    let e = train(&fresh, &mut quiet).unwrap_err();
    assert!(matches!(e, RunError::Locked { .. }), "{e}");
    assert!(e.to_string().contains(&pid), "{e}");
    let replace = plan(spec(&dir, AlgoKind::Bc, &short, StartMode::Replace));
    assert!(matches!(
        train(&replace, &mut quiet),
        Err(RunError::Locked { .. })
    ));
    let names = |d: &Path| {
        let mut n: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        n.sort();
        n
    };
    assert_eq!(names(&dir), [crate::lock::LOCK_FILE]);
    drop(held);

    // `fresh` was planned while the directory was empty; another run
    // fills it first, so starting `fresh` now must not write over it.
    train(
        &plan(spec(&dir, AlgoKind::Bc, &short, StartMode::Fresh)),
        &mut quiet,
    )
    .unwrap();
    let e = train(&fresh, &mut quiet).unwrap_err();
    assert!(matches!(e, RunError::RunDirInUse { .. }), "{e}");

    let resume = plan(spec(&dir, AlgoKind::Bc, &short, StartMode::Resume));
    let held = crate::lock::DirLock::acquire(&dir).unwrap();
    assert!(matches!(
        train(&resume, &mut quiet),
        Err(RunError::Locked { .. })
    ));
    drop(held);
    train(&resume, &mut quiet).unwrap();
    train(
        &plan(spec(&dir, AlgoKind::Bc, &short, StartMode::Replace)),
        &mut quiet,
    )
    .unwrap();
    assert!(dir.join(crate::lock::LOCK_FILE).is_file());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A learning rate that blows the networks up: the first non-finite loss
/// stops the run, the update is not applied, the last checkpoint is
/// whole and loads, metrics and summary are intact, and a resume meets
/// the same divergence at the same update.
#[test]
fn a_non_finite_loss_stops_the_run_and_keeps_the_last_checkpoint() {
    let dir = run_dir("nan");
    let extra = [
        "train.lr=1e30",
        "train.checkpoint_every=1",
        "train.log_every=1",
    ];
    let p = plan(spec(&dir, AlgoKind::Iql, &extra, StartMode::Fresh));
    let e = train(&p, &mut quiet).unwrap_err();
    let RunError::Diverged {
        cause,
        previous,
        checkpoint,
        ..
    } = &e
    else {
        panic!("expected a divergence, got {e}");
    };
    let AgentError::NonFiniteLoss { step, loss, .. } = cause.as_ref() else {
        panic!("{cause}");
    };
    assert_eq!(*step, previous + 1);
    assert!(*previous >= 1, "diverged at the first update");
    let message = e.to_string();
    let last_good = dir.join(format!("checkpoints/step-{previous:09}"));
    assert!(
        message.contains(loss)
            && message.contains(&format!("update {step}"))
            && message.contains(&last_good.display().to_string()),
        "{message}"
    );
    assert_eq!(checkpoint, &last_good.display().to_string());
    let loaded = load_checkpoint(&last_good, &Device::flex()).unwrap();
    assert_eq!(loaded.agent.step(), *previous);
    let summary = RunSummary::read(&dir).unwrap();
    assert_eq!(summary.status, RunStatus::Diverged);
    assert!(summary.error.as_deref().unwrap().contains(loss));
    let csv = csv_without_time(&dir);
    assert_eq!(csv.len() as u64, 1 + previous);
    assert!(!dir.join(format!("{SUMMARY_FILE}.tmp")).exists());

    let again = plan(RunSpec::of_run_dir(&dir).unwrap());
    let e2 = train(&again, &mut quiet).unwrap_err();
    assert_eq!(e2.to_string(), message);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Deferred readback (a GPU loop's: scalars read at the log, evaluation and
/// checkpoint boundaries) changes when the host reads, not what it reads: on
/// the CPU a deferred run equals a checked one in every number, for the
/// algorithms with a learned temperature (CQL: α as a device tensor) and
/// without (IQL, BC).
#[test]
fn deferred_readback_gives_the_same_run_as_checked() {
    for algo in [AlgoKind::Cql, AlgoKind::Iql, AlgoKind::Bc] {
        let dirs: Vec<PathBuf> = ["checked", "deferred"]
            .iter()
            .map(|mode| run_dir(&format!("readback-{}-{mode}", algo.name())))
            .collect();
        for (dir, mode) in dirs.iter().zip(["checked", "deferred"]) {
            let extra = [format!("train.readback={mode}"), "train.log_every=3".into()];
            let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
            let p = plan(spec(dir, algo, &extra, StartMode::Fresh));
            train(&p, &mut quiet).unwrap();
        }
        assert_same_run(&dirs[0], &dirs[1], &format!("{algo:?} checked vs deferred"));
        for dir in &dirs {
            std::fs::remove_dir_all(dir).unwrap();
        }
    }
}

/// Under deferred readback a non-finite loss is found at the next boundary:
/// the run stops as diverged naming that update, and the last checkpoint,
/// written before it, is the last good state.
#[test]
fn a_non_finite_loss_under_deferred_readback_keeps_the_checkpoint_before_it() {
    let dir = run_dir("nan-deferred");
    let extra = [
        "train.lr=1e30",
        "train.checkpoint_every=4",
        "train.log_every=4",
        "eval.every=1000",
        "train.readback=deferred",
    ];
    let p = plan(spec(&dir, AlgoKind::Iql, &extra, StartMode::Fresh));
    let e = train(&p, &mut quiet).unwrap_err();
    let RunError::Diverged {
        cause, checkpoint, ..
    } = &e
    else {
        panic!("expected a divergence, got {e}");
    };
    let AgentError::NonFiniteLoss { step, .. } = cause.as_ref() else {
        panic!("{cause}");
    };
    let saved = (step - 1) / 4 * 4;
    let last_good = dir.join(format!("checkpoints/step-{saved:09}"));
    assert_eq!(checkpoint, &last_good.display().to_string(), "{e}");
    let loaded = load_checkpoint(&last_good, &Device::flex()).unwrap();
    assert_eq!(loaded.agent.step(), saved);
    assert_eq!(RunSummary::read(&dir).unwrap().status, RunStatus::Diverged);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A side-view dataset (5 channels) trains D4 networks with the view taken
/// from the dataset, evaluates on the side view, and refuses the rotation
/// augmentation with the key to change.
#[test]
fn a_side_view_dataset_trains_d4_nets_without_augmentation() {
    let data = crate::testutil::empty_temp_dir("train-side-data");
    let dataset = crate::testutil::bowl_expert_dataset_of(
        equirl_sim::ObsView::Side,
        2,
        0,
        "side-view training test",
    );
    write_dataset(&data, &dataset, true).unwrap();
    let run = |tag: &str, augment: bool| {
        let dir = run_dir(tag);
        let spec = RunSpec {
            source: "tiny".into(),
            overrides: [
                "algo=iql",
                "nets.group=dihedral",
                "nets.group_order=4",
                if augment {
                    "augment.enabled=true"
                } else {
                    "augment.enabled=false"
                },
                "train.updates=10",
            ]
            .map(String::from)
            .to_vec(),
            dataset: data.clone(),
            run_dir: dir.clone(),
            start: StartMode::Fresh,
            threads: 1,
            skip_checksums: false,
        };
        (dir, TrainPlan::new(spec, Device::flex()))
    };
    let (dir, p) = run("side", false);
    let p = p.unwrap();
    assert_eq!(p.config.env.view, equirl_sim::ObsView::Side);
    let summary = train(&p, &mut quiet).unwrap();
    assert_eq!((summary.status, summary.step), (RunStatus::Complete, 10));
    assert!(summary.best_eval.is_some());
    assert_eq!(
        read_run_config(&dir).unwrap().env.view,
        equirl_sim::ObsView::Side
    );
    std::fs::remove_dir_all(&dir).unwrap();
    let (dir, p) = run("side-augmented", true);
    let e = format!("{:#}", p.map(|_| ()).unwrap_err());
    assert!(e.contains("augment.enabled") && e.contains("side"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::remove_dir_all(&data).unwrap();
}

/// The batch of an update depends on (seed, update) only, and augments as configured.
#[test]
fn training_batches_are_functions_of_seed_and_update() {
    let dataset = read_dataset(tiny_dataset(), &Expect::default()).unwrap();
    let buffer = ReplayBuffer::from_dataset(&dataset, true);
    let cfg = |extra: &[&str]| {
        let mut o = vec!["train.batch_size=6".to_string()];
        o.extend(extra.iter().map(|s| s.to_string()));
        load_config("tiny", &o).unwrap()
    };
    let base = cfg(&[]);
    let a = training_batch(&buffer, &base, 3).unwrap();
    assert_eq!(a, training_batch(&buffer, &base, 3).unwrap());
    assert_ne!(a, training_batch(&buffer, &base, 4).unwrap());
    assert_ne!(a, training_batch(&buffer, &cfg(&["seed=1"]), 3).unwrap());
    assert_eq!(a.len(), 6);

    // Unaugmented rows are dataset transitions; augmentation keeps rewards
    // and flags and rotates (dx, dy) with a norm-preserving map (no clipping
    // for expert actions well inside the box).
    let plain = training_batch(&buffer, &cfg(&["augment.enabled=false"]), 3).unwrap();
    let all = buffer
        .gather(&(0..buffer.len()).collect::<Vec<_>>())
        .unwrap();
    for b in 0..plain.len() {
        let found = (0..all.len()).any(|i| {
            all.obs_row(i) == plain.obs_row(b) && all.action_row(i) == plain.action_row(b)
        });
        assert!(found, "row {b} is not a dataset transition");
    }
    assert_eq!(plain.rewards, a.rewards);
    assert_eq!(plain.terminated, a.terminated);
    let mut moved = 0;
    for b in 0..a.len() {
        let (p, q) = (plain.action_row(b), a.action_row(b));
        let norm = |v: &[f32]| (v[1] * v[1] + v[2] * v[2]).sqrt();
        if norm(p) < 0.7 {
            assert!((norm(p) - norm(q)).abs() < 1e-5, "{p:?} → {q:?}");
        }
        assert_eq!((p[0], p[3], p[4]), (q[0], q[3], q[4]));
        moved += usize::from(p[1] != q[1] || p[2] != q[2]);
    }
    assert!(moved > 0, "no action was rotated");

    // C4 elements only: every rotated (dx, dy) makes a multiple of 90°
    // with the original (and right angles never need clipping).
    let cn = training_batch(
        &buffer,
        &cfg(&["augment.rotation=cn", "nets.group_order=4"]),
        5,
    )
    .unwrap();
    let plain5 = training_batch(&buffer, &cfg(&["augment.enabled=false"]), 5).unwrap();
    for b in 0..cn.len() {
        let (p, q) = (plain5.action_row(b), cn.action_row(b));
        if (p[1] * p[1] + p[2] * p[2]).sqrt() > 0.05 {
            let turn = (q[2].atan2(q[1]) - p[2].atan2(p[1])).rem_euclid(std::f32::consts::TAU);
            let k = turn / std::f32::consts::FRAC_PI_2;
            assert!(
                (k - k.round()).abs() < 1e-3,
                "turn {turn} is not a multiple of 90°"
            );
        }
    }

    // Expansion: N·B rows, the first B the batch itself.
    let expanded = training_batch(
        &buffer,
        &cfg(&["augment.enabled=false", "augment.expand_cn=true"]),
        3,
    )
    .unwrap();
    assert_eq!(expanded.len(), 8 * 6);
    assert_eq!(&expanded.obs[..plain.obs.len()], &plain.obs[..]);
}

/// The loop state (evaluations, metric windows) survives a JSON round trip bit for bit.
#[test]
fn loop_state_round_trips_exactly() {
    let mut state = LoopState::new(4);
    state.window_sums = [
        0.1 + 0.2,
        1.0 / 3.0,
        -7.123456789012345e-300,
        std::f64::consts::FRAC_PI_8,
    ]
    .map(Exact)
    .to_vec();
    state.window_count = 2;
    state.evals.push(EvalRecord {
        step: 10,
        mean_return: 0.894_387_281_991_123_4,
        success_rate: 2.0 / 3.0,
        mean_length: 12.1,
    });
    let json = serde_json::to_string(&state).unwrap();
    let value: serde_json::Value = serde_json::from_str(&json).unwrap();
    let back = LoopState::from_extra(&value, 4, Path::new("x")).unwrap();
    let bits = |s: &LoopState| {
        s.window_sums
            .iter()
            .map(|v| v.0.to_bits())
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&back), bits(&state));
    let eval_bits = |s: &LoopState| {
        let e = s.evals.last().unwrap();
        [e.mean_return, e.success_rate, e.mean_length].map(f64::to_bits)
    };
    assert_eq!(eval_bits(&back), eval_bits(&state));
    assert_eq!(back, state);
    let e = LoopState::from_extra(&value, 3, Path::new("x"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("4 metric sums") && e.contains("3 metrics"),
        "{e}"
    );
}
