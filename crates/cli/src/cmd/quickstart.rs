//! `equirl quickstart`: the whole system once, from nothing, in minutes —
//! collect expert demonstrations, train Equi-IQL and (CNN) IQL on them with
//! the cpu preset, evaluate as they train, and print the comparison.
//!
//! It is a two-run sweep (`equirl sweep`'s executor, so the same layout,
//! resuming and worker processes) followed by `equirl report` on its root.
//! Nothing is precomputed: every number printed comes from the runs in
//! `--out`; a rerun on the same folder reuses finished runs and says so
//! (`--force` starts over).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use equirl_agents::config::{AlgoKind, NetKind, TaskKind};
use equirl_agents::run::RunSummary;
use equirl_experiments::report::collect;
use equirl_experiments::sweep::{
    CellStatus, DatasetKind, DatasetSpec, Grid, MANIFEST_FILE, SweepSpec, VariantSpec, cell_status,
    task_label, task_str,
};

use super::sweep::{Execution, execute};
use crate::report::write_report;

/// Gradient updates per run by default: the cpu preset's 2000 (Equi-IQL on
/// 10 block-in-bowl demos reaches its best by 1000–2000 updates with the
/// preset's width-16 actor). An Equi-IQL update costs ~0.15 CPU-s at the cpu
/// preset, so the Equi-IQL run (the longer of the two, one core each) takes
/// ~5–6 minutes with its evaluations on an otherwise idle 2-core machine.
pub const DEFAULT_UPDATES: u64 = 2000;
/// Evaluate every this many updates by default.
pub const DEFAULT_EVAL_EVERY: u64 = 500;
/// Episodes per evaluation by default.
pub const DEFAULT_EVAL_EPISODES: usize = 20;

/// Arguments of `quickstart`.
#[derive(Debug, Args)]
pub struct QuickstartArgs {
    /// Task: drawer_opening, block_in_bowl or block_stacking.
    #[arg(long, default_value = "block_in_bowl")]
    pub task: String,
    /// Output folder (datasets, runs, report).
    #[arg(long, default_value = "runs/quickstart")]
    pub out: PathBuf,
    /// Expert demonstrations to collect.
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Gradient updates per run.
    #[arg(long, value_parser = crate::toml_u64(), default_value_t = DEFAULT_UPDATES)]
    pub updates: u64,
    /// Evaluate every K updates.
    #[arg(long, value_parser = crate::toml_u64(), default_value_t = DEFAULT_EVAL_EVERY)]
    pub eval_every: u64,
    /// Greedy episodes per evaluation.
    #[arg(long, default_value_t = DEFAULT_EVAL_EPISODES)]
    pub eval_episodes: usize,
    /// Preset (paper, cpu, tiny) or path to a TOML config.
    #[arg(long, default_value = "cpu")]
    pub preset: String,
    /// Training seed of both runs.
    #[arg(long, value_parser = crate::toml_u64(), default_value_t = 0)]
    pub seed: u64,
    /// Override a config key of both runs (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// How the two runs are scheduled.
    #[command(flatten)]
    pub exec: Execution,
    /// Delete an earlier quickstart in --out and start over.
    #[arg(long)]
    pub force: bool,
}

fn variant(name: &str, label: &str, kind: NetKind) -> VariantSpec {
    VariantSpec {
        name: name.into(),
        label: Some(label.into()),
        algo: AlgoKind::Iql,
        actor: kind,
        critic: kind,
        value: None,
        updates: None,
        set: Vec::new(),
    }
}

