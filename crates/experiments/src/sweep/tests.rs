use std::sync::Mutex;

use super::*;
use crate::testutil::{TINY_VARIANTS, absent_temp_dir, tiny_sweep_spec};

fn temp_root(tag: &str) -> PathBuf {
    absent_temp_dir(&format!("sweep-{tag}"))
}

/// A tiny grid: 1 task × 1 expert dataset (2 episodes) × 2 CNN variants × 2
/// seeds, 6 updates with evaluations at 3 and 6 on 2 episodes.
fn tiny_spec(root: &Path) -> String {
    tiny_sweep_spec(root, TINY_VARIANTS)
}

fn grid_of(text: &str) -> Result<Grid, SweepError> {
    Grid::new(SweepSpec::from_toml_str(text, "test.toml")?, "test.toml")
}

#[test]
fn a_spec_expands_into_named_cells_in_grid_order() {
    let root = PathBuf::from("out/optimal");
    let text = format!(
        r#"
preset = "paper"
root = "{}"
tasks = ["drawer_opening", "block_stacking"]
seeds = [0, 1, 2]
updates = 1000

[[datasets]]
kind = "expert"
episodes = [1, 5]
transitions = [1000]

[[datasets]]
kind = "path"
name = "medium-5"
label = "Medium"
path = "data/{{task}}/medium-5"

[[variants]]
name = "equi_cql"
label = "Equi CQL"
algo = "cql"
actor = "equivariant"
critic = "equivariant"

[[variants]]
name = "cql"
algo = "cql"
actor = "cnn"
critic = "cnn"
updates = 2000

[[variants]]
name = "iql_8x"
algo = "iql"
actor = "cnn"
critic = "cnn"
set = ["augment.expand_cn=true"]
"#,
        root.display()
    );
    let grid = grid_of(&text).unwrap();
    assert_eq!(grid.cells.len(), 2 * 4 * 3 * 3);
    let names: Vec<&str> = grid.datasets.iter().map(|d| d.name.as_str()).collect();
    assert_eq!(names, ["expert-1", "expert-5", "expert-1000t", "medium-5"]);
    let labels: Vec<&str> = grid.datasets.iter().map(|d| d.label.as_str()).collect();
    assert_eq!(labels, ["1", "5", "1000 transitions", "Medium"]);
    // Seeds innermost, then variants, datasets, tasks.
    let c = &grid.cells[0];
    assert_eq!(c.name(), "drawer_opening/expert-1/equi_cql/seed-0");
    assert_eq!(
        c.run_dir,
        root.join("drawer_opening/expert-1/equi_cql/seed-0")
    );
    assert_eq!(
        c.dataset_path,
        root.join("datasets/drawer_opening/expert-1")
    );
    let c = &grid.cells[4];
    assert_eq!(c.name(), "drawer_opening/expert-1/cql/seed-1");
    assert_eq!(c.updates, 2000);
    let last = grid.cells.last().unwrap();
    assert_eq!(last.index, 71);
    assert_eq!(last.name(), "block_stacking/medium-5/iql_8x/seed-2");
    assert_eq!(
        last.dataset_path,
        PathBuf::from("data/block_stacking/medium-5")
    );
    assert_eq!(last.updates, 1000);
    assert_eq!(
        last.overrides,
        [
            "env.task=block_stacking",
            "algo=iql",
            "nets.actor=cnn",
            "nets.critic=cnn",
            "nets.value=cnn",
            "train.updates=1000",
            "seed=2",
            "augment.expand_cn=true"
        ]
    );
    assert!(grid.cells.iter().enumerate().all(|(i, c)| c.index == i));
    assert_eq!(
        grid.cells[0].log_path(&root),
        root.join("logs/0000-drawer_opening__expert-1__equi_cql__seed-0.log")
    );

    // The manifest keeps order and labels, with run directories relative to the root.
    let m = grid.manifest();
    assert_eq!(m.dataset_column, "Dataset");
    assert_eq!(m.variants[0].label, "Equi CQL");
    assert_eq!(m.variants[1].label, "cql");
    assert_eq!(
        m.cells[71].run_dir,
        PathBuf::from("block_stacking/medium-5/iql_8x/seed-2")
    );
    let needed = grid.needed_datasets();
    assert_eq!(needed.len(), 8);
    assert_eq!(
        needed[2].source,
        DatasetSource::ExpertTransitions {
            transitions: 1000,
            seed: 0
        }
    );
    let e = grid.cell(72).unwrap_err().to_string();
    assert!(e.contains("72") && e.contains("0 to 71"), "{e}");
}

