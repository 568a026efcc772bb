"""The Python package against Gymnasium's checker and against the Rust side.

Needs the `equirl` binary of the same checkout (`cargo build --release`; found
at target/release/equirl, or $EQUIRL_BIN) for the comparisons with
`equirl sim rollout`, `train` and `eval`.
"""

import json
import os
import pathlib
import subprocess

import gymnasium as gym
import numpy as np
import pytest
import xxhash
from gymnasium.utils.env_checker import check_env

import equirl

ROOT = pathlib.Path(__file__).resolve().parents[3]
BIN = os.environ.get("EQUIRL_BIN", str(ROOT / "target" / "release" / "equirl"))
H = 32


def equirl_cli(*args: str) -> str:
    out = subprocess.run([BIN, *args], check=True, capture_output=True, text=True)
    return out.stdout


def digest(obs: np.ndarray) -> str:
    return format(xxhash.xxh3_64_intdigest(np.ascontiguousarray(obs, dtype="<f4").tobytes()), "016x")


@pytest.mark.parametrize("task", list(equirl.TASKS))
def test_gymnasium_checker_passes(task):
    env = gym.make(equirl.TASKS[task], obs_size=H, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    obs, info = env.reset(seed=3)
    assert obs.shape == (2, H, H) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    assert set(info) >= {"holding", "success", "episode_step"}
    frame = env.render()
    assert frame.shape == (H, H, 3) and frame.dtype == np.uint8


@pytest.mark.parametrize("task", list(equirl.TASKS))
def test_episodes_equal_the_rust_rollout_bit_for_bit(task):
    rust = json.loads(equirl_cli("sim", "rollout", "--task", task, "--obs-size", str(H),
                                 "--episodes", "3", "--seed", "40", "--threads", "1", "--json"))
    env = equirl.make(task, obs_size=H)
    for ep in rust["episodes"]:
        obs, _ = env.reset(seed=ep["seed"])
        assert digest(obs) == ep["first_obs_xxh3"]
        ret, discount, steps, terminated = 0.0, 1.0, 0, False
        while True:
            obs, reward, terminated, truncated, _ = env.step(env.unwrapped.expert_action())
            ret += discount * reward
            discount *= 0.99
            steps += 1
            if terminated or truncated:
                break
        assert steps == ep["length"]
        assert terminated == ep["success"]
        assert abs(ret - ep["return"]) < 1e-12
        assert digest(obs) == ep["last_obs_xxh3"]


@pytest.mark.parametrize("task", list(equirl.TASKS))
def test_the_expert_succeeds_from_python(task):
    venv = equirl.make_vec(task, 10, obs_size=H)
    venv.reset(seed=0)
    finished, successes = 0, 0
    while finished < 50:
        _, _, terminated, truncated, _ = venv.step(venv.expert_actions())
        done = terminated | truncated
        finished += int(done.sum())
        successes += int(terminated.sum())
    assert successes / finished >= 0.98


def test_a_vector_env_matches_single_envs():
    n, seed = 8, 11
    venv = equirl.make_vec("block_stacking", n, obs_size=H, threads=2)
    obs, _ = venv.reset(seed=seed)
    singles = [equirl.make("block_stacking", obs_size=H) for _ in range(n)]
    for k, env in enumerate(singles):
        o, _ = env.reset(seed=seed + k)
        np.testing.assert_array_equal(o, obs[k])
    rng = np.random.default_rng(5)
    for _ in range(60):
        actions = rng.uniform(-1, 1, size=(n, 5)).astype(np.float32)
        obs, rewards, terminated, truncated, info = venv.step(actions)
        for k, env in enumerate(singles):
            o, r, term, trunc, _ = env.step(actions[k])
            assert (r, term, trunc) == (rewards[k], terminated[k], truncated[k])
            if term or trunc:
                np.testing.assert_array_equal(o, info["final_obs"][k])
                break
            np.testing.assert_array_equal(o, obs[k])
        else:
            continue
        break  # an episode ended: the seeds of the next ones are the vector env's own


def test_a_trained_policy_acts_as_the_rust_eval(tmp_path):
    """Greedy actions equal `equirl eval`'s on the same observations, step by step."""
    data, run = tmp_path / "data", tmp_path / "run"
    summary = equirl.collect_expert("block_in_bowl", 2, data, obs_size=H, threads=1)
    assert summary["episodes"] == 2
    assert equirl.dataset_info(data)["transitions"] == summary["transitions"]
    equirl_cli("train", "--preset", "tiny", "--algo", "bc", "--dataset", str(data),
               "--updates", "20", "--threads", "1", "--quiet", "--out", str(run))
    policy = equirl.load_policy(run)
    assert policy.obs_size == H and policy.task == "block_in_bowl" and policy.step == 20
    rust = json.loads(equirl_cli("eval", "--checkpoint", str(run), "--episodes", "2",
                                 "--seed-base", "7", "--envs", "1", "--threads", "1", "--json"))
    env = equirl.make("block_in_bowl", obs_size=H)
    result = rust["result"]
    for i, (ret, length) in enumerate(zip(result["returns"], result["lengths"])):
        obs, _ = env.reset(seed=7 + i)
        total, discount, steps = 0.0, 1.0, 0
        while True:
            action = policy(obs)
            assert action.shape == (5,) and np.all(np.abs(action) <= 1)
            # The same greedy action as the Rust evaluation took, bit for bit.
            np.testing.assert_array_equal(action, np.array(result["actions"][i][steps], dtype=np.float32))
            obs, reward, terminated, truncated, _ = env.step(action)
            total += discount * reward
            discount *= 0.99
            steps += 1
            if terminated or truncated:
                break
        assert steps == length
        assert abs(total - ret) < 1e-12
    batch = np.stack([env.reset(seed=s)[0] for s in range(3)])
    actions = policy(batch)
    assert actions.shape == (3, 5)
    np.testing.assert_array_equal(actions[1], policy(batch[1]))


def test_bad_input_raises_with_the_problem_named():
    env = equirl.make("drawer_opening", obs_size=H)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4, dtype=np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0, np.nan, 0, 0, 0], dtype=np.float32))
    with pytest.raises(ValueError, match="unknown task"):
        equirl.make("block_in_box")
    with pytest.raises(ValueError, match="unknown task"):
        equirl._equirl.Env("block_in_box")
    with pytest.raises(ValueError, match="view"):
        equirl.make("drawer_opening", view="side")
    venv = equirl.make_vec("drawer_opening", 2, obs_size=H)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 5), dtype=np.float32))
    with pytest.raises(RuntimeError, match="not a checkpoint"):
        equirl.load_policy("/nonexistent")
    with pytest.raises(ValueError, match="threads"):
        equirl.make_vec("drawer_opening", 2, threads=10**6)