/// The two-run sweep of a quickstart.
pub fn quickstart_spec(args: &QuickstartArgs, task: TaskKind) -> SweepSpec {
    SweepSpec {
        name: Some("quickstart".into()),
        title: Some(format!(
            "Quickstart: Equi-IQL vs IQL on {}, {} expert demos",
            task_label(task),
            args.episodes
        )),
        dataset_column: None,
        preset: args.preset.clone(),
        root: args.out.clone(),
        datasets_dir: None,
        tasks: vec![task],
        seeds: vec![args.seed],
        updates: Some(args.updates),
        eval_every: Some(args.eval_every),
        eval_episodes: Some(args.eval_episodes),
        set: args.set.clone(),
        workers: None,
        threads: None,
        datasets: vec![DatasetSpec {
            kind: DatasetKind::Expert,
            episodes: vec![args.episodes],
            transitions: Vec::new(),
            seed: 0,
            protocol: None,
            level: None,
            threshold: None,
            set: Vec::new(),
            name: None,
            path: None,
            label: None,
        }],
        variants: vec![
            variant("equi_iql", "Equi IQL", NetKind::Equivariant),
            variant("iql", "Non-Equi IQL", NetKind::Cnn),
        ],
    }
}

/// Removes an earlier quickstart folder (only one that holds a sweep manifest).
fn clear(out: &Path) -> Result<()> {
    if !out.exists() {
        return Ok(());
    }
    if !out.join(MANIFEST_FILE).is_file() {
        bail!(
            "refusing to delete {}: it holds no {MANIFEST_FILE}, so it is not a quickstart \
             folder; choose another --out",
            out.display()
        );
    }
    std::fs::remove_dir_all(out).with_context(|| format!("removing {}", out.display()))
}

/// Runs `equirl quickstart`.
pub fn run(args: &QuickstartArgs) -> Result<()> {
    let start = Instant::now();
    let task: TaskKind = args.task.parse().context("--task")?;
    if args.force {
        clear(&args.out)?;
    }
    let grid =
        Grid::new(quickstart_spec(args, task), "quickstart")?.with_device(args.exec.device.spec);
    let reused: Vec<String> = grid
        .cells
        .iter()
        .filter(|c| matches!(cell_status(c), Ok(CellStatus::Complete { .. })))
        .map(|c| c.name())
        .collect();
    if !reused.is_empty() {
        eprintln!(
            "note: {} already holds finished runs ({}) from an earlier quickstart with these \
             settings; they are reused, not retrained (pass --force to start over)",
            args.out.display(),
            reused.join(", ")
        );
    }
    eprintln!(
        "quickstart: {} expert demos of {}, then Equi-IQL and IQL ({} preset, {} updates, \
         evaluation every {} on {} episodes) → {}",
        args.episodes,
        task_str(task),
        args.preset,
        args.updates,
        args.eval_every,
        args.eval_episodes,
        args.out.display()
    );
    let outcome = execute(&grid, &args.exec)?;
    if outcome.interrupted > 0 {
        bail!(
            "interrupted; run the same command again to resume from the last checkpoints in {}",
            args.out.display()
        );
    }
    if let Some((i, msg)) = outcome.failed.first() {
        bail!(
            "run {} failed: {msg} (log: {})",
            grid.cells[*i].name(),
            grid.cells[*i].log_path(&grid.root).display()
        );
    }
    let report = collect(&grid.root)?;
    let files = write_report(&report, &grid.root)?;

    println!();
    println!(
        "{} ({} demos, {} transitions), seed {}, {} updates per run:",
        task_label(task),
        args.episodes,
        dataset_transitions(&grid).map_or("?".into(), |n| n.to_string()),
        args.seed,
        args.updates
    );
    println!(
        "  {:<14} {:>22} {:>22} {:>9} {:>10}",
        "method", "best return (success)", "final return (success)", "wall s", "updates/s"
    );
    for (cell, column) in grid.cells.iter().zip(&grid.variants) {
        let s = RunSummary::read(&cell.run_dir)
            .with_context(|| format!("reading the summary of {}", cell.name()))?;
        let eval = |e: Option<equirl_agents::EvalRecord>| {
            e.map_or("-".to_string(), |e| {
                format!("{:.4} ({:>3.0}%)", e.mean_return, 100.0 * e.success_rate)
            })
        };
        println!(
            "  {:<14} {:>22} {:>22} {:>9.0} {:>10.1}",
            column.label,
            eval(s.best_eval),
            eval(s.final_eval),
            s.wall_s,
            s.updates_per_s
        );
    }
    println!(
        "  (discounted return over {} greedy episodes on fixed seeds; the expert scores about \
         0.99^(steps−1) per success)",
        args.eval_episodes
    );
    println!();
    println!("report:   {}", files.markdown.display());
    if let Some(c) = files.curves.first() {
        println!("curves:   {} (and .svg)", c.png.display());
    }
    println!("runs:     {}", grid.root.display());
    println!(
        "quickstart took {:.0} s ({} worker{} × {} thread{})",
        start.elapsed().as_secs_f64(),
        outcome.pool.0,
        if outcome.pool.0 == 1 { "" } else { "s" },
        outcome.pool.1,
        if outcome.pool.1 == 1 { "" } else { "s" }
    );
    print_next(&grid);
    Ok(())
}