#[test]
fn spec_errors_name_the_key_and_value() {
    let base = tiny_spec(Path::new("x"));
    let err = |from: &str, to: &str| {
        assert!(base.contains(from), "{from}");
        equirl_agents::error::error_chain(&grid_of(&base.replacen(from, to, 1)).unwrap_err())
    };
    let e = err("updates = 6", "updatez = 6");
    assert!(e.contains("updatez") && e.contains("test.toml"), "{e}");
    let e = err("name = \"bc\"", "name = \"b c\"");
    assert!(
        e.contains("variants[0].name") && e.contains("\"b c\""),
        "{e}"
    );
    let e = err("name = \"iql\"", "name = \"bc\"");
    assert!(e.contains("`bc` appears twice"), "{e}");
    let e = err("seeds = [0, 1]", "seeds = [0, 0]");
    assert!(e.contains("seeds") && e.contains("duplicate"), "{e}");
    let e = err("episodes = [2]", "episodes = []");
    assert!(e.contains("datasets[0]") && e.contains("episodes"), "{e}");
    let e = err("kind = \"expert\"", "kind = \"path\"");
    assert!(
        e.contains("datasets[0]") && e.contains("`name` and `path`"),
        "{e}"
    );
    let e = err("iql.beta=1.0", "iql.betta=1.0");
    assert!(
        e.contains("block_in_bowl/expert-2/iql/seed-0") && e.contains("iql.betta"),
        "{e}"
    );
    let e = err("actor = \"cnn\"", "actor = \"steerable\"");
    assert!(e.contains("steerable"), "{e}");
    let e = err("set = [\"iql.beta=1.0\"]", "set = [\"env.obs_size=16\"]");
    assert!(e.contains("changes the environment"), "{e}");
}

/// `protocol` picks whole episodes or the authors' lock-step collection;
/// the two get different rows (and dataset directories), both counted as demos.
#[test]
fn expert_entries_take_a_protocol() {
    let root = PathBuf::from("out/authors");
    let with =
        |datasets: &str| tiny_spec(&root).replace("kind = \"expert\"\nepisodes = [2]", datasets);
    let grid = grid_of(&with(
        "kind = \"expert\"\nepisodes = [1, 5]\nprotocol = \"authors\"\n\n\
         [[datasets]]\nkind = \"expert\"\nepisodes = [5, 10]\nprotocol = \"whole_episodes\"\n\n\
         [[datasets]]\nkind = \"expert\"\nepisodes = [10]\nprotocol = \"authors\"\nlabel = \"ten\"",
    ))
    .unwrap();
    let names: Vec<&str> = grid.datasets.iter().map(|d| d.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "expert-authors-1",
            "expert-authors-5",
            "expert-5",
            "expert-10",
            "expert-authors-10"
        ]
    );
    let labels: Vec<&str> = grid.datasets.iter().map(|d| d.label.as_str()).collect();
    assert_eq!(labels, ["1", "5 (authors')", "5", "10", "ten"]);
    assert_eq!(
        grid.datasets[1].source,
        DatasetSource::ExpertEpisodes {
            episodes: 5,
            seed: 0,
            protocol: Protocol::Authors
        }
    );
    assert_eq!(
        grid.datasets[2].source,
        DatasetSource::ExpertEpisodes {
            episodes: 5,
            seed: 0,
            protocol: Protocol::WholeEpisodes
        }
    );
    let dirs: BTreeSet<PathBuf> = grid.cells.iter().map(|c| c.dataset_path.clone()).collect();
    assert_eq!(dirs.len(), 5, "one directory per row");
    assert!(dirs.contains(&root.join("datasets/block_in_bowl/expert-authors-5")));
    assert!(dirs.contains(&root.join("datasets/block_in_bowl/expert-5")));
    assert_eq!(
        grid.cells[0].run_dir,
        root.join("block_in_bowl/expert-authors-1/bc/seed-0")
    );
    assert_eq!(grid.manifest().dataset_column, "Num. Demos");
    // The default is whole episodes.
    let plain = grid_of(&tiny_spec(&root)).unwrap();
    assert_eq!(
        plain.datasets[0].source,
        DatasetSource::ExpertEpisodes {
            episodes: 2,
            seed: 0,
            protocol: Protocol::WholeEpisodes
        }
    );

    let err = |datasets: &str| grid_of(&with(datasets)).unwrap_err().to_string();
    let e = err("kind = \"expert\"\nepisodes = [1]\nprotocol = \"lockstep\"");
    assert!(
        e.contains("protocol") && e.contains("lockstep") && e.contains("authors"),
        "{e}"
    );
    let e = err("kind = \"expert\"\ntransitions = [1000]\nprotocol = \"authors\"");
    assert!(
        e.contains("datasets[0]")
            && e.contains("protocol = \"authors\"")
            && e.contains("transitions"),
        "{e}"
    );
    let e = err("kind = \"path\"\nname = \"m\"\npath = \"x\"\nprotocol = \"authors\"");
    assert!(e.contains("datasets[0]") && e.contains("`protocol`"), "{e}");
}

