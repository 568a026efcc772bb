use clap::Parser;
use std::path::{Path, PathBuf};

use equirl_experiments::report::{Metric, collect};
use equirl_experiments::sweep::exec::SPEC_COPY;
use equirl_experiments::sweep::{CellStatus, Grid, cell_status};
use equirl_experiments::testutil::tiny_sweep_spec;

use crate::report::{markdown_table, write_report};

fn temp_dir(tag: &str) -> PathBuf {
    equirl_agents::testutil::empty_temp_dir(&format!("cli-{tag}"))
}

/// 1 task × 1 dataset (2 expert episodes) × 2 CNN variants × 2 seeds, tiny
/// preset, 6 updates with evaluations at 3 and 6.
fn write_spec(dir: &Path) -> PathBuf {
    let grid = tiny_sweep_spec(
        &dir.join("out"),
        r#"
[[variants]]
name = "cql"
label = "Non-Equi CQL"
algo = "cql"
actor = "cnn"
critic = "cnn"

[[variants]]
name = "iql"
label = "Non-Equi IQL"
algo = "iql"
actor = "cnn"
critic = "cnn"
"#,
    );
    let path = dir.join("grid.toml");
    std::fs::write(&path, format!("\ntitle = \"CLI test grid\"{grid}")).unwrap();
    path
}

fn sweep(spec: &Path, extra: &[&str]) -> anyhow::Result<()> {
    let mut args = vec!["equirl", "sweep", spec.to_str().unwrap(), "--quiet"];
    args.extend_from_slice(extra);
    crate::run(args)
}

