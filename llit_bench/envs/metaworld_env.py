"""A Meta-World v3 task as a plain gymnasium env with explicit, reproducible goals.

Why not `gym.make("Meta-World/MT1", ...)`: Meta-World registers a lambda entry point that
gymnasium cannot serialise (so Minari cannot store the spec), and `reset(seed=...)` is ignored.
Here the goal is chosen explicitly: `MT1(name, seed=task_seed)` draws 50 goal configurations, and
`reset(options={"goal_index": k, "task_seed": s})` sets `train_tasks[k]` of that draw. With the goal
fixed, an episode is deterministic. Which goals collection and evaluation use: `seeds.py`.
"""

from __future__ import annotations

import os
import pickle
from functools import lru_cache
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from .seeds import N_GOALS


def goal_cache_dir() -> Path:
    """Where drawn goals are kept across processes (LLIT_GOAL_CACHE, default ~/.cache/llit-bench/metaworld-goals)."""
    return Path(os.environ.get("LLIT_GOAL_CACHE", Path.home() / ".cache" / "llit-bench" / "metaworld-goals"))


@lru_cache(maxsize=64)
def goal_tasks(task_name: str, task_seed: int) -> tuple:
    """The 50 `metaworld.Task`s that `MT1(task_name, seed=task_seed)` draws.

    Drawing them resets the env 50 times (about 2 s), and every process that builds an env of the
    task needs them: an evaluation's workers, a collection's, each test. So they are kept per
    process and on disk, by Meta-World version, task and seed; the draw is deterministic, so a kept
    draw is the draw. An unreadable file is drawn again and replaced."""
    import metaworld
    from metaworld import Task

    path = goal_cache_dir() / f"metaworld-{_version()}" / f"{task_name}-{task_seed}.pkl"
    try:
        kept = pickle.loads(path.read_bytes())
        if isinstance(kept, tuple) and len(kept) == N_GOALS and all(isinstance(t, Task) and t.env_name == task_name for t in kept):
            return kept
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ValueError, TypeError):
        pass
    tasks = tuple(metaworld.MT1(task_name, seed=task_seed).train_tasks)
    try:
        from ..provenance import atomic_write_bytes

        atomic_write_bytes(path, pickle.dumps(tasks))
    except OSError:  # a read-only home: draw again next time
        pass
    return tasks


def _version() -> str:
    from importlib.metadata import version

    return version("metaworld")


class MetaWorldTaskEnv(gym.Env):
    """One Meta-World v3 task. Info holds only `success` (at reset too), so every step has the same keys."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 80}

    def __init__(self, task_name: str, task_seed: int = 0, goal_index: int = 0, render_mode: str | None = None):
        import metaworld

        if task_name not in metaworld.ALL_V3_ENVIRONMENTS:
            raise ValueError(f"unknown Meta-World task {task_name!r}")
        self.task_name = task_name
        self.task_seed = int(task_seed)
        self.goal_index = int(goal_index)
        self._env = metaworld.ALL_V3_ENVIRONMENTS[task_name](render_mode=render_mode)
        self._env.set_task(goal_tasks(task_name, self.task_seed)[self.goal_index])  # sets the observation space
        # Meta-World's own bounds are not reliable (reset observations fall outside them), so declare
        # an unbounded box of the same shape and dtype.
        inner = self._env.observation_space
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=inner.shape, dtype=inner.dtype)
        self.action_space = self._env.action_space
        self.render_mode = render_mode

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        self.task_seed = int(options.get("task_seed", self.task_seed))
        self.goal_index = int(options.get("goal_index", self.goal_index))
        if not 0 <= self.goal_index < N_GOALS:
            raise ValueError(f"goal_index must be in [0, {N_GOALS}), got {self.goal_index}")
        self._env.set_task(goal_tasks(self.task_name, self.task_seed)[self.goal_index])
        if seed is not None:
            self._env.seed(seed)
        obs, _ = self._env.reset()
        return obs, {"success": False}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        obs, reward, terminated, truncated, info = self._env.step(action)
        return obs, float(reward), bool(terminated), bool(truncated), {"success": bool(info["success"])}

    def render(self):
        return self._env.render()

    def close(self):
        self._env.close()