/// An authors' dataset is collected with its protocol, found again, and
/// never confused with a whole-episode set of the same count (either way).
#[test]
fn cached_datasets_are_reused_only_for_the_same_protocol() {
    let root = temp_root("protocol");
    let spec = |protocol: &str| {
        tiny_spec(&root).replace(
            "episodes = [2]",
            &format!("episodes = [1]\nprotocol = \"{protocol}\""),
        )
    };
    let authors = grid_of(&spec("authors")).unwrap();
    let whole = grid_of(&spec("whole_episodes")).unwrap();
    let (a, w) = (
        authors.needed_datasets().remove(0),
        whole.needed_datasets().remove(0),
    );
    assert_ne!(a.path, w.path);
    assert!(authors.ensure_dataset(&a, 2, None, |_, _| {}).unwrap());
    assert!(!authors.ensure_dataset(&a, 1, None, |_, _| {}).unwrap());
    let ds = read_dataset(&a.path, &Expect::default()).unwrap();
    assert_eq!(
        ds.meta().collection,
        Collection::Authors {
            envs: 5,
            until_finished: 1
        }
    );
    assert_eq!(ds.episodes().len(), 5, "one finished plus four partial");
    assert!(ds.meta().description.contains("authors' protocol"));
    assert!(whole.ensure_dataset(&w, 1, None, |_, _| {}).unwrap());
    assert_eq!(
        read_dataset(&w.path, &Expect::default())
            .unwrap()
            .episodes()
            .len(),
        1
    );
    // Each entry pointed at the other's directory is refused.
    for (grid, needed, other) in [(&authors, &a, &w), (&whole, &w, &a)] {
        let mut swapped = needed.clone();
        swapped.path = other.path.clone();
        let e = grid
            .ensure_dataset(&swapped, 1, None, |_, _| {})
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("collected as whole episodes") && e.contains("collected as authors'"),
            "{e}"
        );
    }
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn pool_sizes_split_the_cores() {
    assert_eq!(pool_size(2, 10, None, None), (2, 1));
    assert_eq!(pool_size(2, 1, None, None), (1, 1));
    assert_eq!(pool_size(16, 100, None, Some(4)), (4, 4));
    assert_eq!(pool_size(16, 100, Some(2), None), (2, 8));
    assert_eq!(pool_size(2, 100, Some(3), Some(2)), (3, 2));
    assert_eq!(pool_size(0, 0, None, None), (1, 1));
}

