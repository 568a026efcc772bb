#!/usr/bin/env bash
# Keeps a sweep's finished runs in the repository, without their weights, so a
# sweep that outlasts one machine can go on on the next.
#
#   tools/sweep_archive.sh save    ROOT ARCHIVE [DATA]  # complete runs of ROOT -> ARCHIVE
#   tools/sweep_archive.sh restore ARCHIVE ROOT [DATA]  # ARCHIVE's runs -> ROOT (never overwrites)
#
# `save` copies, for every run under ROOT whose summary.json says "complete", the
# small files that `equirl report` and the sweep's cell status read (run.json,
# config.json, summary.json, metrics.csv, metrics.jsonl), plus ROOT's sweep.json
# and spec.toml. Checkpoints, the best policy's weights, replay buffers, logs and
# lock files stay behind: a restored complete cell is skipped by `equirl sweep`
# (its summary is complete at its update count) and reported by `equirl report`,
# but it cannot be extended to more updates or evaluated again (no weights).
# Runs still training are not archived: on the next machine they start over.
#
# DATA (optional) is the sweep's `datasets_dir`: `save` also packs its datasets
# (every Minari dataset directory, not the SACfD runs that made them) into
# ARCHIVE/datasets.tar.xz, and `restore` unpacks the ones DATA lacks,
# so the remaining cells train on the very datasets the archived ones did
# (collection is deterministic, but a later build may round differently).
#
# `restore` copies the archive's runs into ROOT, leaving alone any run directory
# that already exists there, so it is safe to run before every resumed sweep:
#
#   tools/sweep_archive.sh restore experiments/results/cpu-suboptimal-10/runs runs/cpu/suboptimal_10 data/cpu
#   equirl sweep experiments/cpu/suboptimal_10.toml
#   tools/sweep_archive.sh save runs/cpu/suboptimal_10 experiments/results/cpu-suboptimal-10/runs data/cpu
set -euo pipefail

usage() {
    sed -n '2,9p' "$0" >&2
    exit 2
}

[[ $# -eq 3 || $# -eq 4 ]] || usage
mode=$1 from=${2%/} to=${3%/} data=${4:-}
data=${data%/}
[[ -d $from ]] || { echo "sweep_archive: $from is not a directory" >&2; exit 1; }

files=(run.json config.json summary.json metrics.csv metrics.jsonl)

# Every run directory under $1: the directories holding a summary.json.
run_dirs() {
    find "$1" -name summary.json -printf '%h\n' | sort
}

case $mode in
save)
    saved=0 skipped=0
    while IFS= read -r dir; do
        rel=${dir#"$from"/}
        if ! grep -q '"status": *"complete"' "$dir/summary.json"; then
            skipped=$((skipped + 1))
            continue
        fi
        mkdir -p "$to/$rel"
        for f in "${files[@]}"; do
            if [[ -f $dir/$f ]]; then
                # Temp + rename: an interrupted save leaves no half-written file.
                cp "$dir/$f" "$to/$rel/.$f.tmp"
                mv "$to/$rel/.$f.tmp" "$to/$rel/$f"
            fi
        done
        saved=$((saved + 1))
    done < <(run_dirs "$from")
    for f in sweep.json spec.toml; do
        if [[ -f $from/$f ]]; then
            cp "$from/$f" "$to/.$f.tmp"
            mv "$to/.$f.tmp" "$to/$f"
        fi
    done
    echo "sweep_archive: saved $saved complete runs of $from to $to ($skipped not complete, left out)"
    if [[ -n $data ]]; then
        # A Minari dataset D has D/data/metadata.json (its episodes D/data/N/metadata.json).
        mapfile -t sets < <(find "$data" -path '*/data/metadata.json' -printf '%h\n' | xargs -r -n1 dirname | sort)
        if [[ ${#sets[@]} -gt 0 ]]; then
            tar -cf - "${sets[@]}" | xz -6 -T1 > "$to/.datasets.tar.xz.tmp"
            mv "$to/.datasets.tar.xz.tmp" "$to/datasets.tar.xz"
        fi
        echo "sweep_archive: packed ${#sets[@]} datasets of $data into $to/datasets.tar.xz"
    fi
    ;;
restore)
    restored=0 kept=0
    while IFS= read -r dir; do
        rel=${dir#"$from"/}
        if [[ -e $to/$rel ]]; then
            kept=$((kept + 1))
            continue
        fi
        mkdir -p "$to/$rel"
        cp "$dir"/* "$to/$rel/"
        restored=$((restored + 1))
    done < <(run_dirs "$from")
    echo "sweep_archive: restored $restored runs of $from into $to ($kept already there, left alone)"
    if [[ -n $data && -f $from/datasets.tar.xz ]]; then
        # The archive holds paths as saved (DATA/...), relative to the repository root.
        tar -xJf "$from/datasets.tar.xz" --skip-old-files
        echo "sweep_archive: unpacked the datasets of $from/datasets.tar.xz that $data lacked"
    fi
    ;;
*)
    usage
    ;;
esac
