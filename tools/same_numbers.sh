#!/usr/bin/env bash
# Same seed, same numbers: runs a fixed set of small jobs with one `equirl`
# binary into OUT, so that a refactor can be checked against the build before
# it (`tools/same_numbers.sh BIN_BEFORE /tmp/before; tools/same_numbers.sh
# BIN_AFTER /tmp/after; tools/same_numbers.sh --compare /tmp/before /tmp/after`).
#
# The jobs: a tiny-preset sweep (expert datasets, BC / IQL / CQL on CNN and
# equivariant nets, 2 seeds), a cpu-preset 200-update Equi-IQL and Equi-CQL
# train, and a tiny-preset online SACfD run stopped and resumed. Everything
# runs with 1 thread. `--compare` diffs every metrics.csv and summary.json
# with the wall-clock fields (`time/*` columns, `*_s` keys) blanked: they are
# the only values allowed to differ.
set -euo pipefail

if [[ "${1:-}" == "--compare" ]]; then
  before=$2 after=$3
  python3 - "$before" "$after" <<'EOF'
import csv, json, pathlib, sys
before, after = map(pathlib.Path, sys.argv[1:3])
def files(root):
    return sorted(p.relative_to(root) for p in root.rglob("*")
                  if p.name in ("metrics.csv", "summary.json"))
def scrub_json(v):
    if isinstance(v, dict):
        return {k: (None if k.endswith("_s") or k.startswith("time") else scrub_json(x))
                for k, x in v.items()}
    if isinstance(v, list):
        return [scrub_json(x) for x in v]
    return v
def load(path):
    if path.suffix == ".json":
        return scrub_json(json.loads(path.read_text()))
    rows = list(csv.reader(path.open()))
    keep = [i for i, name in enumerate(rows[0]) if not name.startswith("time/")]
    return [[r[i] for i in keep] for r in rows]
a, b = files(before), files(after)
if a != b:
    sys.exit(f"different files:\n  only before: {sorted(set(a) - set(b))}\n"
             f"  only after: {sorted(set(b) - set(a))}")
bad = [str(p) for p in a if load(before / p) != load(after / p)]
if bad:
    sys.exit("different numbers in:\n  " + "\n  ".join(bad))
print(f"same numbers: {len(a)} files (metrics.csv, summary.json) equal but for time fields")
EOF
  exit
fi

bin=$(realpath "$1") out=$2
here=$(cd "$(dirname "$0")" && pwd)
rm -rf "$out" && mkdir -p "$out"
cd "$out"

cp "$here/same_numbers.toml" tiny.toml
"$bin" sweep tiny.toml --workers 1 --threads 1 --quiet >sweep.log 2>&1

"$bin" collect expert --task block_in_bowl --obs-size 32 --episodes 5 --threads 1 --out cpu-data >/dev/null 2>&1
for algo in iql cql; do
  "$bin" train --preset cpu --algo "$algo" --dataset cpu-data --out "cpu-$algo" \
    --updates 200 --eval-every 100 --threads 1 --quiet >/dev/null 2>&1
done

# Online: stopped at 40 env steps, resumed to 80 (exact resume is part of the contract).
"$bin" collect suboptimal --preset tiny --task block_in_bowl --threshold 100 --episodes 1 \
  --run-dir online --out online-data --max-env-steps 40 --threads 1 >/dev/null 2>&1 || true
"$bin" collect suboptimal --preset tiny --task block_in_bowl --threshold 100 --episodes 1 \
  --run-dir online --out online-data --max-env-steps 80 --threads 1 --resume >/dev/null 2>&1 || true
echo "wrote $out"
