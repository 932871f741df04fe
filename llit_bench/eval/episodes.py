"""The fixed evaluation episodes of a protocol: disjoint from every collection episode (the seeds
and goals are in `llit_bench.envs.seeds`)."""

from __future__ import annotations

from dataclasses import dataclass

from ..envs import evaluation_reset
from ..tasks import get_task


@dataclass(frozen=True)
class EvalEpisode:
    task_index: int
    task_id: str
    seed: int
    options: dict | None
    horizon: int


def evaluation_episodes(task_ids: list[str], episodes_per_task: int | list[int], eval_seed: int, horizon: int | None) -> list[EvalEpisode]:
    """Fixed episodes of every task of the sequence (first-occurrence order): `episodes_per_task`
    each, or a count per task (0: none). Episode j of a task is the same at every evaluation, so a
    small evaluation's episodes are the first ones of a large one's."""
    counts = episodes_per_task if isinstance(episodes_per_task, list) else [episodes_per_task] * len(task_ids)
    out = []
    for i, (tid, n) in enumerate(zip(task_ids, counts)):
        card = get_task(tid)
        # the protocol's horizon is Continual World's cap for Meta-World; other tasks keep their own
        h = min(horizon, card.horizon) if horizon and card.domain == "metaworld" else card.horizon
        for j in range(n):
            seed, options = evaluation_reset(eval_seed, j, card.domain)
            out.append(EvalEpisode(i, tid, seed, options, h))
    return out