/// The pool runs every cell once on its workers and stops handing out cells
/// when asked.
#[test]
fn the_pool_runs_each_cell_once_and_honours_stop() {
    let ran = Mutex::new(Vec::new());
    let stop = AtomicBool::new(false);
    let cells: Vec<usize> = (10..17).collect();
    let mut events = 0;
    let results = run_pool(
        &cells,
        3,
        &stop,
        |worker, index, report| {
            assert!(worker < 3);
            report(CellProgress {
                step: 1,
                updates: 2,
                updates_per_s: 0.0,
                last_eval: None,
                best_return: None,
                evaluating: None,
            });
            ran.lock().unwrap().push(index);
            if index == 13 {
                Err("boom".into())
            } else {
                Err(format!("no summary for {index}"))
            }
        },
        |_| events += 1,
    );
    let mut ran = ran.into_inner().unwrap();
    ran.sort();
    assert_eq!(ran, cells);
    assert_eq!(results.len(), 7);
    assert_eq!(events, 7 * 3);
    assert!(
        results
            .iter()
            .any(|(i, r)| *i == 13 && r == &Err("boom".into()))
    );

    let stop = AtomicBool::new(false);
    let count = AtomicUsize::new(0);
    let results = run_pool(
        &cells,
        1,
        &stop,
        |_, _, _| {
            if count.fetch_add(1, Ordering::SeqCst) == 1 {
                stop.store(true, Ordering::SeqCst);
            }
            Err("x".into())
        },
        |_| {},
    );
    assert_eq!(results.len(), 2);
}

