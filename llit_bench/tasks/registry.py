"""The task registry: every task card by id, and the gymnasium registration of llit-bench's envs."""

from __future__ import annotations

import importlib.util
from functools import cache

import gymnasium as gym

from ..errors import LlitError
from .card import TaskCard
from .gym_cards import GYM_CARDS
from .metaworld_cards import METAWORLD_TASK_NAMES, metaworld_card

TASKS: dict[str, TaskCard] = {}


def register_task(card: TaskCard) -> None:
    """Add a card to the registry (ids are unique)."""
    if card.id in TASKS:
        raise ValueError(f"task {card.id} is already registered")
    TASKS[card.id] = card


for _name in METAWORLD_TASK_NAMES:
    register_task(metaworld_card(_name))
for _card in GYM_CARDS:
    register_task(_card)


def register_envs() -> None:
    """Register `llit/metaworld-<task>-v3` with a string entry point (idempotent)."""
    for card in TASKS.values():
        if card.domain == "metaworld" and card.env_id not in gym.registry:
            gym.register(
                id=card.env_id,
                entry_point="llit_bench.envs.metaworld_env:MetaWorldTaskEnv",
                kwargs={"task_name": card.expert_kwargs["task_name"]},
                max_episode_steps=card.horizon,
                disable_env_checker=True,
            )


register_envs()


def list_tasks(domain: str | None = None) -> list[str]:
    """Registered task ids, optionally of one domain."""
    return sorted(t for t, c in TASKS.items() if domain is None or c.domain == domain)


def get_task(task_id: str) -> TaskCard:
    """The card of `task_id`; a bare name like `hammer-v3` works when it is unambiguous."""
    if task_id in TASKS:
        return TASKS[task_id]
    matches = [t for t in TASKS if t.split("/", 1)[1] == task_id]
    if len(matches) == 1:
        return TASKS[matches[0]]
    close = [t for t in TASKS if task_id.lower() in t.lower()]
    hint = f"did you mean {', '.join(close[:5])}?" if close else "run `llit-bench tasks` to list all"
    raise LlitError(f"unknown task {task_id!r}: {hint} (domains: {', '.join(sorted({c.domain for c in TASKS.values()}))})")


@cache
def domain_available(domain: str) -> bool:
    """Whether the packages a domain needs are importable (Box2D may fail to build on some machines)."""
    needs = {"metaworld": "metaworld", "mujoco": "mujoco", "box2d": "Box2D", "classic": "gymnasium"}
    return importlib.util.find_spec(needs.get(domain, "gymnasium")) is not None


def card_for_env_id(env_id: str) -> TaskCard | None:
    """The card whose gymnasium id is `env_id` (used to accept external Minari datasets)."""
    for card in TASKS.values():
        if card.env_id == env_id:
            return card
    return None