/// Dry run, Slurm script, one array task, the rest of the sweep (skipping
/// the finished cell), a resumed interrupted cell, and the report of the
/// sweep root, all through the command line.
#[test]
fn sweep_lists_scripts_resumes_and_reports() {
    let dir = temp_dir("sweep");
    let spec = write_spec(&dir);
    let root = dir.join("out");

    sweep(&spec, &["--dry-run"]).unwrap();
    assert!(!root.exists(), "a dry run writes nothing");

    let script = dir.join("grid.sbatch");
    sweep(
        &spec,
        &[
            "--slurm",
            script.to_str().unwrap(),
            "--slurm-opt",
            "time=00:10:00",
            "--threads",
            "2",
        ],
    )
    .unwrap();
    let text = std::fs::read_to_string(&script).unwrap();
    for line in [
        "#SBATCH --array=0-3\n",
        "#SBATCH --cpus-per-task=2\n",
        "#SBATCH --time=00:10:00\n",
        "--only-index \"$SLURM_ARRAY_TASK_ID\" --threads 2",
    ] {
        assert!(text.contains(line), "{line:?} missing from\n{text}");
    }
    // The spec copy the script (and worker processes) read expands to the same grid.
    let copy = root.join(SPEC_COPY);
    assert!(text.contains(copy.to_str().unwrap()), "{text}");
    let original = Grid::from_file(&spec).unwrap();
    let copied = Grid::from_file(&copy).unwrap();
    let names = |g: &Grid| g.cells.iter().map(|c| c.name()).collect::<Vec<_>>();
    assert_eq!(names(&original), names(&copied));
    assert_eq!(original.cells[3].overrides, copied.cells[3].overrides);

    // What array task 2 runs: that cell only (its dataset collected first).
    sweep(&spec, &["--only-index", "2", "--threads", "1"]).unwrap();
    let status = |i: usize| cell_status(&original.cells[i]).unwrap();
    assert!(matches!(status(2), CellStatus::Complete { .. }));
    assert!(matches!(status(0), CellStatus::Pending));
    let e = format!("{:#}", sweep(&spec, &["--only-index", "4"]).unwrap_err());
    assert!(e.contains("index 4") && e.contains("0 to 3"), "{e}");

    // Cell 0 left as a run killed after its checkpoint at update 4 leaves it
    // (trained to the end, then the step-6 checkpoint and the summary
    // removed: it resumes), cell 1 killed before its first checkpoint (replaced).
    let cell0 = &original.cells[0];
    let mut train = vec![
        "equirl".to_string(),
        "train".into(),
        "--preset".into(),
        "tiny".into(),
        "--dataset".into(),
        cell0.dataset_path.display().to_string(),
        "--out".into(),
        cell0.run_dir.display().to_string(),
        "--threads".into(),
        "1".into(),
        "--quiet".into(),
    ];
    for o in &cell0.overrides {
        train.push("--set".into());
        train.push(o.clone());
    }
    crate::run(train).unwrap();
    let uninterrupted = equirl_agents::run::RunSummary::read(&cell0.run_dir).unwrap();
    let checkpoints = cell0.run_dir.join("checkpoints");
    std::fs::remove_dir_all(checkpoints.join("step-000000006")).unwrap();
    std::fs::write(checkpoints.join("latest"), "step-000000004\n").unwrap();
    std::fs::remove_file(cell0.run_dir.join("summary.json")).unwrap();
    assert_eq!(status(0), CellStatus::Partial { step: 4 });
    std::fs::create_dir_all(&original.cells[1].run_dir).unwrap();
    std::fs::write(original.cells[1].run_dir.join("metrics.csv"), "step\n").unwrap();
    assert_eq!(status(1), CellStatus::Pending);
    let done_before = std::fs::read(original.cells[2].run_dir.join("summary.json")).unwrap();

    sweep(&spec, &["--in-process", "--workers", "2"]).unwrap();
    for i in 0..4 {
        let CellStatus::Complete { summary } = status(i) else {
            panic!("cell {i}: {:?}", status(i));
        };
        assert_eq!((summary.step, summary.evaluations), (6, 2), "cell {i}");
    }
    // The resumed cell ends where the uninterrupted run ended.
    let resumed = equirl_agents::run::RunSummary::read(&cell0.run_dir).unwrap();
    assert_eq!(resumed.final_eval, uninterrupted.final_eval);
    assert_eq!(resumed.best_eval, uninterrupted.best_eval);
    // The finished cell was skipped, not retrained.
    assert_eq!(
        std::fs::read(original.cells[2].run_dir.join("summary.json")).unwrap(),
        done_before
    );
    // The resumed cell's metrics carry on from its checkpoint at 4 (one row per record, no repeats).
    let curve = equirl_agents::metrics::read_eval_curve(&original.cells[0].run_dir).unwrap();
    assert_eq!(curve.iter().map(|p| p.0).collect::<Vec<_>>(), [3, 6]);

    // The report of the sweep root: layout from sweep.json, 2 seeds each.
    let report = collect(&root).unwrap();
    assert_eq!(report.layout.title, "CLI test grid");
    assert_eq!(report.layout.dataset_column, "Num. Demos");
    assert_eq!(report.rows.len(), 1);
    let row = &report.rows[0];
    assert_eq!(row.dataset.label, "2");
    for (e, cell) in row.entries.iter().zip([0, 2]) {
        assert_eq!((e.runs, e.complete), (2, 2));
        let best: Vec<f64> = (cell..cell + 2)
            .map(|i| match status(i) {
                CellStatus::Complete { summary } => summary.best_eval.unwrap().mean_return,
                s => panic!("{s:?}"),
            })
            .collect();
        let b = e.best.unwrap();
        assert_eq!(b.n, 2);
        assert!((b.mean - (best[0] + best[1]) / 2.0).abs() < 1e-12);
        assert!((b.std - (best[0] - best[1]).abs() / 2.0).abs() < 1e-12);
    }
    let files = write_report(&report, &root).unwrap();
    let md = std::fs::read_to_string(&files.markdown).unwrap();
    assert!(
        md.contains("| Task | Num. Demos | Non-Equi CQL | Non-Equi IQL |"),
        "{md}"
    );
    assert!(md.contains(&markdown_table(&report, Metric::Final)));
    assert_eq!(files.curves.len(), 1);
    crate::report::tests::check_figures(&files.curves[0].png, &files.curves[0].svg);
    crate::run(["equirl", "report", root.to_str().unwrap(), "--quiet"]).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--updates`, `--set` and `--root` change the grid the spec describes.
#[test]
fn command_line_overrides_reach_every_cell() {
    let dir = temp_dir("overrides");
    let spec = write_spec(&dir);
    let other = dir.join("elsewhere");
    let cli = crate::Cli::try_parse_from([
        "equirl",
        "sweep",
        spec.to_str().unwrap(),
        "--updates",
        "8",
        "--set",
        "train.lr=0.001",
        "--root",
        other.to_str().unwrap(),
    ])
    .unwrap();
    let crate::Command::Sweep(args) = cli.command else {
        panic!("not a sweep");
    };
    let grid = super::grid_of(&args).unwrap();
    assert!(grid.cells.iter().all(|c| c.updates == 8));
    assert!(grid.cells.iter().all(|c| c.run_dir.starts_with(&other)));
    assert!(
        grid.cells[0]
            .overrides
            .contains(&"train.lr=0.001".to_string())
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--dry-run` of a grid of authors'-protocol datasets runs and names their
/// folders (the protocol's wording: `equirl_experiments::sweep::exec`'s tests).
#[test]
fn dry_run_names_the_collection_protocol() {
    let dir = temp_dir("dry-authors");
    let spec = write_spec(&dir);
    let text = std::fs::read_to_string(&spec)
        .unwrap()
        .replace("episodes = [2]", "episodes = [1]\nprotocol = \"authors\"");
    std::fs::write(&spec, text).unwrap();
    sweep(&spec, &["--dry-run"]).unwrap();
    let grid = Grid::from_file(&spec).unwrap();
    assert!(
        grid.cells
            .iter()
            .all(|c| c.dataset_path.ends_with("block_in_bowl/expert-authors-1"))
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Cells run only with `--only-index` (as by hand or a cluster) still leave
/// the grid's manifest, so the report knows its rows and seeds and marks the
/// entries that have fewer seeds than the grid (`(1/2)`).
#[test]
fn only_index_runs_leave_the_manifest_for_the_report() {
    let dir = temp_dir("onlyindex");
    let spec = write_spec(&dir);
    sweep(&spec, &["--only-index", "2", "--threads", "1"]).unwrap();
    let root = dir.join("out");
    assert!(
        root.join(equirl_experiments::sweep::MANIFEST_FILE)
            .is_file()
    );
    crate::run(["equirl", "report", root.to_str().unwrap()]).unwrap();
    let md = std::fs::read_to_string(root.join("report.md")).unwrap();
    assert!(md.contains("(1/2)"), "{md}");
    let _ = std::fs::remove_dir_all(&dir);
}
