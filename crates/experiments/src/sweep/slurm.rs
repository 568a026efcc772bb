//! A grid as a Slurm array job: one array task per cell, each running
//! `equirl sweep ROOT/spec.toml --only-index $SLURM_ARRAY_TASK_ID` into the
//! same layout as a local sweep, so resubmitting the script continues it.

use std::path::{Path, PathBuf};

use equirl_agents::io::write_atomic;

use super::exec::write_spec_copy;
use super::{Grid, LOGS_DIR, SweepError};

/// Writes the sbatch array script for `grid` to `script`, with `threads`
/// cpus per task and the `extra` `#SBATCH` options (`KEY=VALUE`, leading
/// dashes optional); `spec` is the spec file the grid came from (named in
/// the script's comment), `binary` the `equirl` binary the tasks run unless
/// `$EQUIRL` names another. Writes the manifest and the spec copy the tasks
/// read, and creates the log folder Slurm writes into.
pub fn write_slurm(
    grid: &Grid,
    spec: &Path,
    script: &Path,
    threads: usize,
    binary: &Path,
    extra: &[String],
) -> Result<(), SweepError> {
    grid.write_manifest()?;
    let copy = write_spec_copy(grid)?;
    // The tasks `cd` here, so the grid's relative paths resolve as they did
    // now wherever sbatch is run from.
    let cwd = std::env::current_dir().map_err(SweepError::CurrentDir)?;
    let logs = absolute(&cwd, &grid.root.join(LOGS_DIR));
    std::fs::create_dir_all(&logs).map_err(|e| SweepError::CreateDir {
        path: logs.clone(),
        source: e,
    })?;
    let mut text = String::new();
    text.push_str("#!/bin/bash\n");
    text.push_str(&format!("#SBATCH --job-name=equirl-{}\n", grid.name));
    text.push_str(&format!("#SBATCH --array=0-{}\n", grid.cells.len() - 1));
    text.push_str(&format!("#SBATCH --cpus-per-task={threads}\n"));
    text.push_str(&format!(
        "#SBATCH --output={}/slurm-%A_%a.out\n",
        logs.display()
    ));
    for opt in extra {
        let opt = opt.trim_start_matches('-');
        text.push_str(&format!("#SBATCH --{opt}\n"));
    }
    text.push_str(&format!(
        "# Written by `equirl sweep {} --slurm`: array task I trains grid cell I into the same\n\
         # layout as a local sweep ({}); finished cells are skipped, interrupted ones resume,\n\
         # so resubmitting the script continues the sweep. Expert datasets are collected by the\n\
         # first task that needs them. Set EQUIRL to use another binary.\n",
        spec.display(),
        grid.root.display()
    ));
    text.push_str("set -euo pipefail\n");
    text.push_str(&format!("cd {}\n", shell_quote(&cwd.display().to_string())));
    text.push_str(&format!(
        "EQUIRL=\"${{EQUIRL:-{}}}\"\n",
        binary.display().to_string().replace('"', "\\\"")
    ));
    // A GPU sweep names its device (ask the cluster for the GPU with
    // `--slurm-opt gres=gpu:1`); a CPU one writes the script it always did.
    let device = if grid.device.is_cpu() {
        String::new()
    } else {
        format!(" --device {}", grid.device)
    };
    text.push_str(&format!(
        "exec \"$EQUIRL\" sweep {} --only-index \"$SLURM_ARRAY_TASK_ID\" --threads {threads}{device} --quiet\n",
        shell_quote(&copy.display().to_string())
    ));
    write_atomic(script, text.as_bytes())?;
    Ok(())
}

fn absolute(cwd: &Path, path: &Path) -> PathBuf {
    if path.is_absolute() {
        path.to_path_buf()
    } else {
        cwd.join(path)
    }
}

/// Single-quotes a word for bash.
fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}
