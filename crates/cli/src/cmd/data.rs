//! `equirl data …`: inspect datasets on disk.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use equirl_data::minari::{Expect, read_dataset, verify_dataset};
use equirl_sim::TaskKind;

/// Dataset commands.
#[derive(Debug, Subcommand)]
pub enum DataCommand {
    /// Validate a dataset and print its summary (episodes, transitions, returns, the
    /// observation view and its channels, shapes).
    Info(InfoArgs),
}

/// Arguments of `data info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// Dataset directory (or its data/ folder).
    pub path: PathBuf,
    /// Fail unless the dataset holds this task.
    #[arg(long)]
    pub task: Option<String>,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Also print the checksum status of every file (length and XXH3 as
    /// written); fails if any file changed.
    #[arg(long, conflicts_with = "no_verify")]
    pub verify: bool,
    /// Read without checking the recorded checksums.
    #[arg(long)]
    pub no_verify: bool,
}

/// Runs a data subcommand.
pub fn run(cmd: DataCommand) -> Result<()> {
    match cmd {
        DataCommand::Info(args) => info(&args),
    }
}

fn info(args: &InfoArgs) -> Result<()> {
    let task: Option<TaskKind> = args
        .task
        .as_deref()
        .map(str::parse)
        .transpose()
        .context("--task")?;
    if args.verify {
        print_file_checks(&args.path)?;
    }
    let expect = Expect {
        task,
        obs_size: None,
        skip_checksums: args.no_verify,
    };
    let dataset = read_dataset(&args.path, &expect)
        .with_context(|| format!("reading the dataset at {}", args.path.display()))?;
    let summary = dataset.summary();
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&summary).context("serialising the summary")?
        );
    } else {
        println!("{summary}");
    }
    Ok(())
}

/// `data info --verify`: one line per recorded file; an error if any changed.
fn print_file_checks(path: &std::path::Path) -> Result<()> {
    let checks = verify_dataset(path)
        .with_context(|| format!("reading the dataset at {}", path.display()))?;
    let Some(checks) = checks else {
        println!(
            "{}: no checksums recorded (written before equirl recorded them); nothing to verify",
            path.display()
        );
        return Ok(());
    };
    let bad = checks.iter().filter(|(_, s)| !s.is_intact()).count();
    for (name, status) in &checks {
        println!("{status:<4} {name}");
    }
    println!("{} of {} files intact", checks.len() - bad, checks.len());
    if bad > 0 {
        anyhow::bail!(
            "{}: {bad} file{} changed or missing since the dataset was written",
            path.display(),
            if bad == 1 { "" } else { "s" }
        );
    }
    Ok(())
}

/// Arguments of `bench data`.
#[derive(Debug, Args)]
pub struct DataBenchArgs {
    /// Observation side H.
    #[arg(long, default_value_t = 128)]
    pub obs_size: usize,
    /// Batch size B.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Timed repetitions per figure.
    #[arg(long, default_value_t = 200)]
    pub iterations: usize,
    /// Skip the dataset write/read round trip (it uses the system temp dir).
    #[arg(long)]
    pub no_io: bool,
}

/// Prints the data-path speed figures (`equirl bench data`).
pub fn bench(args: &DataBenchArgs) -> Result<()> {
    use equirl_data::bench::{BenchConfig, bench_data};
    let config = BenchConfig {
        obs_size: args.obs_size,
        batch: args.batch,
        iterations: args.iterations,
        ..BenchConfig::default()
    };
    let scratch = std::env::temp_dir().join(format!("equirl-bench-data-{}", std::process::id()));
    if !args.no_io {
        std::fs::create_dir_all(&scratch)
            .with_context(|| format!("creating {}", scratch.display()))?;
    }
    println!(
        "data path, batch B = {} at {1}×{1} px",
        args.batch, args.obs_size
    );
    println!(
        "{:<34} {:>10} {:>10} {:>10} {:>10} {:>6}",
        "operation", "median ms", "mean ms", "min ms", "cpu ms", "runs"
    );
    let result = bench_data(&config, (!args.no_io).then_some(scratch.as_path()), |r| {
        let cpu = r.cpu_ms.map_or("-".to_string(), |c| format!("{c:.3}"));
        println!(
            "{:<34} {:>10.3} {:>10.3} {:>10.3} {:>10} {:>6}",
            r.name, r.median_ms, r.mean_ms, r.min_ms, cpu, r.iterations
        );
    });
    if !args.no_io {
        let _ = std::fs::remove_dir_all(&scratch);
    }
    result.context("benchmarking the data path")?;
    println!("target: random SO(2) rotation of a batch of 8 at 128 px ≤ 2 ms (SPEC §4)");
    Ok(())
}