/// Real tiny runs: collect the dataset, run half the grid, stop; the status
/// listing shows it; a second sweep skips the finished cells and resumes an
/// interrupted one, ending with every cell complete.
#[test]
fn an_interrupted_sweep_resumes_and_skips_finished_runs() {
    let root = temp_root("resume");
    let grid = grid_of(&tiny_spec(&root)).unwrap();
    assert_eq!(grid.cells.len(), 4);
    for needed in grid.needed_datasets() {
        assert!(grid.ensure_dataset(&needed, 1, None, |_, _| {}).unwrap());
        // Present and matching: not collected again.
        assert!(!grid.ensure_dataset(&needed, 1, None, |_, _| {}).unwrap());
    }
    let status = |i: usize| cell_status(&grid.cells[i]).unwrap();
    assert!((0..4).all(|i| status(i) == CellStatus::Pending));
    let device = Device::flex();

    // First sweep: cell 0 completes, cell 1 is interrupted at update 4; the
    // stop flag then keeps cells 2 and 3 from starting.
    let stop = Arc::new(AtomicBool::new(false));
    let started = Mutex::new(Vec::new());
    let armed = AtomicBool::new(true);
    let execute = |_: usize, index: usize, report: &mut (dyn FnMut(CellProgress) + Send)| {
        started.lock().unwrap().push(index);
        let cell = &grid.cells[index];
        let flag = stop.clone();
        run_cell(&grid, cell, 1, &device, Some(stop.clone()), &mut |p| {
            if index == 1 && p.step == 4 && armed.load(Ordering::SeqCst) {
                flag.store(true, Ordering::SeqCst);
            }
            report(p.clone());
        })
        .map_err(|e| e.to_string())
    };
    let results = run_pool(&[0, 1, 2, 3], 1, &stop, execute, |_| {});
    assert_eq!(results.len(), 2);
    assert_eq!(results[0].1.as_ref().unwrap().status, RunStatus::Complete);
    assert_eq!(
        results[1].1.as_ref().unwrap().status,
        RunStatus::Interrupted
    );
    assert!(matches!(status(0), CellStatus::Complete { .. }));
    assert_eq!(status(1), CellStatus::Partial { step: 4 });
    assert_eq!(status(2), CellStatus::Pending);
    assert_eq!(start_mode(&grid.cells[1], &status(1)), StartMode::Resume);
    assert_eq!(start_mode(&grid.cells[2], &status(2)), StartMode::Fresh);
    let finished = std::fs::read(grid.cells[0].run_dir.join("summary.json")).unwrap();

    // Second sweep over the runnable cells only.
    stop.store(false, Ordering::SeqCst);
    armed.store(false, Ordering::SeqCst);
    started.lock().unwrap().clear();
    let runnable: Vec<usize> = (0..4).filter(|&i| status(i).runnable()).collect();
    assert_eq!(runnable, [1, 2, 3]);
    let results = run_pool(&runnable, 2, &stop, execute, |_| {});
    assert_eq!(results.len(), 3);
    let mut again = started.lock().unwrap().clone();
    again.sort();
    assert_eq!(again, [1, 2, 3]);
    for (i, r) in &results {
        let s = r.as_ref().unwrap();
        assert_eq!(
            (s.status, s.step, s.evaluations),
            (RunStatus::Complete, 6, 2),
            "cell {i}"
        );
    }
    assert!((0..4).all(|i| matches!(status(i), CellStatus::Complete { .. })));
    // The finished run was not touched.
    assert_eq!(
        std::fs::read(grid.cells[0].run_dir.join("summary.json")).unwrap(),
        finished
    );
    // Running a complete cell returns its summary without training.
    let s = run_cell(&grid, &grid.cells[0], 1, &device, None, &mut |_| {
        panic!("a complete cell trained")
    })
    .unwrap();
    assert_eq!(s.step, 6);

    // Asking for more updates makes complete cells partial (to be extended).
    let longer = grid_of(&tiny_spec(&root).replace("updates = 6", "updates = 9")).unwrap();
    assert_eq!(
        cell_status(&longer.cells[0]).unwrap(),
        CellStatus::Partial { step: 6 }
    );

    // A dataset on disk that is not the spec's is refused, naming both.
    let other = grid_of(&tiny_spec(&root).replace("episodes = [2]", "episodes = [3]")).unwrap();
    let mut needed = other.needed_datasets().remove(0);
    needed.path = grid.cells[0].dataset_path.clone();
    let e = other
        .ensure_dataset(&needed, 1, None, |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("2 expert episodes") && e.contains("Episodes(3)"),
        "{e}"
    );
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn a_missing_given_dataset_is_a_clear_error() {
    let root = temp_root("missing");
    let text = tiny_spec(&root).replace(
        "kind = \"expert\"\nepisodes = [2]",
        "kind = \"path\"\nname = \"medium-5\"\npath = \"/nonexistent/{task}/medium-5\"",
    );
    let grid = grid_of(&text).unwrap();
    let needed = grid.needed_datasets();
    let e = grid
        .ensure_dataset(&needed[0], 1, None, |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/nonexistent/block_in_bowl/medium-5")
            && e.contains("does not exist")
            && e.contains("collect suboptimal"),
        "{e}"
    );
}

#[test]
fn runs_outside_a_sweep_get_the_paper_column_names() {
    let cases = [
        (
            "cql",
            "equivariant",
            "equivariant",
            &[][..],
            "equi_cql",
            "Equi CQL",
        ),
        ("iql", "cnn", "cnn", &[][..], "iql", "Non-Equi IQL"),
        (
            "cql",
            "cnn",
            "equivariant",
            &[][..],
            "equi_cql_cnn_actor",
            "Equi CQL w/ Non-Equi Actor",
        ),
        (
            "iql",
            "equivariant",
            "cnn",
            &[][..],
            "equi_iql_cnn_critic",
            "Equi IQL w/ Non-Invar Critic",
        ),
        (
            "iql",
            "cnn",
            "cnn",
            &["augment.expand_cn=true"][..],
            "iql_8x",
            "Non-Equi IQL (8× C8 batch)",
        ),
        (
            "bc",
            "cnn",
            "equivariant",
            &["augment.enabled=false"][..],
            "bc_noaug",
            "Non-Equi BC (no aug.)",
        ),
        (
            "iql",
            "equivariant",
            "equivariant",
            &["nets.group=dihedral", "nets.group_order=4"][..],
            "equi_iql_d4",
            "Equi IQL (D4)",
        ),
        (
            "cql",
            "cnn",
            "cnn",
            &["nets.group=dihedral", "nets.group_order=4"][..],
            "cql",
            "Non-Equi CQL",
        ),
    ];
    for (algo, actor, critic, extra, name, label) in cases {
        let mut o = vec![
            format!("algo={algo}"),
            format!("nets.actor={actor}"),
            format!("nets.critic={critic}"),
        ];
        o.extend(extra.iter().map(|s| s.to_string()));
        let cfg = load_config("tiny", &o).unwrap();
        assert_eq!(infer_variant(&cfg), (name.to_string(), label.to_string()));
    }
}

/// Sub-optimal rows: named by level (or threshold) and size, validated;
/// made on demand by one SACfD run per task and seed, lower threshold first
/// (the higher continues the same run); a present dataset is checked, not
/// made again. Thresholds below any return (−1, −0.5) are reached at the
/// first evaluation, so the runs take seconds.
#[test]
fn suboptimal_datasets_are_made_on_demand_by_one_sacfd_run() {
    let root = temp_root("subopt");
    // The online runs' budget: thresholds below any return need one evaluation.
    let set = r#"set = ["online.max_env_steps=40", "online.eval_every=10", "eval.episodes=2", "online.expert_episodes=2", "nets.actor=cnn", "nets.critic=cnn"]"#;
    let spec = format!(
        r#"
preset = "tiny"
root = "{}"
tasks = ["drawer_opening"]
seeds = [0]
updates = 2
eval_every = 2
eval_episodes = 1

[[datasets]]
kind = "suboptimal"
threshold = -0.5
episodes = [2]
seed = 3
{set}

[[datasets]]
kind = "suboptimal"
threshold = -1.0
transitions = [7]
seed = 3
{set}

[[variants]]
name = "bc"
algo = "bc"
actor = "cnn"
critic = "cnn"
"#,
        root.display()
    );
    let grid = grid_of(&spec).unwrap();
    let names: Vec<&str> = grid.datasets.iter().map(|d| d.name.as_str()).collect();
    assert_eq!(names, ["r-0.5-2", "r-1-7t"]);
    let needed = grid.needed_datasets();
    // The lower threshold first, whatever the spec's order.
    assert_eq!(needed[0].name, "r-1-7t");
    let run_dir = needed[0]
        .source
        .suboptimal_run_dir(&needed[0].path)
        .unwrap();
    let higher = needed[1]
        .source
        .suboptimal_run_dir(&needed[1].path)
        .unwrap();
    assert!(run_dir.ends_with("drawer_opening/sacfd-seed-3-r-1"));
    assert!(higher.ends_with("drawer_opening/sacfd-seed-3-r-0.5"));
    for (i, d) in needed.iter().enumerate() {
        assert!(grid.ensure_dataset(d, 1, None, |_, _| {}).unwrap());
        assert!(!grid.ensure_dataset(d, 1, None, |_, _| {}).unwrap());
        if i == 0 {
            // Marks the lower run, to see that the higher one is its copy.
            std::fs::write(run_dir.join("marker"), "lower").unwrap();
        }
    }
    let read = |i: usize| read_dataset(&needed[i].path, &Expect::default()).unwrap();
    assert_eq!(read(0).total_steps(), 7);
    assert_eq!(read(1).episodes().len(), 2);
    for (i, t, dir) in [
        (0, -1.0, "sacfd-seed-3-r-1"),
        (1, -0.5, "sacfd-seed-3-r-0.5"),
    ] {
        let meta = read(i).meta().clone();
        assert_eq!(meta.provenance["threshold"].as_f64(), Some(t));
        assert!(meta.provenance["run_dir"].as_str().unwrap().ends_with(dir));
    }
    // The higher threshold's run is a continued copy of the lower one's,
    // which keeps its own threshold.
    let summary = |d: &Path| equirl_agents::train::online::OnlineSummary::read(d).unwrap();
    assert_eq!(summary(&run_dir).threshold, Some(-1.0));
    assert_eq!(summary(&higher).threshold, Some(-0.5));
    // The first evaluation exceeds both thresholds; the higher level is
    // recorded from a later policy all the same.
    let reached_at = |d: &Path| summary(d).reached.unwrap().step;
    assert!(reached_at(&higher) > reached_at(&run_dir));
    assert_eq!(
        std::fs::read_to_string(higher.join("marker")).unwrap(),
        "lower"
    );

    let err = |text: &str| {
        equirl_agents::error::error_chain(
            &grid_of(&spec.replacen("threshold = -0.5", text, 1)).unwrap_err(),
        )
    };
    assert!(err("level = \"expert\"").contains("expert"));
    assert!(err("").contains("needs one of `level"));
    let e = err("level = \"medium\"\nthreshold = 0.4");
    assert!(e.contains("needs one of `level"), "{e}");
    let e = equirl_agents::error::error_chain(
        &grid_of(&tiny_spec(&root).replacen(
            "episodes = [2]",
            "episodes = [2]\nlevel = \"medium\"",
            1,
        ))
        .unwrap_err(),
    );
    assert!(e.contains("are for kind = \"suboptimal\""), "{e}");
    let medium = grid_of(&spec.replacen("threshold = -0.5", "level = \"medium\"", 1)).unwrap();
    assert_eq!(medium.datasets[0].name, "medium-2");
    assert_eq!(medium.datasets[0].label, "Medium");
    std::fs::remove_dir_all(&root).unwrap();
}

/// Every committed experiment spec parses and expands into its grid (the
/// paper's and the cpu preset's), so a change of the spec format cannot
/// leave one behind.
#[test]
fn every_committed_experiment_spec_expands() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments");
    let mut checked = 0;
    for preset in ["cpu", "paper"] {
        for entry in std::fs::read_dir(root.join(preset)).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                let origin = path.display().to_string();
                let text = std::fs::read_to_string(&path).unwrap();
                let spec = SweepSpec::from_toml_str(&text, &origin)
                    .unwrap_or_else(|e| panic!("{}", equirl_agents::error::error_chain(&e)));
                let grid = Grid::new(spec, &origin)
                    .unwrap_or_else(|e| panic!("{}", equirl_agents::error::error_chain(&e)));
                assert!(!grid.cells.is_empty(), "{origin}");
                checked += 1;
            }
        }
    }
    assert!(checked >= 12, "{checked} specs");
}

