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
        let out = run(&collect_args(&dir, &["--episodes", "1"]));
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir
    })
}

/// `collect expert` of block in bowl at 32 px into `out`, with `extra`.
fn collect_args(out: &Path, extra: &[&str]) -> Vec<String> {
    let mut args: Vec<String> = [
        "collect",
        "expert",
        "--task",
        "block_in_bowl",
        "--obs-size",
        "32",
    ]
    .map(String::from)
    .to_vec();
    args.extend(extra.iter().map(|s| s.to_string()));
    args.extend(["--out".to_string(), out.to_str().unwrap().to_string()]);
    args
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

/// Asserts one metrics row per log window and one at update `last`: none
/// lost or doubled by an interruption and its resume.
fn assert_rows_complete(dir: &Path, last: u64) {
    let steps = metric_steps(dir);
    let every = steps[0];
    let mut expected: Vec<u64> = (1..).map(|i| i * every).take_while(|&s| s < last).collect();
    expected.push(last);
    assert_eq!(steps, expected);
}

/// A sweep spec under `root` of one BC run on the shared dataset that would
/// take hours; returns the spec file and the sweep root.
fn long_sweep(root: &Path) -> (PathBuf, PathBuf) {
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
    (spec, runs)
}

/// `equirl sweep SPEC` in the background, quiet, one thread.
fn spawn_sweep(spec: &Path) -> Child {
    Command::new(EXE)
        .args(["sweep", spec.to_str().unwrap(), "--threads", "1", "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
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
    assert_rows_complete(&dir, stopped + 30);
    std::fs::remove_dir_all(&root).unwrap();
}

/// kill -9 of a sweep leaves no orphan: its worker sees the broken progress
/// pipe, checkpoints and exits, and the run is `interrupted`; rerunning the
/// sweep resumes it with every metrics row present once.
#[test]
fn a_killed_sweep_leaves_no_worker_running() {
    let root = scratch("sweep");
    let (spec, runs) = long_sweep(&root);
    let mut sweep = spawn_sweep(&spec);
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
    // Rerunning the sweep resumes the run (to a nearer end) and loses no row.
    let stopped = summary(&run_dir)["step"].as_u64().unwrap();
    let out = run(&[
        "sweep",
        spec.to_str().unwrap(),
        "--threads",
        "1",
        "--quiet",
        "--updates",
        &(stopped + 10).to_string(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(summary(&run_dir)["status"], "complete");
    assert_rows_complete(&run_dir, stopped + 10);
    std::fs::remove_dir_all(&root).unwrap();
}

/// Runs the binary, failing the test if it does not exit within a minute
/// (an effective hang is what these cases used to be).
fn run_bounded<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    let mut child = Command::new(EXE)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!(
                "hung: equirl {:?}",
                args.iter()
                    .map(|a| a.as_ref().to_owned())
                    .collect::<Vec<_>>()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

/// Asserts exit status `code` and that stderr names every one of `needles`.
fn expect_error(out: &Output, code: i32, needles: &[&str], case: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{case}: {err}");
    for n in needles {
        assert!(err.contains(n), "{case}: expected {n:?} in: {err}");
    }
    assert!(!err.contains("panicked"), "{case}: {err}");
}

/// Every unbounded input of the issue is refused at once with the limit
/// named, and leaves no output behind; `--eval-episodes 0` leaves nothing
/// that refuses the corrected command; integers TOML cannot hold are
/// refused by the command line; an OS error is printed once.
#[test]
fn unbounded_inputs_are_refused_before_anything_is_made() {
    let root = scratch("bounds");
    let out = root.join("ds");
    let collect = |extra: &[&str]| run_bounded(&collect_args(&out, extra));
    for (episodes, needle) in [("18446744073709551615", "GiB"), ("1000000000", "GiB")] {
        let r = collect(&["--episodes", episodes]);
        expect_error(&r, 1, &[needle, "limit"], &format!("--episodes {episodes}"));
        assert!(!out.exists());
    }
    let r = collect(&["--episodes", "2", "--threads", "100000"]);
    expect_error(&r, 1, &["threads", "100000", "limit"], "--threads 100000");
    assert!(!out.exists());

    let run_dir = root.join("run");
    let train = |extra: &[&str]| {
        let mut a = train_args(&run_dir, "4");
        a.extend(extra.iter().map(|s| s.to_string()));
        run_bounded(&a)
    };
    let cases: [(&[&str], &str); 4] = [
        (&["--set", "train.batch_size=100000000"], "train.batch_size"),
        (&["--eval-episodes", "100000000"], "eval.episodes"),
        (&["--eval-episodes", "0"], "eval.episodes"),
        (&["--set", "eval.envs=1000000"], "eval.envs"),
    ];
    for (extra, needle) in cases {
        expect_error(&train(extra), 1, &[needle], &format!("{extra:?}"));
        assert!(!run_dir.exists(), "{extra:?} left {}", run_dir.display());
    }
    let mut many = train_args(&run_dir, "4");
    let at = many.iter().position(|a| a == "--threads").unwrap();
    many[at + 1] = "100000".into();
    expect_error(
        &run_bounded(&many),
        1,
        &["threads", "100000", "limit"],
        "train --threads",
    );
    assert!(!run_dir.exists());
    // The corrected command goes through.
    let r = train(&["--eval-episodes", "1"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let ckpt = run_dir.to_str().unwrap();
    let r = run_bounded(&["eval", "--checkpoint", ckpt, "--episodes", "100000000"]);
    expect_error(
        &r,
        1,
        &["100000000", "episodes"],
        "eval --episodes 100000000",
    );

    for (fields, needle) in [
        ("100000xregular", "at most"),
        ("2000xregular", "filter elements"),
    ] {
        let r = run_bounded(&[
            "nn", "conv", "--group", "C8", "--in", fields, "--out", fields,
        ]);
        expect_error(&r, 1, &[needle, "at most"], &format!("nn conv {fields}"));
    }
    let big = "18446744073709551615";
    let mut a = train_args(&root.join("big"), "4");
    a.extend(["--seed".to_string(), big.into()]);
    expect_error(&run_bounded(&a), 2, &[big], "--seed");
    let a = train_args(&root.join("big"), big);
    expect_error(&run_bounded(&a), 2, &[big], "--updates");
    // An OS error names the file once, with the operating system's reason once.
    let missing = root.join("nowhere");
    let r = run_bounded(&["train", "--out", missing.to_str().unwrap(), "--resume"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{err}");
    assert_eq!(err.matches("os error 2").count(), 1, "{err}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// Byte flips inside the valid range and a link to /dev/zero: checksums
/// catch the first (`data info` fails, `--verify` lists the file,
/// `--no-verify` reads it), the second is refused unread; a collection
/// removes the staging folder a killed one left, and refuses an output that
/// another collection holds.
#[test]
fn corrupt_datasets_are_refused_and_dead_staging_is_cleared() {
    let root = scratch("corrupt");
    let copy = root.join("ds");
    let src = dataset();
    let cp = Command::new("cp")
        .args(["-r", src.to_str().unwrap(), copy.to_str().unwrap()])
        .status()
        .unwrap();
    assert!(cp.success());
    let c = copy.to_str().unwrap();
    let r = run_bounded(&["data", "info", c, "--verify"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(String::from_utf8_lossy(&r.stdout).contains("files intact"));

    // Flip the lowest bit of the last depth value of the first observation
    // row stored... any byte inside the observations keeps the file valid
    // when the value stays in range: find an f32 in (0, 0.32].
    let f = copy.join("data/0/part-0.arrow");
    let mut bytes = std::fs::read(&f).unwrap();
    let at = (0..bytes.len() / 2)
        .map(|i| bytes.len() / 2 + i - (bytes.len() / 2 + i) % 4)
        .find(|&i| {
            let v = f32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
            v > 0.01 && v < 0.3
        })
        .expect("a depth value");
    bytes[at] ^= 1;
    std::fs::write(&f, &bytes).unwrap();
    let r = run_bounded(&["data", "info", c]);
    expect_error(
        &r,
        1,
        &["part-0.arrow", "checksum mismatch", "--no-verify"],
        "flip",
    );
    let r = run_bounded(&["data", "info", c, "--verify"]);
    assert_eq!(r.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&r.stdout).contains("CHANGED: checksum mismatch"));
    let r = run_bounded(&["data", "info", c, "--no-verify"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));

    std::fs::remove_file(&f).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &f).unwrap();
    for extra in [&[][..], &["--no-verify"]] {
        let mut a = vec!["data", "info", c];
        a.extend(extra);
        expect_error(&run_bounded(&a), 1, &["not a regular file"], "/dev/zero");
    }

    // 4194305 is above Linux's largest PID: that collection is dead.
    let out = root.join("fresh");
    let staging = root.join("fresh.tmp-4194305-1");
    std::fs::create_dir_all(staging.join("data")).unwrap();
    let args = collect_args(&out, &["--episodes", "1"]);
    let r = run_bounded(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(String::from_utf8_lossy(&r.stderr).contains("fresh.tmp-4194305-1"));
    assert!(!staging.exists());
    // Another collection holding the output (here: this test) is named.
    let _held = equirl_data::lock::lock_dataset_output(&out, false).unwrap();
    let mut forced = args.to_vec();
    forced.push("--force".into());
    expect_error(
        &run_bounded(&forced),
        1,
        &["being written by", "process"],
        "held output",
    );
    std::fs::remove_dir_all(&root).unwrap();
}

/// The tensors of a SafeTensors file by name, as raw bytes (the header's
/// key order is not fixed, so the files are compared tensor by tensor).
fn tensors(path: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let data = &bytes[8 + n..];
    header
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| *k != "__metadata__")
        .map(|(k, v)| {
            let at = &v["data_offsets"];
            let (a, b) = (
                at[0].as_u64().unwrap() as usize,
                at[1].as_u64().unwrap() as usize,
            );
            (k.clone(), data[a..b].to_vec())
        })
        .collect()
}

/// A damaged latest checkpoint (one flipped weight byte) is skipped with a
/// note naming it, the resume continues from the one before, and the
/// weights at the end equal those of a run never interrupted.
#[test]
fn a_resume_falls_back_to_the_newest_intact_checkpoint() {
    let root = scratch("fallback");
    let every = ["--set", "train.checkpoint_every=10"];
    let train = |dir: &Path, updates: &str| {
        let mut a = train_args(dir, updates);
        a.extend(every.iter().map(|s| s.to_string()));
        let r = run_bounded(&a);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    };
    let whole = root.join("whole");
    train(&whole, "30");
    let cut = root.join("cut");
    train(&cut, "20");
    let latest = cut.join("checkpoints/step-000000020");
    let weights: Vec<PathBuf> = std::fs::read_dir(&latest)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    let mut bytes = std::fs::read(&weights[0]).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x10;
    std::fs::write(&weights[0], &bytes).unwrap();
    let r = run_bounded(&[
        "train",
        "--out",
        cut.to_str().unwrap(),
        "--resume",
        "--quiet",
        "--updates",
        "30",
    ]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{err}");
    assert!(
        err.contains("step-000000020") && err.contains("checksum mismatch"),
        "{err}"
    );
    assert_eq!(summary(&cut)["status"], "complete");
    assert_eq!(metric_steps(&cut), metric_steps(&whole));
    let end = "checkpoints/step-000000030";
    for w in std::fs::read_dir(whole.join(end)).unwrap() {
        let path = w.unwrap().path();
        if path.extension().is_some_and(|x| x == "safetensors") {
            let name = path.file_name().unwrap();
            assert_eq!(
                tensors(&path),
                tensors(&cut.join(end).join(name)),
                "{name:?} differs from the uninterrupted run's"
            );
        }
    }
    std::fs::remove_dir_all(&root).unwrap();
}

/// One sweep per root: a second is refused naming the first, and a cluster
/// task (`--only-index`) refuses the run the first one's worker trains.
/// The worker killed with -9 leaves its run `stale` to `sweep --dry-run`
/// and to `report` (summary `running`, lock free); the next sweep resumes
/// it to completion.
#[test]
fn a_live_run_is_left_alone_and_a_dead_one_is_stale() {
    let root = scratch("stale");
    let (spec, runs) = long_sweep(&root);
    let s = spec.to_str().unwrap();
    let run_dir = runs.join("block_in_bowl/bowl-1/bc/seed-0");
    let mut sweep = spawn_sweep(&spec);
    wait_for(
        &run_dir.join("checkpoints/latest"),
        |t| !t.trim().is_empty(),
        "a first checkpoint",
    );
    let dry = run_bounded(&["sweep", s, "--dry-run"]);
    let listing = String::from_utf8_lossy(&dry.stdout);
    assert!(listing.contains("running@"), "{listing}");
    let r = run_bounded(&["sweep", s, "--quiet", "--threads", "1"]);
    expect_error(&r, 1, &[&format!("process {}", sweep.id())], "second sweep");
    let r = run_bounded(&["sweep", s, "--only-index", "0", "--threads", "1", "--quiet"]);
    expect_error(&r, 1, &["being written by"], "--only-index of a live run");

    let worker: u32 = std::fs::read_to_string(run_dir.join(".equirl.lock"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    signal(worker, "-KILL");
    sweep.wait().unwrap();
    assert_eq!(summary(&run_dir)["status"], "running");
    let dry = run_bounded(&["sweep", s, "--dry-run"]);
    let listing = String::from_utf8_lossy(&dry.stdout);
    assert!(listing.contains("stale@"), "{listing}");
    let report = run_bounded(&["report", runs.to_str().unwrap()]);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&report.stdout),
        String::from_utf8_lossy(&report.stderr)
    );
    assert!(text.contains("1 stale"), "{text}");

    let step: u64 = std::fs::read_to_string(run_dir.join("checkpoints/latest"))
        .unwrap()
        .trim()
        .trim_start_matches("step-")
        .parse()
        .unwrap();
    let r = run_bounded(&[
        "sweep",
        s,
        "--quiet",
        "--threads",
        "1",
        "--updates",
        &(step + 10).to_string(),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert_eq!(summary(&run_dir)["status"], "complete");
    std::fs::remove_dir_all(&root).unwrap();
}