#[cfg(test)]
mod tests {
    /// The real entry point: collect a small dataset, inspect it, and check
    /// the refusals and errors a user would meet.
    #[test]
    fn collect_then_info_through_the_cli() {
        let dir = std::env::temp_dir().join(format!("equirl-cli-data-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let out = dir.join("bowl");
        let out_s = out.to_str().expect("temp path is UTF-8");
        let collect = |limit: &str, count: &str, force: bool| {
            let mut args = vec![
                "equirl",
                "collect",
                "expert",
                "--task",
                "block_in_bowl",
                limit,
                count,
                "--seed",
                "3",
                "--obs-size",
                "32",
                "--threads",
                "2",
                "--out",
                out_s,
            ];
            if force {
                args.push("--force");
            }
            crate::run(args)
        };
        collect("--episodes", "2", false).unwrap();
        let dataset = equirl_data::minari::read_dataset(&out, &Default::default()).unwrap();
        assert_eq!(dataset.episodes().len(), 2);
        assert_eq!(dataset.episodes()[1].seed(), Some(4));
        crate::run(["equirl", "data", "info", out_s, "--task", "block_in_bowl"]).unwrap();
        crate::run(["equirl", "data", "info", out_s, "--json"]).unwrap();
        let err = format!("{:#}", collect("--episodes", "2", false).unwrap_err());
        assert!(
            err.contains("already exists") && err.contains("--force"),
            "{err}"
        );
        collect("--transitions", "5", true).unwrap();
        let cut = equirl_data::minari::read_dataset(&out, &Default::default()).unwrap();
        assert_eq!(cut.total_steps(), 5);
        let err = format!(
            "{:#}",
            crate::run(["equirl", "data", "info", out_s, "--task", "drawer_opening"]).unwrap_err()
        );
        assert!(
            err.contains("dataset holds task block_in_bowl, expected drawer_opening"),
            "{err}"
        );
        let missing = dir.join("missing");
        let err = format!(
            "{:#}",
            crate::run(["equirl", "data", "info", missing.to_str().unwrap()]).unwrap_err()
        );
        assert!(err.contains("no such dataset directory"), "{err}");
        crate::run([
            "equirl",
            "bench",
            "data",
            "--obs-size",
            "16",
            "--iterations",
            "2",
            "--no-io",
        ])
        .unwrap();
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// `collect expert --view side` records 5-channel RGB-D episodes with the
    /// top-down collection's actions, and `data info` reads and names the view.
    #[test]
    fn side_view_collect_then_info_through_the_cli() {
        use equirl_data::ObsView;
        let dir = std::env::temp_dir().join(format!("equirl-cli-side-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let collect = |name: &str, view: &str| {
            let out = dir.join(name);
            let out_s = out.display().to_string();
            crate::run([
                "equirl",
                "collect",
                "expert",
                "--task",
                "drawer_opening",
                "--view",
                view,
                "--episodes",
                "1",
                "--seed",
                "2",
                "--obs-size",
                "24",
                "--threads",
                "1",
                "--out",
                &out_s,
            ])
            .unwrap();
            crate::run(["equirl", "data", "info", &out_s]).unwrap();
            crate::run(["equirl", "data", "info", &out_s, "--json"]).unwrap();
            equirl_data::minari::read_dataset(&out, &Default::default()).unwrap()
        };
        let (side, top) = (collect("side", "side"), collect("top", "top-down"));
        assert_eq!(
            (side.meta().view, top.meta().view),
            (ObsView::Side, ObsView::TopDown)
        );
        assert!(side.meta().description.contains("(side view)"));
        let text = side.summary().to_string();
        assert!(
            text.contains("view            side (channels r, g, b, depth, holding)")
                && text.contains("observation     [5, 24, 24]"),
            "{text}"
        );
        assert_eq!(
            side.episodes()[0].parts().actions,
            top.episodes()[0].parts().actions
        );
        let err = format!(
            "{:#}",
            crate::run([
                "equirl",
                "collect",
                "expert",
                "--task",
                "drawer_opening",
                "--view",
                "front",
                "--episodes",
                "1",
                "--out",
                "unused",
            ])
            .unwrap_err()
        );
        assert!(err.contains("top-down or side"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// `collect expert --protocol authors`: one demo is the five lock-step
    /// environments up to the first finished episode, named in the metadata;
    /// a transition budget is refused before anything is collected.
    #[test]
    fn authors_protocol_through_the_cli() {
        use equirl_data::{Collection, Truncation};
        let dir = std::env::temp_dir().join(format!("equirl-cli-authors-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let out = |name: &str| dir.join(name).display().to_string();
        let collect = |out: &str, extra: &[&str]| {
            let mut args = vec![
                "equirl",
                "collect",
                "expert",
                "--task",
                "block_in_bowl",
                "--obs-size",
                "32",
                "--threads",
                "2",
                "--out",
                out,
            ];
            args.extend_from_slice(extra);
            crate::run(args)
        };
        let (authors, whole) = (out("authors"), out("whole"));
        collect(&authors, &["--episodes", "1", "--protocol", "authors"]).unwrap();
        collect(&whole, &["--episodes", "5", "--protocol", "whole-episodes"]).unwrap();
        let read = |p: &str| {
            equirl_data::minari::read_dataset(std::path::Path::new(p), &Default::default()).unwrap()
        };
        let (a, w) = (read(&authors), read(&whole));
        assert_eq!(
            a.meta().collection,
            Collection::Authors {
                envs: 5,
                until_finished: 1
            }
        );
        assert_eq!(w.meta().collection, Collection::WholeEpisodes);
        assert!(a.meta().description.contains("authors' protocol"));
        assert_eq!(a.episodes().len(), 5);
        let stop = a.episodes().iter().map(|e| e.len()).max().unwrap();
        for (ep, full) in a.episodes().iter().zip(w.episodes()) {
            assert_eq!(ep.seed(), full.seed());
            assert_eq!(ep.len(), full.len().min(stop));
            let cut = ep.len() < full.len();
            assert_eq!(ep.truncation() == Some(Truncation::Budget), cut);
        }
        assert!(a.episodes().iter().any(|e| e.is_success()));
        crate::run(["equirl", "data", "info", &authors]).unwrap();

        let err = format!(
            "{:#}",
            collect(&out("x"), &["--transitions", "50", "--protocol", "authors"]).unwrap_err()
        );
        assert!(
            err.contains("--protocol authors") && err.contains("--episodes"),
            "{err}"
        );
        assert!(!dir.join("x").exists());
        let err = format!(
            "{:#}",
            collect(&out("y"), &["--episodes", "1", "--protocol", "parallel"]).unwrap_err()
        );
        assert!(
            err.contains("parallel") && err.contains("whole-episodes"),
            "{err}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