fn dataset_transitions(grid: &Grid) -> Option<usize> {
    let path = &grid.cells.first()?.dataset_path;
    let dataset =
        equirl_data::minari::read_dataset(path, &equirl_data::minari::Expect::default()).ok()?;
    Some(dataset.total_steps())
}

/// What to run next, with this quickstart's paths filled in.
fn print_next(grid: &Grid) {
    let equi = &grid.cells[0];
    let cnn = &grid.cells[1];
    let data = equi.dataset_path.display();
    let root = grid.root.display();
    println!();
    println!("what to run next:");
    println!("  # watch the trained Equi-IQL policy (GIF of one evaluation episode)");
    println!(
        "  equirl eval --checkpoint {}/best --episodes 20 --gif {root}/equi_iql.gif",
        equi.run_dir.display()
    );
    println!("  # train another algorithm on the same demos (cql, iql, bc; --set for any key)");
    println!("  equirl train --preset cpu --algo cql --dataset {data} --out runs/cql-bowl");
    println!("  # is the invariant critic invariant? ΔQ of rotated (s, a), equivariant vs CNN");
    println!(
        "  equirl analyze critic --checkpoint {} --checkpoint {} --out {root}/critic",
        equi.run_dir.display(),
        cnn.run_dir.display()
    );
    println!(
        "  # the paper's optimal-dataset table at the cpu preset (list, then run, then tabulate)"
    );
    println!("  equirl sweep experiments/cpu/optimal.toml --dry-run");
    println!("  equirl sweep experiments/cpu/optimal.toml");
    println!("  equirl report runs/cpu/optimal");
    println!("  # every experiment of the paper: experiments/README.md");
}

#[cfg(test)]
mod tests {
    use equirl_agents::RunStatus;
    use equirl_agents::run::RunSummary;

