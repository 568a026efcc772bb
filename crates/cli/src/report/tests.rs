use std::path::{Path, PathBuf};

use equirl_agents::RunStatus;
use equirl_agents::run::{DatasetFingerprint, EvalRecord, RunOrigin, RunSummary};

use super::*;

/// The PNG decodes to the figure size with more than two colours (text,
/// lines, bands), and the SVG is one well-formed `<svg>` element with text.
pub(crate) fn check_figures(png_path: &Path, svg_path: &Path) {
    let bytes = std::fs::read(png_path).unwrap();
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), plot::SIZE);
    let mut colours = std::collections::BTreeSet::new();
    for px in buf[..info.buffer_size()].chunks(3) {
        colours.insert((px[0], px[1], px[2]));
        if colours.len() > 16 {
            break;
        }
    }
    assert!(colours.len() > 16, "a nearly blank PNG: {colours:?}");
    let svg = std::fs::read_to_string(svg_path).unwrap();
    let trimmed = svg.trim();
    assert!(
        trimmed.starts_with("<svg") && trimmed.ends_with("</svg>"),
        "{}",
        &svg[..svg.len().min(200)]
    );
    assert_eq!(trimmed.matches("<svg").count(), 1);
    assert!(svg.contains("<text"), "no text in the SVG");
    assert!(
        svg.contains("<polyline") || svg.contains("<path"),
        "no lines in the SVG"
    );
    assert_eq!(
        svg.matches("<text").count(),
        svg.matches("</text>").count(),
        "unbalanced text elements"
    );
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("equirl-report-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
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
fn fake_run(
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
        dir.join("config.json"),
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
    let mut csv = String::from("step,losses/critic,eval/return,eval/success\n500,0.5,,\n");
    for (i, r) in curve.iter().take(rows).enumerate() {
        csv.push_str(&format!("{},0.1,{r},0.5\n", 1000 * (i + 1)));
    }
    std::fs::write(dir.join("metrics.csv"), csv).unwrap();
}

/// Runs outside a sweep: grouped by task, dataset folder and inferred
/// variant; mean ± population std, best per row, incomplete seeds shown,
/// all three formats and the curves.
#[test]
fn a_folder_of_runs_gives_the_paper_tables() {
    let dir = temp_dir("synthetic");
    // (variant folder, nets, algo, best returns per seed for expert-1 and expert-10)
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

    let report = collect(&dir).unwrap();
    let l = &report.layout;
    assert_eq!(l.tasks, [TaskKind::DrawerOpening, TaskKind::BlockInBowl]);
    let names = |v: &[Label]| v.iter().map(|x| x.name.clone()).collect::<Vec<_>>();
    assert_eq!(names(&l.datasets), ["expert-1", "expert-10"]);
    assert_eq!(
        names(&l.variants),
        ["equi_cql", "cql", "equi_iql_cnn_actor"]
    );
    let labels: Vec<&str> = l.variants.iter().map(|v| v.label.as_str()).collect();
    assert_eq!(
        labels,
        ["Equi CQL", "Non-Equi CQL", "Equi IQL w/ Non-Equi Actor"]
    );
    assert_eq!((l.seeds, l.dataset_column.as_str()), (3, "Num. Demos"));
    // Rows: drawer × expert-1 (the only drawer dataset), bowl × expert-1, bowl × expert-10.
    assert_eq!(report.rows.len(), 3);
    let drawer = &report.rows[0];
    assert_eq!(drawer.entries[0].runs, 0);
    let d = drawer.entries[1].best.unwrap();
    assert_eq!((d.mean, d.std, d.n), (0.5, 0.0, 1));
    assert_eq!(drawer.entries[1].last.unwrap().mean, 0.3);

    let bowl1 = &report.rows[1];
    assert_eq!(bowl1.dataset.label, "1");
    let b = bowl1.entries[0].best.unwrap();
    // Equi CQL on expert-1: 0.2, 0.4, 0.6.
    assert!((b.mean - 0.4).abs() < 1e-12);
    assert!((b.std - (0.08f64 / 3.0).sqrt()).abs() < 1e-12, "{}", b.std);
    let abl = &bowl1.entries[2];
    assert_eq!((abl.runs, abl.complete), (3, 2));
    assert_eq!(abl.best.unwrap().n, 3);
    let f = abl.last.unwrap();
    assert_eq!(f.n, 2);
    assert!((f.mean - 0.25).abs() < 1e-12);
    assert!((abl.best_success.unwrap().mean - 0.5).abs() < 1e-12);
    assert_eq!(best_in_row(bowl1, Metric::Best), [true, false, false]);
    // Final: Equi CQL 0.4 vs the ablation's 0.25 over 2 seeds.
    assert_eq!(best_in_row(bowl1, Metric::Final), [true, false, false]);
    // Nothing learnt anywhere: no entry is marked; one success is.
    let mut zeros = bowl1.clone();
    for e in &mut zeros.entries {
        e.best = Stat::of(&[0.0, 0.0, 0.0]);
    }
    assert_eq!(best_in_row(&zeros, Metric::Best), [false, false, false]);
    zeros.entries[1].best = Stat::of(&[0.0, 0.0, 0.03]);
    assert_eq!(best_in_row(&zeros, Metric::Best), [false, true, false]);

    let md = report.markdown_table(Metric::Best);
    let lines: Vec<&str> = md.lines().collect();
    assert_eq!(
        lines[0],
        "| Task | Num. Demos | Equi CQL | Non-Equi CQL | Equi IQL w/ Non-Equi Actor |"
    );
    assert_eq!(
        lines[2],
        "| Drawer-Opening | 1 | – | **0.5000 ± 0.0000 (1/3)** | – |"
    );
    assert_eq!(
        lines[3],
        "| Block-in-Bowl | 1 | **0.4000 ± 0.1633** | 0.3000 ± 0.1633 | 0.3500 ± 0.1633 |"
    );
    assert_eq!(
        lines[4],
        "|  | 10 | **0.7000 ± 0.1633** | 0.6000 ± 0.1633 | 0.6500 ± 0.1633 |"
    );
    let md_final = report.markdown_table(Metric::Final);
    assert!(md_final.contains("| 0.2500 ± 0.1000 (2/3) |"), "{md_final}");

    let tex = report.latex();
    assert!(
        tex.contains(
            "\\multirow{2}{*}{Block-in-Bowl} & 1 & \\textbf{0.4000\\scriptsize{$\\pm$0.1633}} & \
             0.3000\\scriptsize{$\\pm$0.1633} & 0.3500\\scriptsize{$\\pm$0.1633} \\\\"
        ),
        "{tex}"
    );
    assert!(
        tex.contains("\\textbf{Equi IQL w/ Non-Equi Actor}"),
        "{tex}"
    );
    assert_eq!(tex.matches("\\begin{table}").count(), 2);
    assert_eq!(tex.matches("\\begin{tabular}{ll|ccc}").count(), 2);

    let csv = report.csv();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 1 + 3 * 3);
    assert!(rows[0].starts_with("task,task_label,dataset,dataset_label,variant"));
    let abl_row = rows
        .iter()
        .find(|r| r.starts_with("block_in_bowl,Block-in-Bowl,expert-1,1,equi_iql_cnn_actor"))
        .unwrap();
    let fields: Vec<&str> = abl_row.split(',').collect();
    assert_eq!(&fields[6..9], ["3", "3", "2"]);
    assert_eq!(fields[11], "3");
    assert!((fields[12].parse::<f64>().unwrap() - 0.25).abs() < 1e-12);
    assert_eq!(fields[14], "2");

    // Curves: one figure per row; the running ablation seed contributes its
    // one evaluation, so update 2000 averages two seeds.
    let figs = report.curve_figures();
    assert_eq!(figs.len(), 3);
    let (_, _, fig) = &figs[1];
    assert_eq!(fig.bands.len(), 3);
    let abl_band = &fig.bands[2];
    assert_eq!(abl_band.x, [1000.0, 2000.0]);
    assert!((abl_band.mean[1] - 0.25).abs() < 1e-12);
    assert!((abl_band.mean[0] - 0.30).abs() < 1e-12);
    assert!(abl_band.label.contains("(3 seeds)"));

    assert_eq!(
        report.runs_line(),
        "18 of 19 runs complete (19 started: 1 stale); updates per run: 2000; run wall time \
         0.01 h summed, 1 s the longest"
    );
    let out = dir.join("report");
    let files = write_report(&report, &out).unwrap();
    assert_eq!(files.curves.len(), 3);
    let md = std::fs::read_to_string(&files.markdown).unwrap();
    assert!(md.contains("## Final evaluation discounted return"));
    assert!(md.contains("curves/block_in_bowl__expert-10.png"));
    assert_eq!(std::fs::read_to_string(&files.csv).unwrap(), csv);
    for c in &files.curves {
        check_figures(&c.png, &c.svg);
    }
    // Reports written into the folder are not mistaken for runs next time.
    let again = collect(&dir).unwrap();
    assert_eq!(again.rows, report.rows);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs on authors'-protocol datasets (`expert-authors-<n>`) are demo rows
/// labelled by their count, marked only where a whole-episode set shares it.
#[test]
fn authors_protocol_datasets_are_demo_rows() {
    let dir = temp_dir("authors");
    for ds in ["expert-authors-5", "expert-1"] {
        fake_run(
            &dir.join(format!("block_in_bowl/{ds}/cql/s0")),
            "block_in_bowl",
            ds,
            ("cnn", "cnn"),
            "cql",
            0,
            [0.1, 0.2],
            true,
        );
    }
    let report = collect(&dir).unwrap();
    let l = &report.layout;
    assert_eq!(l.dataset_column, "Num. Demos");
    let rows: Vec<(&str, &str)> = l
        .datasets
        .iter()
        .map(|d| (d.name.as_str(), d.label.as_str()))
        .collect();
    assert_eq!(rows, [("expert-1", "1"), ("expert-authors-5", "5")]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn labels_order_and_errors() {
    assert_eq!(dataset_label("expert-5"), "5");
    assert_eq!(dataset_label("expert-1000t"), "1000 transitions");
    assert_eq!(dataset_label("medium-5"), "medium-5");
    assert_eq!(dataset_label("expert-authors-5"), "5");
    assert_eq!(dataset_label("expert-authors-x"), "expert-authors-x");
    let names = ["expert-5", "expert-authors-5", "expert-authors-1"].map(String::from);
    assert_eq!(dataset_labels(&names), ["5", "5 (authors')", "1"]);
    let mut v = vec!["expert-10", "expert-5", "expert-1000t", "expert-1"];
    v.sort_by_key(|d| natural_key(d));
    assert_eq!(v, ["expert-1", "expert-5", "expert-10", "expert-1000t"]);
    assert_eq!(csv_field("a,b"), "\"a,b\"");
    assert_eq!(csv_field("say \"x\""), "\"say \"\"x\"\"\"");
    let dir = temp_dir("empty");
    std::fs::create_dir_all(&dir).unwrap();
    let e = format!("{:#}", collect(&dir).unwrap_err());
    assert!(e.contains("no run directories"), "{e}");
    let e = format!("{:#}", collect(&dir.join("absent")).unwrap_err());
    assert!(e.contains("not a folder of runs"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
