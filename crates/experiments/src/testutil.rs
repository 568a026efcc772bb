//! Shared fixtures of the sweep and report tests: a tiny sweep spec and fake
//! run directories. Compiled for this crate's tests and, behind the
//! `testutil` feature, for the binary's; not part of the API.

use std::path::{Path, PathBuf};

use equirl_agents::RunStatus;
use equirl_agents::metrics::{CSV_FILE, EVAL_RETURN, EVAL_SUCCESS, STEP_COLUMN};
use equirl_agents::run::{CONFIG_FILE, DatasetFingerprint, EvalRecord, RunOrigin, RunSummary};

// A test's fresh temporary folder is the agents crate's helper.
pub use equirl_agents::testutil::absent_temp_dir;

/// The `[[variants]]` of the library's tiny grid: CNN BC, and CNN IQL with
/// β = 1.
pub const TINY_VARIANTS: &str = r#"
[[variants]]
name = "bc"
label = "BC"
algo = "bc"
actor = "cnn"
critic = "cnn"

[[variants]]
name = "iql"
label = "Non-Equi IQL"
algo = "iql"
actor = "cnn"
critic = "cnn"
set = ["iql.beta=1.0"]
"#;

/// A tiny sweep spec with its output under `root`: 1 task × 1 expert dataset
/// (2 episodes) × the `[[variants]]` of `variants` × 2 seeds, tiny preset, 6
/// updates with evaluations at 3 and 6 on 2 episodes, a checkpoint every 2.
pub fn tiny_sweep_spec(root: &Path, variants: &str) -> String {
    format!(
        r#"
preset = "tiny"
root = "{}"
tasks = ["block_in_bowl"]
seeds = [0, 1]
updates = 6
eval_every = 3
eval_episodes = 2
set = ["train.checkpoint_every=2"]

[[datasets]]
kind = "expert"
episodes = [2]
{variants}"#,
        root.display()
    )
}

fn eval(step: u64, ret: f64, success: f64) -> EvalRecord {
    EvalRecord {
        step,
        mean_return: ret,
        success_rate: success,
        mean_length: 10.0,
    }
}

/// Writes a run directory with the files a report reads: config.json,
/// run.json, summary.json and a metrics.csv with evaluations at 1000 and
/// 2000 (`curve`), best = the larger, final = the last (absent when running).
#[allow(clippy::too_many_arguments)]
pub fn fake_run(
    dir: &Path,
    task: &str,
    dataset: &str,
    nets: (&str, &str),
    algo: &str,
    seed: u64,
    curve: [f64; 2],
    complete: bool,
) {
    std::fs::create_dir_all(dir).unwrap();
    let config = equirl_agents::load_config(
        "tiny",
        &[
            format!("env.task={task}"),
            format!("algo={algo}"),
            format!("nets.actor={}", nets.0),
            format!("nets.critic={}", nets.1),
            format!("seed={seed}"),
        ],
    )
    .unwrap();
    std::fs::write(
        dir.join(CONFIG_FILE),
        serde_json::to_string(&config).unwrap(),
    )
    .unwrap();
    RunOrigin {
        source: "tiny".into(),
        overrides: vec![],
        dataset: PathBuf::from(format!("data/{task}/{dataset}")),
        dataset_absolute: None,
        fingerprint: DatasetFingerprint {
            dataset_id: "x".into(),
            episodes: 1,
            transitions: 10,
            mean_return: 0.9,
        },
        threads: 1,
        device: equirl_agents::device::cpu_label(),
        notes: vec![],
        version: "test".into(),
    }
    .write(dir)
    .unwrap();
    let best = if curve[1] > curve[0] {
        eval(2000, curve[1], 0.5)
    } else {
        eval(1000, curve[0], 0.25)
    };
    RunSummary {
        status: if complete {
            RunStatus::Complete
        } else {
            RunStatus::Running
        },
        algo: algo.into(),
        task: task.into(),
        seed,
        step: if complete { 2000 } else { 1500 },
        updates: 2000,
        best_eval: Some(best),
        final_eval: complete.then(|| eval(2000, curve[1], 0.5)),
        evaluations: 2,
        wall_s: 1.0,
        train_s: 1.0,
        updates_per_s: 1.0,
        error: None,
    }
    .write(dir)
    .unwrap();
    let rows = if complete { 2 } else { 1 };
    let mut csv = format!("{STEP_COLUMN},losses/critic,{EVAL_RETURN},{EVAL_SUCCESS}\n500,0.5,,\n");
    for (i, r) in curve.iter().take(rows).enumerate() {
        csv.push_str(&format!("{},0.1,{r},0.5\n", 1000 * (i + 1)));
    }
    std::fs::write(dir.join(CSV_FILE), csv).unwrap();
}

/// The folder of runs behind the paper-table tests, under `dir`:
/// block_in_bowl × {expert-1, expert-10} × {cql (CNN), equi_cql
/// (equivariant), abl (IQL, CNN actor, equivariant critic)} × 3 seeds, best
/// returns base, base + 0.2, base + 0.4 with base 0.1 / 0.2 / 0.15 on
/// expert-1 and 0.3 more on expert-10 (each curve rises 0.05 to its best at
/// update 2000); the ablation's seed 2 on expert-1 still running. Plus one
/// CNN CQL run of drawer_opening on expert-1, falling from 0.5 to 0.3.
pub fn paper_table_runs(dir: &Path) {
    let equi = ("equivariant", "equivariant");
    let cnn = ("cnn", "cnn");
    let ablation = ("cnn", "equivariant");
    let returns = |base: f64| [base, base + 0.2, base + 0.4];
    for (ds, offset) in [("expert-10", 0.3), ("expert-1", 0.0)] {
        for (name, nets, algo, base) in [
            ("cql", cnn, "cql", 0.1 + offset),
            ("equi_cql", equi, "cql", 0.2 + offset),
            ("abl", ablation, "iql", 0.15 + offset),
        ] {
            for (seed, ret) in returns(base).into_iter().enumerate() {
                // The ablation's seed 2 is still running on expert-1.
                let complete = !(name == "abl" && ds == "expert-1" && seed == 2);
                fake_run(
                    &dir.join(format!("block_in_bowl/{ds}/{name}/s{seed}")),
                    "block_in_bowl",
                    ds,
                    nets,
                    algo,
                    seed as u64,
                    [ret - 0.05, ret],
                    complete,
                );
            }
        }
    }
    // A second task with one variant only.
    fake_run(
        &dir.join("drawer/x"),
        "drawer_opening",
        "expert-1",
        cnn,
        "cql",
        0,
        [0.5, 0.3],
        true,
    );
}