/// Every spec under experiments/ expands (names, datasets, every cell's
/// configuration against its preset) into the grid its README describes.
#[test]
fn the_experiment_specs_expand() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments");
    let expected = [
        ("optimal", 108),
        ("suboptimal_5", 72),
        ("suboptimal_10", 72),
        ("transitions_1000", 48),
        ("ablations", 192),
        ("augmented_8x", 48),
    ];
    for preset in ["paper", "cpu"] {
        for (name, runs) in expected {
            let path = dir.join(preset).join(format!("{name}.toml"));
            let grid = Grid::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert_eq!(grid.cells.len(), runs, "{}", path.display());
            assert_eq!(grid.spec.preset, preset);
            assert_eq!(grid.root, Path::new("runs").join(preset).join(name));
            let labels: Vec<&str> = grid.variants.iter().map(|v| v.label.as_str()).collect();
            assert!(
                labels.contains(&"Equi CQL") && labels.contains(&"Equi IQL"),
                "{labels:?}"
            );
            let cnn_cql = grid
                .cells
                .iter()
                .find(|c| c.variant.starts_with("cql"))
                .unwrap();
            let equi = grid.cells.iter().find(|c| c.variant == "equi_cql").unwrap();
            if preset == "paper" {
                let longer = if name == "optimal" { 200_000 } else { 300_000 };
                assert_eq!((cnn_cql.updates, equi.updates), (longer, 100_000), "{name}");
            } else if name == "optimal" {
                assert_eq!(cnn_cql.updates, equi.updates, "{name}");
            } else if name == "transitions_1000" || name == "augmented_8x" {
                // 1000 transitions: Equi-CQL still learning at 4000 (bowl
                // medium 0.015 -> 0.385 at 8000); the 8x table shares its runs.
                assert_eq!((cnn_cql.updates, equi.updates), (12_000, 8000), "{name}");
            } else {
                // Sub-optimal data: the paper's 3x for CNN-CQL (its curves
                // are still flat at Equi-CQL's 4000 here).
                assert_eq!((cnn_cql.updates, equi.updates), (12_000, 4000), "{name}");
            }
            if name == "augmented_8x" {
                assert!(
                    cnn_cql
                        .overrides
                        .contains(&"augment.expand_cn=true".to_string())
                );
            }
        }
    }
}
