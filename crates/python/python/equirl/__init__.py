"""equirl from Python: the three BulletArm-like manipulation tasks as Gymnasium
environments (simulated in Rust, thousands of steps per second), the scripted
expert, trained equirl policies, and expert collection into Minari datasets.

    import equirl
    env = equirl.make("block_in_bowl", obs_size=128)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.unwrapped.expert_action())

Reading datasets is Minari's job (``minari.load_dataset``); see the README.
"""

from __future__ import annotations

import json
import math
from typing import Any, Optional, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

from . import _equirl
from ._equirl import Policy

__all__ = [
    "TASKS",
    "EquirlEnv",
    "EquirlVectorEnv",
    "Policy",
    "make",
    "make_vec",
    "load_policy",
    "collect_expert",
    "dataset_info",
]

__version__ = _equirl.__version__

#: Task names, and the Gymnasium ids they are registered under.
TASKS = {
    "drawer_opening": "equirl/DrawerOpening-v0",
    "block_in_bowl": "equirl/BlockInBowl-v0",
    "block_stacking": "equirl/BlockStacking-v0",
}

#: Depth is clipped to [0, DEPTH_MAX] metres below the camera plane.
DEPTH_MAX = 0.32


def _spaces(obs_size: int) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    high = np.empty((2, obs_size, obs_size), dtype=np.float32)
    high[0] = DEPTH_MAX
    high[1] = 1.0
    obs_space = gym.spaces.Box(low=np.zeros_like(high), high=high, dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(5,), dtype=np.float32)
    return obs_space, action_space


def _check_view(view: str) -> None:
    if view != "top":
        raise ValueError(f"view {view!r}: only the gripper-centred top-down view ('top') exists")


class EquirlEnv(gym.Env):
    """One environment of a task: observations ``[2, H, H]`` float32 (channel 0
    depth in metres, channel 1 the holding flag tiled), actions ``(p, dx, dy,
    dz, dθ)`` in [-1, 1]. Reward 1 at success, which terminates; the time limit
    (``max_steps``) truncates. ``info`` holds ``holding``, ``success`` and
    ``episode_step``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        task: str = "block_in_bowl",
        obs_size: int = 128,
        drot: float = math.pi / 8,
        finger_model: str = "dynamic",
        max_steps: int = 50,
        view: str = "top",
        render_mode: Optional[str] = None,
    ):
        _check_view(view)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: expected None or 'rgb_array'")
        self._env = _equirl.Env(task, obs_size, drot, finger_model, max_steps)
        self.task = task
        self.render_mode = render_mode
        self.observation_space, self.action_space = _spaces(obs_size)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        # The scene seed: the given one, else drawn from the env's generator,
        # so a seeded env's later resets are reproducible too.
        scene = seed if seed is not None else int(self.np_random.integers(0, 2**63 - 1))
        obs, info = self._env.reset(scene)
        return obs, info

    def step(self, action):
        action = np.asarray(action, dtype=np.float32)
        obs, reward, terminated, truncated, info = self._env.step(action)
        return obs, float(reward), terminated, truncated, info

    def render(self):
        """The depth image in the reference 8-bit encoding, as ``[H, H, 3]`` uint8."""
        if self.render_mode != "rgb_array":
            return None
        gray = self._env.depth_u8()
        return np.repeat(gray[:, :, None], 3, axis=2)

    def expert_action(self) -> np.ndarray:
        """The scripted expert's action in the current state (float32 ``[5]``)."""
        return self._env.expert_action()


class EquirlVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` environments of one task stepped in parallel on Rust
    threads. Autoreset is Gymnasium's same-step mode: when an episode ends,
    ``step`` returns the next episode's first observation, and the finished
    episode's last one in ``info["final_obs"]`` (mask ``info["_final_obs"]``).
    With ``reset(seed=s)`` env k starts with scene seed s + k and the i-th
    later episode takes s + num_envs + i."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(
        self,
        task: str = "block_in_bowl",
        num_envs: int = 8,
        obs_size: int = 128,
        drot: float = math.pi / 8,
        finger_model: str = "dynamic",
        max_steps: int = 50,
        view: str = "top",
        threads: int = 0,
    ):
        _check_view(view)
        self._venv = _equirl.VecEnv(task, num_envs, obs_size, drot, finger_model, max_steps, threads)
        self.task = task
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(obs_size)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._np_random = None

    def reset(self, *, seed: Optional[int | Sequence[int]] = None, options: Optional[dict] = None):
        if seed is not None and not isinstance(seed, int):
            raise ValueError("seed must be one int (env k then uses seed + k)")
        super().reset(seed=seed)
        base = seed if seed is not None else int(self.np_random.integers(0, 2**63 - 1))
        obs, holding, success = self._venv.reset(base)
        mask = np.ones(self.num_envs, dtype=bool)
        return obs, {"holding": np.array(holding), "_holding": mask,
                     "success": np.array(success), "_success": mask}

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.float32)
        obs, rewards, terminated, truncated, holding, final = self._venv.step(actions)
        mask = np.ones(self.num_envs, dtype=bool)
        info: dict[str, Any] = {"holding": np.array(holding), "_holding": mask}
        done = np.array([f is not None for f in final])
        if done.any():
            final_obs = np.empty(self.num_envs, dtype=object)
            final_obs[:] = final
            info["final_obs"] = final_obs
            info["_final_obs"] = done
        return (obs, np.array(rewards, dtype=np.float64), np.array(terminated),
                np.array(truncated), info)

    def expert_actions(self) -> np.ndarray:
        """The expert's actions in every env's current state, ``[num_envs, 5]``."""
        return self._venv.expert_actions()


def make(task: str, obs_size: int = 128, drot: float = math.pi / 8,
         finger_model: str = "dynamic", view: str = "top", **kwargs) -> EquirlEnv:
    """One environment of ``task`` (a name of :data:`TASKS` or its id)."""
    return EquirlEnv(_task_name(task), obs_size=obs_size, drot=drot,
                     finger_model=finger_model, view=view, **kwargs)


def make_vec(task: str, num_envs: int, obs_size: int = 128, **kwargs) -> EquirlVectorEnv:
    """``num_envs`` environments of ``task`` stepped on Rust threads."""
    return EquirlVectorEnv(_task_name(task), num_envs=num_envs, obs_size=obs_size, **kwargs)


def _task_name(task: str) -> str:
    for name, env_id in TASKS.items():
        if task in (name, env_id, env_id.split("/")[1]):
            return name
    raise ValueError(f"unknown task {task!r}: expected one of {', '.join(TASKS)}")


def load_policy(checkpoint: str) -> Policy:
    """The greedy policy of an equirl checkpoint (a run directory, its ``best``
    folder or a ``checkpoints/step-N`` folder). ``policy(obs)`` maps float32
    ``[B, 2, H, H]`` (or ``[2, H, H]``) observations to ``[B, 5]`` (or ``[5]``)
    actions on the CPU."""
    return _equirl.load_policy(str(checkpoint))


def collect_expert(task: str, episodes: int, out: str, obs_size: int = 128, seed: int = 0,
                   protocol: str = "whole_episodes", threads: int = 0,
                   force: bool = False) -> dict:
    """Records expert episodes into a Minari dataset directory at ``out``, as
    ``equirl collect expert`` does; returns its summary."""
    return json.loads(_equirl.collect_expert(_task_name(task), episodes, str(out), obs_size,
                                             seed, protocol, threads, force))


def dataset_info(path: str) -> dict:
    """Validates the dataset at ``path`` (checksums included) and returns its summary."""
    return json.loads(_equirl.dataset_info(str(path)))


def _register() -> None:
    for name, env_id in TASKS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="equirl:EquirlEnv", kwargs={"task": name},
                         vector_entry_point="equirl:EquirlVectorEnv")


_register()
