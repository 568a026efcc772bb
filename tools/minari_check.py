#!/usr/bin/env python3
"""Check that an equirl dataset loads with Minari's arrow backend and plain pyarrow.

Usage:
    python tools/minari_check.py DATASET_DIR

DATASET_DIR is what `equirl collect expert --out DATASET_DIR` wrote (it holds
data/metadata.json). The script links it into a temporary MINARI_DATASETS_PATH
under its dataset id, loads it with `minari.load_dataset`, iterates every
episode, checks shapes, dtypes, value ranges and flags against the metadata,
re-reads one episode file with pyarrow alone, and prints shapes and returns.
It exits non-zero on the first failed check.

Both views are checked: top-down observations are (depth, holding), depth in
[0, 0.32] m; side-view ones (`equirl.view = "side"`) are (R, G, B, depth,
holding), colour in [0, 1] and depth, the linearised distance along the view
axis, within the camera's [near, far] = [0.1, 3] m.

It also recomputes the length and XXH3-64 of every file listed in the
metadata's `equirl.checksums` (with the `xxhash` package, when installed), so
the digests equirl writes are checked by an independent implementation.

Needs `pip install "minari[arrow]" pillow` (minari 0.5.x imports PIL in its
arrow storage), and `xxhash` for the checksum check. Not used by the build or
the tests.
"""

import argparse
import json
import os
import pathlib
import sys
import tempfile

import numpy as np

GAMMA = 0.99
DEPTH_MAX = np.float32(0.32)
SIDE_NEAR, SIDE_FAR = np.float32(0.1), np.float32(3.0)

# Per view: channel count, index of the depth channel, its range, and the
# colour channels (the holding flag is always the last channel).
VIEWS = {
    "top_down": dict(channels=2, depth=0, depth_range=(0.0, DEPTH_MAX), colour=()),
    "side": dict(channels=5, depth=3, depth_range=(SIDE_NEAR, SIDE_FAR), colour=(0, 1, 2)),
}


def check(cond, message):
    if not cond:
        print(f"FAILED: {message}", file=sys.stderr)
        sys.exit(1)


