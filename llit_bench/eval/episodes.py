"""The fixed evaluation episodes of a protocol: disjoint from every collection episode.

Meta-World: goal indices 40-49 (collection only ever uses 0-39) of `MT1(task, seed=EVAL_TASK_SEED + s)`.
Other tasks: `reset(seed=EVAL_SEED_BASE + 1000 * s + j)`; collection seeds stay below EVAL_SEED_BASE.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..collect.rollout import EVAL_SEED_BASE
from ..envs.metaworld_env import EVALUATION_GOALS
from ..tasks import get_task

EVAL_TASK_SEED = 10_000_000  # far above any collection task seed (seed * 1000 + i // 40 <= 9_999_999)


@dataclass(frozen=True)
class EvalEpisode:
    task_index: int
    task_id: str
    seed: int
    options: dict | None
    horizon: int


def evaluation_episodes(task_ids: list[str], episodes_per_task: int, eval_seed: int, horizon: int | None) -> list[EvalEpisode]:
    """Every task of the sequence (first occurrence order), `episodes_per_task` fixed episodes each."""
    out = []
    for i, tid in enumerate(task_ids):
        card = get_task(tid)
        # the protocol's horizon is Continual World's cap for Meta-World; other tasks keep their own
        h = min(horizon, card.horizon) if horizon and card.domain == "metaworld" else card.horizon
        for j in range(episodes_per_task):
            if card.domain == "metaworld":
                n = len(EVALUATION_GOALS)
                options = {"task_seed": EVAL_TASK_SEED + eval_seed * 100 + j // n, "goal_index": EVALUATION_GOALS[j % n]}
                out.append(EvalEpisode(i, tid, EVAL_SEED_BASE + j, options, h))
            else:
                out.append(EvalEpisode(i, tid, EVAL_SEED_BASE + 1000 * eval_seed + j, None, h))
    return out
