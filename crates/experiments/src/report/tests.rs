use super::*;
use crate::testutil::{absent_temp_dir, fake_run, paper_table_runs};

/// Runs outside a sweep: grouped by task, dataset folder and inferred
/// variant; mean ± population std, best per row, incomplete seeds counted,
/// the curves and the tally.
#[test]
fn a_folder_of_runs_gives_the_paper_tables() {
    let dir = absent_temp_dir("report-synthetic");
    paper_table_runs(&dir);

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

    // Curves: one set per row; the running ablation seed contributes its
    // one evaluation, so update 2000 averages two seeds.
    assert!(report.rows.iter().all(|r| !report.curves(r).is_empty()));
    let curves = report.curves(bowl1);
    assert_eq!(curves.len(), 3);
    let abl_curve = &curves[2];
    assert_eq!(abl_curve.steps, [1000, 2000]);
    assert!((abl_curve.mean[1] - 0.25).abs() < 1e-12);
    assert!((abl_curve.mean[0] - 0.30).abs() < 1e-12);
    assert_eq!(abl_curve.seeds, 3);

    let tally = report.tally();
    assert_eq!(
        (tally.runs, tally.started, tally.complete),
        (19, 19, 18),
        "{tally:?}"
    );
    assert_eq!(tally.updates, [2000]);
    assert_eq!(tally.unfinished, BTreeMap::from([("stale", 1)]));
    assert_eq!((tally.wall_s, tally.longest_s), (19.0, 1.0));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs on authors'-protocol datasets (`expert-authors-<n>`) are demo rows
/// labelled by their count, marked only where a whole-episode set shares it.
#[test]
fn authors_protocol_datasets_are_demo_rows() {
    let dir = absent_temp_dir("report-authors");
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
    let dir = absent_temp_dir("report-empty");
    std::fs::create_dir_all(&dir).unwrap();
    let e = equirl_agents::error::error_chain(&collect(&dir).unwrap_err());
    assert!(e.contains("no run directories"), "{e}");
    let e = equirl_agents::error::error_chain(&collect(&dir.join("absent")).unwrap_err());
    assert!(e.contains("not a folder of runs"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