    /// The quickstart end to end on the tiny preset (collect, train both
    /// variants, evaluate, report), then the critic analysis of its two runs
    /// through `equirl analyze critic`: the invariant critic's ΔQ vanishes at
    /// 90°, the CNN critic's does not.
    #[test]
    fn quickstart_then_critic_analysis_through_the_cli() {
        let dir = std::env::temp_dir().join(format!("equirl-cli-quick-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let out = dir.join("quick");
        let out_s = out.to_str().unwrap();
        let args = |extra: &[&'static str]| -> Vec<String> {
            let mut a: Vec<&str> = vec![
                "equirl",
                "quickstart",
                "--preset",
                "tiny",
                "--episodes",
                "2",
                "--updates",
                "4",
                "--eval-every",
                "2",
                "--eval-episodes",
                "2",
                "--out",
                out_s,
                "--in-process",
                "--quiet",
            ];
            a.extend_from_slice(extra);
            a.into_iter().map(String::from).collect()
        };
        crate::run(args(&[])).unwrap();
        let runs =
            ["equi_iql", "iql"].map(|v| out.join("block_in_bowl/expert-2").join(v).join("seed-0"));
        for run in &runs {
            let s = RunSummary::read(run).unwrap();
            assert_eq!(
                (s.status, s.step, s.evaluations),
                (RunStatus::Complete, 4, 2)
            );
        }
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert!(
            md.contains("| Task | Num. Demos | Equi IQL | Non-Equi IQL |"),
            "{md}"
        );
        assert!(out.join("curves/block_in_bowl__expert-2.png").is_file());
        let config = equirl_agents::run::read_run_config(&runs[0]).unwrap();
        assert_eq!(
            config.nets.actor,
            equirl_agents::config::NetKind::Equivariant
        );

        // A rerun reuses the finished runs; --force starts over; --force
        // refuses a folder that is not a quickstart's.
        let before = std::fs::read(runs[1].join("summary.json")).unwrap();
        crate::run(args(&[])).unwrap();
        assert_eq!(std::fs::read(runs[1].join("summary.json")).unwrap(), before);
        std::fs::write(runs[1].join("marker"), "x").unwrap();
        crate::run(args(&["--force"])).unwrap();
        assert!(!runs[1].join("marker").exists());
        let other = dir.join("other");
        std::fs::create_dir_all(&other).unwrap();
        let mut a = args(&["--force"]);
        let i = a.iter().position(|x| x == out_s).unwrap();
        a[i] = other.to_str().unwrap().to_string();
        let e = format!("{:#}", crate::run(a).unwrap_err());
        assert!(e.contains("refusing to delete"), "{e}");

        let crit = dir.join("critic");
        crate::run([
            "equirl",
            "analyze",
            "critic",
            "--checkpoint",
            runs[0].to_str().unwrap(),
            "--checkpoint",
            runs[1].join("best").to_str().unwrap(),
            "--angles",
            "8",
            "--threads",
            "1",
            "--out",
            crit.to_str().unwrap(),
        ])
        .unwrap();
        let csv = std::fs::read_to_string(crit.join("critic_analysis.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "angle_rad,angle_deg,Equi IQL mean,Equi IQL std,Non-Equi IQL mean,Non-Equi IQL std"
        );
        assert_eq!(lines.len(), 1 + 8);
        let row = |k: usize| -> Vec<f64> {
            lines[1 + k]
                .split(',')
                .map(|f| f.parse().unwrap())
                .collect()
        };
        assert_eq!(row(0)[2..], [0.0, 0.0, 0.0, 0.0]);
        let quarter = row(2);
        assert!((quarter[1] - 90.0).abs() < 1e-9);
        assert!(quarter[2].abs() < 1e-5 && quarter[3] < 1e-5, "{quarter:?}");
        assert!(
            quarter[5] > 1e-4,
            "the CNN critic looks invariant: {quarter:?}"
        );
        crate::report::tests::check_figures(
            &crit.join("critic_analysis.png"),
            &crit.join("critic_analysis.svg"),
        );
        let e = format!(
            "{:#}",
            crate::run([
                "equirl",
                "analyze",
                "critic",
                "--checkpoint",
                runs[0].to_str().unwrap(),
                "--label",
                "a",
                "--label",
                "b",
                "--out",
                crit.to_str().unwrap(),
            ])
            .unwrap_err()
        );
        assert!(e.contains("one label per checkpoint"), "{e}");

        // The actor fit of both runs, on their own training dataset.
        crate::run([
            "equirl",
            "analyze",
            "actor",
            "--checkpoint",
            runs[0].to_str().unwrap(),
            "--checkpoint",
            runs[1].join("best").to_str().unwrap(),
            "--json",
        ])
        .unwrap();
        let e = format!(
            "{:#}",
            crate::run([
                "equirl",
                "analyze",
                "actor",
                "--checkpoint",
                runs[0].to_str().unwrap(),
                "--dataset",
                crit.to_str().unwrap(),
            ])
            .unwrap_err()
        );
        assert!(e.contains("reading the dataset"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
