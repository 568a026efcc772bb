//! The binary under the conditions a shared machine and a batch system
//! create: two writers on one run directory, SIGTERM, and a sweep killed
//! with -9 while its worker trains. Each case checks the exit status, the
//! message, and that nothing written is lost.

#![cfg(unix)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

const EXE: &str = env!("CARGO_BIN_EXE_equirl");

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("equirl-rel-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// One expert episode of block in bowl at 32 px, collected once.
fn dataset() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = scratch("data").join("bowl-1");
        let out = run(&[
            "collect",
            "expert",
            "--task",
            "block_in_bowl",
            "--episodes",
            "1",
            "--obs-size",
            "32",
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir
    })
}

fn run<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    Command::new(EXE).args(args).output().unwrap()
}

/// `train` of a tiny-preset BC run (CNN actor) of `updates` into `dir`.
fn train_args(dir: &Path, updates: &str) -> Vec<String> {
    let ds = dataset().to_str().unwrap();
    let d = dir.to_str().unwrap();
    [
        "train",
        "--preset",
        "tiny",
        "--algo",
        "bc",
        "--dataset",
        ds,
        "--updates",
        updates,
        "--threads",
        "1",
        "--quiet",
        "--set",
        "nets.actor=cnn",
        "--out",
        d,
    ]
    .map(String::from)
    .to_vec()
}

/// A tiny-preset BC run into `dir` that would take hours.
fn long_train(dir: &Path) -> Child {
    Command::new(EXE)
        .args(train_args(dir, "1000000"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits until `path` exists and `done` accepts its text.
fn wait_for(path: &Path, done: impl Fn(&str) -> bool, what: &str) {
    let start = Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(path)
            && done(&text)
        {
            return;
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn signal(pid: u32, sig: &str) {
    let status = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// The steps of the metrics rows.
fn metric_steps(dir: &Path) -> Vec<u64> {
    std::fs::read_to_string(dir.join("metrics.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect()
}

/// A second writer is refused and changes nothing — a fresh start as a used
/// directory, `--force` and `--resume` naming the first one's PID; SIGTERM
/// stops the first after a checkpoint with status 130 and "interrupted"; the
/// resume then completes with every metrics row present once.
#[test]
fn a_second_writer_is_refused_and_sigterm_checkpoints() {
    let root = scratch("writers");
    let dir = root.join("run");
    let mut first = long_train(&dir);
    wait_for(
        &dir.join("summary.json"),
        |t| t.contains("\"running\""),
        "the first run",
    );
    let pid = first.id().to_string();
    let d = dir.to_str().unwrap();
    for extra in [&[][..], &["--force"], &["--resume"]] {
        let args: Vec<String> = if extra == ["--resume"] {
            ["train", "--out", d, "--resume", "--quiet"]
                .map(String::from)
                .to_vec()
        } else {
            let mut a = train_args(&dir, "50");
            a.extend(extra.iter().map(|s| s.to_string()));
            a
        };
        let out = run(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{extra:?}: {err}");
        // A fresh start is refused while planning (the directory is not
        // empty); the others get as far as the lock.
        let expected = if extra.is_empty() {
            "not empty".to_string()
        } else {
            format!("process {pid}")
        };
        assert!(err.contains(&expected), "{extra:?}: {err}");
    }
    assert_eq!(summary(&dir)["status"], "running");

    signal(first.id(), "-TERM");
    let status = first.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let s = summary(&dir);
    assert_eq!(s["status"], "interrupted");
    let stopped = s["step"].as_u64().unwrap();
    let out = run(&[
        "train",
        "--out",
        d,
        "--resume",
        "--quiet",
        "--updates",
        &(stopped + 30).to_string(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(summary(&dir)["status"], "complete");
    // One row per log window and one at the last update, none lost or doubled.
    let steps = metric_steps(&dir);
    let (every, last) = (steps[0], stopped + 30);
    let mut expected: Vec<u64> = (1..).map(|i| i * every).take_while(|&s| s < last).collect();
    expected.push(last);
    assert_eq!(steps, expected);
    std::fs::remove_dir_all(&root).unwrap();
}

/// kill -9 of a sweep leaves no orphan: its worker sees the broken progress
/// pipe, checkpoints and exits, and the run is `interrupted`, resumable.
#[test]
fn a_killed_sweep_leaves_no_worker_running() {
    let root = scratch("sweep");
    let spec = root.join("spec.toml");
    let runs = root.join("root");
    std::fs::write(
        &spec,
        format!(
            "preset = \"tiny\"\nroot = {:?}\ntasks = [\"block_in_bowl\"]\nseeds = [0]\n\
             updates = 1000000\n[[datasets]]\nkind = \"path\"\nname = \"bowl-1\"\npath = {:?}\n\
             [[variants]]\nname = \"bc\"\nalgo = \"bc\"\nactor = \"cnn\"\ncritic = \"cnn\"\n",
            runs.to_str().unwrap(),
            dataset().to_str().unwrap()
        ),
    )
    .unwrap();
    let mut sweep = Command::new(EXE)
        .args(["sweep", spec.to_str().unwrap(), "--threads", "1", "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let run_dir = runs.join("block_in_bowl/bowl-1/bc/seed-0");
    wait_for(
        &run_dir.join("summary.json"),
        |t| t.contains("\"running\"") && !t.contains("\"evaluations\": 0,"),
        "the sweep's worker",
    );
    sweep.kill().unwrap();
    sweep.wait().unwrap();
    wait_for(
        &run_dir.join("summary.json"),
        |t| t.contains("\"interrupted\""),
        "the orphaned worker to stop",
    );
    // The worker exits right after its summary; once its lock is free a
    // resume may write the run again.
    let start = Instant::now();
    while equirl_agents::lock::DirLock::acquire(&run_dir).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the worker kept its lock"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = run(&[
        "train",
        "--out",
        run_dir.to_str().unwrap(),
        "--resume",
        "--quiet",
        "--updates",
        &(summary(&run_dir)["step"].as_u64().unwrap() + 10).to_string(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_dir_all(&root).unwrap();
}
