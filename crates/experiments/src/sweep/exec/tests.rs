use std::path::{Path, PathBuf};

use equirl_data::collect::Protocol;

use super::*;
use crate::testutil::{TINY_VARIANTS, absent_temp_dir, tiny_sweep_spec};

/// A dry run names how each expert dataset is collected.
#[test]
fn dry_runs_name_the_collection_protocol() {
    let what = |protocol| {
        describe_dataset(&DatasetSource::ExpertEpisodes {
            episodes: 1,
            seed: 0,
            protocol,
        })
    };
    let authors = what(Protocol::Authors);
    assert!(
        authors.contains("1 expert demo,")
            && authors
                .contains("protocol authors: 5 lock-step environments until 1 episode finished"),
        "{authors}"
    );
    let whole = what(Protocol::WholeEpisodes);
    assert!(
        whole.contains("1 whole expert episode,") && whole.contains("protocol whole-episodes"),
        "{whole}"
    );
}

/// A child binary that prints one progress line and fails.
#[cfg(unix)]
fn failing_worker(dir: &Path) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let progress = serde_json::to_string(&CellProgress {
        step: 2,
        updates: 6,
        updates_per_s: 1.5,
        last_eval: None,
        best_return: None,
        evaluating: None,
    })
    .unwrap();
    let path = dir.join("worker.sh");
    std::fs::write(
        &path,
        format!("#!/bin/sh\necho \"args: $*\" >&2\necho 'not json'\necho '{progress}'\necho boom >&2\nexit 3\n"),
    )
    .unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    path
}

/// With a child binary every cell runs in a process of it, on the spec
/// copy, its progress lines reaching the caller (other output ignored) and
/// its stderr the cell's log, whose last line names a failure.
#[cfg(unix)]
#[test]
fn cells_run_in_child_processes_of_the_given_binary() {
    let root = absent_temp_dir("exec-child");
    let data = root.join("given");
    std::fs::create_dir_all(&data).unwrap();
    let text = tiny_sweep_spec(&root.join("out"), TINY_VARIANTS).replace(
        "kind = \"expert\"\nepisodes = [2]",
        &format!(
            "kind = \"path\"\nname = \"given\"\npath = \"{}\"",
            data.display()
        ),
    );
    let grid = Grid::new(SweepSpec::from_toml_str(&text, "t").unwrap(), "t").unwrap();
    let schedule = Schedule {
        workers: Some(1),
        threads: Some(1),
        child_binary: Some(failing_worker(&root)),
    };
    let mut progress = Vec::new();
    let mut starting = None;
    let outcome = execute(&grid, &schedule, |event| match event {
        SweepEvent::RunsStarting { runs, workers, .. } => starting = Some((runs, workers)),
        SweepEvent::Pool(PoolEvent::Progress { progress: p, .. }) => progress.push(p.clone()),
        _ => {}
    })
    .unwrap();
    assert_eq!(starting, Some((4, 1)));
    assert_eq!(progress.iter().map(|p| p.step).collect::<Vec<_>>(), [2; 4]);
    assert_eq!((outcome.completed, outcome.failed.len()), (0, 4));
    let (index, message) = &outcome.failed[1];
    assert_eq!(message, "worker exited with exit status: 3: boom");
    let log = std::fs::read_to_string(grid.cells[*index].log_path(&grid.root)).unwrap();
    let copy = grid.root.join(SPEC_COPY);
    assert!(
        log.contains(&format!(
            "args: sweep {} --only-index {index} --threads 1 --worker",
            copy.display()
        )),
        "{log}"
    );
    assert!(copy.is_file() && grid.root.join(crate::sweep::MANIFEST_FILE).is_file());
    std::fs::remove_dir_all(&root).unwrap();
}
