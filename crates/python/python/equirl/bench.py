"""Env steps per second from Python, single env and vector env, against the
same loop in Rust alone: ``python -m equirl.bench [--obs-size 128] [--steps N]``.

Every figure steps with the same fixed table of random actions (row t % 64 at
step t), so the three measure the same work; the vector figure is compared
with Rust's (target: at least 80 %). BulletArm on this project's machine runs
16-24 steps/s (../shared/reference).
"""

import argparse
import time

import numpy as np

import equirl
from equirl import _equirl

BULLETARM = "16-24 env steps/s (BulletArm, one process, this machine; ../shared/reference)"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="block_in_bowl")
    p.add_argument("--obs-size", type=int, default=128)
    p.add_argument("--steps", type=int, default=400, help="vector steps per figure")
    p.add_argument("--envs", type=int, default=8)
    p.add_argument("--threads", type=int, default=0, help="0: one per core")
    args = p.parse_args()
    table = np.random.default_rng(0).uniform(-1, 1, size=(64, 5)).astype(np.float32)

    env = equirl.make(args.task, obs_size=args.obs_size)
    env.reset(seed=0)
    n = args.steps * 2
    start = time.perf_counter()
    for t in range(n):
        _, _, terminated, truncated, _ = env.step(table[t % 64])
        if terminated or truncated:
            env.reset(seed=t)
    single = n / (time.perf_counter() - start)

    venv = equirl.make_vec(args.task, args.envs, obs_size=args.obs_size, threads=args.threads)
    venv.reset(seed=0)
    start = time.perf_counter()
    for t in range(args.steps):
        venv.step(np.broadcast_to(table[t % 64], (args.envs, 5)))
    vector = args.steps * args.envs / (time.perf_counter() - start)
    rust = _equirl.bench_vec_env(args.task, args.envs, args.steps, table,
                                 obs_size=args.obs_size, threads=args.threads)

    print(f"{args.task} at {args.obs_size} px, random actions")
    print(f"  Python, one env            {single:8.0f} env steps/s")
    print(f"  Python, vector of {args.envs:<3d}     {vector:8.0f} env steps/s "
          f"({vector / rust:.0%} of Rust's; target >= 80 %)")
    print(f"  Rust alone, vector of {args.envs:<3d} {rust:8.0f} env steps/s")
    print(f"  for scale: {BULLETARM}")


if __name__ == "__main__":
    main()
