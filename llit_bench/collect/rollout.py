"""Run episodes of a task into NumPy buffers: the inner loop of collection.

Seeds and goals of every episode come from `llit_bench.envs.seeds` (a function of the collection
seed and the episode index only, disjoint from evaluation's); the action-noise generator is
`default_rng([seed, index])`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from ..envs import collection_reset, make_env
from ..experts import make_expert
from ..tasks import TaskCard, get_task
from .qualities import choose_action, episode_quality


@dataclass(frozen=True)
class EpisodePlan:
    """What fixes one episode."""

    index: int
    seed: int
    quality: str
    options: dict[str, int] | None  # Meta-World: {"task_seed", "goal_index"}


def plan_episodes(card: TaskCard, quality: str, indices: range | list[int], seed: int) -> list[EpisodePlan]:
    """Deterministic plan of the episodes `indices` of a collection run."""
    plans = []
    for i in indices:
        q = episode_quality(quality, np.random.default_rng([seed, i, 1]))
        env_seed, options = collection_reset(seed, i, card.domain)
        plans.append(EpisodePlan(index=i, seed=env_seed, quality=q, options=options))
    return plans


def run_episode(env: gym.Env, card: TaskCard, expert, plan: EpisodePlan, seed: int) -> dict[str, Any]:
    """One episode; observations have one more row than actions (the final observation)."""
    horizon = env.spec.max_episode_steps
    obs, info = env.reset(seed=plan.seed, options=plan.options)
    expert.reset()
    rng = np.random.default_rng([seed, plan.index])
    observations = np.empty((horizon + 1, *env.observation_space.shape), dtype=env.observation_space.dtype)
    discrete = isinstance(env.action_space, gym.spaces.Discrete)
    actions = np.empty(
        (horizon,) if discrete else (horizon, *env.action_space.shape), dtype=np.int64 if discrete else env.action_space.dtype
    )
    rewards = np.empty(horizon, dtype=np.float64)
    terminations = np.zeros(horizon, dtype=bool)
    truncations = np.zeros(horizon, dtype=bool)
    track_success = card.success.kind == "info"
    success = np.zeros(horizon + 1, dtype=bool)
    observations[0] = obs
    t = 0
    while True:
        action = choose_action(plan.quality, expert(obs) if plan.quality != "random" else 0, env.action_space, rng)
        obs, reward, terminated, truncated, info = env.step(action)
        actions[t], rewards[t], observations[t + 1] = action, reward, obs
        terminations[t], truncations[t] = terminated, truncated
        if track_success:
            success[t + 1] = info[card.success.key]
        t += 1
        if terminated or truncated:
            break
    episode = {
        "id": plan.index,
        "seed": plan.seed,
        "options": {**(plan.options or {}), "quality": plan.quality},
        "observations": observations[: t + 1],
        "actions": actions[:t],
        "rewards": rewards[:t],
        "terminations": terminations[:t],
        "truncations": truncations[:t],
    }
    if track_success:
        episode["infos"] = {card.success.key: success[: t + 1]}
    return episode


def episode_success(card: TaskCard, episode: dict[str, Any]) -> bool:
    """The card's success rule applied to a collected episode."""
    return card.success.of_episode(episode["rewards"], episode.get("infos", {}).get(card.success.key))


_ENV_CACHE: dict[tuple[str, int], tuple[gym.Env, Any]] = {}


def cached_env_and_expert(card: TaskCard, horizon: int | None) -> tuple[gym.Env, Any]:
    """One env and expert per (task, horizon) per process: building a Meta-World env costs ~1 s."""
    key = (card.id, horizon or card.horizon)
    if key not in _ENV_CACHE:
        _ENV_CACHE[key] = (make_env(card, horizon), make_expert(card))
    return _ENV_CACHE[key]


def run_episodes(task_id: str, quality: str, indices: list[int], seed: int, horizon: int | None = None) -> list[dict[str, Any]]:
    """Collect the episodes `indices` of one task (a unit of work for a worker process)."""
    card = get_task(task_id)
    env, expert = cached_env_and_expert(card, horizon)
    return [run_episode(env, card, expert, plan, seed) for plan in plan_episodes(card, quality, indices, seed)]


def spaces_of(card: TaskCard, horizon: int | None = None) -> tuple[gym.Space, gym.Space]:
    """(observation space, action space) of a task, from the process's cached env."""
    env, _ = cached_env_and_expert(card, horizon)
    return env.observation_space, env.action_space