def discounted(rewards):
    return float(sum(r * GAMMA**t for t, r in enumerate(rewards)))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset_dir", type=pathlib.Path)
    args = parser.parse_args()
    root = args.dataset_dir.resolve()
    meta = json.loads((root / "data" / "metadata.json").read_text())
    dataset_id = meta["dataset_id"]
    ours = meta["equirl"]
    h = ours["obs_size"]
    # Datasets written before the side view have no `view`: top-down.
    view_name = ours.get("view", "top_down").replace("-", "_")
    check(view_name in VIEWS, f"unknown view {view_name!r} (expected one of {sorted(VIEWS)})")
    view = VIEWS[view_name]
    c, d = view["channels"], view["depth"]
    lo, hi = view["depth_range"]

    with tempfile.TemporaryDirectory() as tmp:
        link = pathlib.Path(tmp, dataset_id)
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(root, target_is_directory=True)
        os.environ["MINARI_DATASETS_PATH"] = tmp
        import minari
        import pyarrow.ipc

        check(dataset_id in minari.list_local_datasets(), f"{dataset_id} not listed by minari")
        ds = minari.load_dataset(dataset_id)
        print(f"minari {minari.__version__}: loaded {ds.spec.dataset_id}")
        print(f"  storage            {type(ds.storage).__name__} (data_format {meta['data_format']})")
        space = ds.observation_space
        print(f"  observation space  {type(space).__name__}{space.shape} {space.dtype}, "
              f"view {view_name}, depth high {space.high[d].max()} / holding high {space.high[-1].max()}")
        print(f"  action space       {ds.action_space}")
        print(f"  episodes / steps   {ds.total_episodes} / {ds.total_steps}")
        print(f"  task / policy      {ours['task']} / {meta['algorithm_name']}")
        check(type(ds.storage).__name__ == "ArrowStorage", "not read by the arrow backend")
        check(ds.observation_space.shape == (c, h, h), "observation space shape")
        check(ds.action_space.shape == (5,), "action space shape")

        returns, lengths, successes, steps = [], [], 0, 0
        for ep in ds.iterate_episodes():
            t = len(ep.actions)
            obs = np.asarray(ep.observations)
            check(obs.shape == (t + 1, c, h, h) and obs.dtype == np.float32, f"episode {ep.id}: observations {obs.shape} {obs.dtype}")
            check(ep.actions.shape == (t, 5) and ep.actions.dtype == np.float32, f"episode {ep.id}: actions {ep.actions.shape}")
            check(len(ep.rewards) == t and len(ep.terminations) == t and len(ep.truncations) == t, f"episode {ep.id}: step arrays")
            check(np.all((obs[:, d] >= lo) & (obs[:, d] <= hi)), f"episode {ep.id}: depth outside [{lo}, {hi}]")
            for k in view["colour"]:
                check(np.all((obs[:, k] >= 0) & (obs[:, k] <= 1)), f"episode {ep.id}: colour channel {k} outside [0, 1]")
            flags = obs[:, -1, 0, 0]
            check(np.all(obs[:, -1] == flags[:, None, None]), f"episode {ep.id}: holding channel not constant")
            check(np.array_equal(ep.infos["holding"], flags == 1.0), f"episode {ep.id}: infos.holding disagrees with channel {c - 1}")
            check(np.all(np.abs(ep.actions) <= 1.0), f"episode {ep.id}: action outside [-1, 1]")
            check(bool(ep.terminations[-1] or ep.truncations[-1]), f"episode {ep.id}: last step does not end the episode")
            check(not np.any(ep.terminations[:-1] | ep.truncations[:-1]), f"episode {ep.id}: episode ends early")
            returns.append(discounted(ep.rewards))
            lengths.append(t)
            successes += int(ep.terminations[-1])
            steps += t
            seed = next(iter(ds.storage.get_episode_metadata([ep.id])))["seed"]
            print(
                f"  episode {ep.id:3d}  seed {seed:6d}  T {t:3d}  obs {obs.shape}  "
                f"return {returns[-1]:.4f}  {'success' if ep.terminations[-1] else 'truncated'}"
            )
        check(steps == ds.total_steps, "total_steps disagrees with the episodes")
        mean_return = float(np.mean(returns))
        check(abs(mean_return - ours["mean_return"]) < 1e-9, "mean return disagrees with the Rust side's")
        print(f"  mean length        {np.mean(lengths):.2f} (median {np.median(lengths):.1f})")
        print(f"  mean return        {mean_return:.4f} (γ = {GAMMA}; metadata says {ours['mean_return']:.4f})")
        print(f"  success rate       {successes / len(lengths):.3f}")

        sums = ours.get("checksums", {})
        try:
            import xxhash
        except ImportError:
            xxhash = None
        if sums and xxhash is not None:
            for name, digest in sums.items():
                data = (root / "data" / name).read_bytes()
                check(len(data) == digest["bytes"], f"{name}: {len(data)} bytes, metadata says {digest['bytes']}")
                check(xxhash.xxh3_64_hexdigest(data) == digest["xxh3"], f"{name}: XXH3-64 disagrees with the metadata")
            print(f"xxhash {xxhash.VERSION}: {len(sums)} files match equirl.checksums (length and XXH3-64)")
        elif sums:
            print(f"  ({len(sums)} checksums recorded; pip install xxhash to check them)")
        else:
            print("  (no checksums recorded: a dataset written before they were)")

        # Plain pyarrow, without minari: the episode file is an Arrow IPC file.
        path = root / "data" / "0" / "part-0.arrow"
        table = pyarrow.ipc.open_file(path).read_all()
        first = np.asarray(table["observations"][0].values).reshape(c, h, h)
        check(np.array_equal(first, np.asarray(ds[0].observations)[0]), "pyarrow and minari disagree")
        print(f"pyarrow {pyarrow.__version__}: {path.relative_to(root)} has {table.num_rows} rows, columns {table.column_names}")
        print("OK")


if __name__ == "__main__":
    main()
