"""The task card: everything llit-bench knows about one task, as a frozen, JSON-serialisable dataclass."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

DescriptionLevel = Literal["space", "task"]
DESCRIPTION_LEVELS: tuple[DescriptionLevel, ...] = ("space", "task")


@dataclass(frozen=True)
class SuccessRule:
    """How an episode is judged a success.

    `kind="info"`: `info[key]` is true at any step of the episode (Meta-World, as in Continual World).
    `kind="return"`: the undiscounted episode return is at least `threshold`.
    """

    kind: Literal["info", "return"]
    key: str = "success"
    threshold: float | None = None

    def judge(self, info_seen: bool, episode_return: float) -> bool:
        """One episode's success from what a rule looks at: whether `info[key]` was ever true, and the return."""
        if self.kind == "info":
            return bool(info_seen)
        return float(episode_return) >= self.threshold

    def of_episode(self, rewards: Any, flags: Any | None, within: int | None = None) -> bool:
        """The rule on a stored episode: `rewards` (T,) and `flags` (T + 1,) of `info[key]` from the reset
        on (None when not recorded: never a success under an info rule), over its first `within` steps."""
        h = len(rewards) if within is None else within
        seen = flags is not None and bool(np.asarray(flags)[1 : h + 1].any())
        return self.judge(seen, float(np.asarray(rewards, dtype=np.float64)[:h].sum()))

    def describe(self) -> str:
        if self.kind == "info":
            return f'info["{self.key}"] is true at any step'
        return f"episode return >= {self.threshold:g}"


@dataclass(frozen=True)
class TaskCard:
    """One task of llit-bench.

    Attributes:
        id: `domain/name-vN`, e.g. `metaworld/hammer-v3` or `classic/CartPole-v1`.
        domain: `metaworld`, `classic`, `box2d` or `mujoco`.
        env_id: the gymnasium id to build it with; registered with a string entry point, so Minari
            can store the spec and `recover_environment()` rebuilds it.
        env_kwargs: JSON-serialisable kwargs for `gym.make(env_id, **env_kwargs)`.
        horizon: episode length used for collection and evaluation (the env's time limit).
        success: the success rule.
        reward_scale: returns are divided by this so that one target return (about 1 for an
            expert) serves every task; chosen per task from the reward's range, stated here.
        reward_threshold: gymnasium's `reward_threshold` (mean return that counts as solved), if any.
        expert: `module:Class` of the expert policy; `expert_kwargs` its JSON kwargs.
        obs_descriptions: one text per observation dimension, per level (`space`, `task`).
        action_descriptions: one text per action dimension (per action for discrete spaces), per level.
        summary: one sentence on what the task is, from the environment's documentation.
        requirements: pip-style requirements to rebuild the env.
        notes: caveats (e.g. known weak experts).
    """

    id: str
    domain: str
    env_id: str
    horizon: int
    success: SuccessRule
    reward_scale: float
    expert: str
    obs_descriptions: dict[str, tuple[str, ...]]
    action_descriptions: dict[str, tuple[str, ...]]
    summary: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    expert_kwargs: dict[str, Any] = field(default_factory=dict)
    reward_threshold: float | None = None
    discrete_actions: bool = False
    requirements: tuple[str, ...] = ()
    notes: str = ""

    @property
    def name(self) -> str:
        """The part after the domain, e.g. `hammer-v3`."""
        return self.id.split("/", 1)[1]

    def descriptions(self, level: DescriptionLevel) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """(Des_O, Des_A) at a description level."""
        if level not in DESCRIPTION_LEVELS:
            raise ValueError(f"unknown description level {level!r}; use one of {DESCRIPTION_LEVELS}")
        return self.obs_descriptions[level], self.action_descriptions[level]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; `TaskCard.from_dict(card.to_dict()) == card`."""
        d = dataclasses.asdict(self)
        d["obs_descriptions"] = {k: list(v) for k, v in self.obs_descriptions.items()}
        d["action_descriptions"] = {k: list(v) for k, v in self.action_descriptions.items()}
        d["requirements"] = list(self.requirements)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TaskCard:
        d = dict(d)
        d["success"] = SuccessRule(**d["success"])
        d["obs_descriptions"] = {k: tuple(v) for k, v in d["obs_descriptions"].items()}
        d["action_descriptions"] = {k: tuple(v) for k, v in d["action_descriptions"].items()}
        d["requirements"] = tuple(d.get("requirements", ()))
        return cls(**d)
