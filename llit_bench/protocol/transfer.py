"""Forward transfer (Continual World) of a continual run against single-task reference runs.

A reference for task T under protocol p is the result of
`llit-bench run --method finetune --sequence single-<T> --protocol p`: the same learner trained
from scratch on T alone, for the same δ, evaluated on the same schedule. Its AUC is the mean
success over its evaluations in (0, δ]; with several seeds, the mean over seeds.

FT_i = (AUC_i − AUC_i^b) / (1 − AUC_i^b), where AUC_i is the continual run's mean success on task i
over task i's own window; FT_i = 0 where the reference is already at 1 (Continual World's
convention would divide by zero). FT is the mean over tasks, and is defined only when every task
of the sequence has a reference under the same protocol id and version. Joint (multitask)
training has no per-task window, so it has no FT.
"""

from __future__ import annotations

import numpy as np

from ..errors import LlitError
from .metrics import forward_transfer, task_auc
from .result import Result

ReferenceKey = tuple[str, int, str]  # (protocol id, protocol version, task id)


def reference_auc(result: Result) -> tuple[ReferenceKey, float]:
    """The key and AUC of one single-task result; refuses anything else."""
    tasks = result.sequence.tasks
    if len(tasks) != 1 or result.method.joint:
        raise LlitError(f"a forward-transfer reference is a single-task run; this one is {result.sequence.name} ({len(tasks)} tasks)")
    delta = result.protocol.spec["steps_per_task"]
    steps = np.asarray(result.success_matrix.steps)
    if not ((steps > 0) & (steps <= delta)).any():
        raise LlitError(f"reference {result.sequence.name} has no evaluation in (0, {delta}]")
    auc = task_auc(np.asarray(result.success_matrix.success, dtype=float), steps, 0, delta)
    return (result.protocol.id, int(result.protocol.version), tasks[0]), auc


def forward_transfer_of(result: Result, references: dict[ReferenceKey, float]) -> float | None:
    """FT of one run, or None where it is undefined (joint training, or a task without a reference)."""
    if result.method.joint:
        return None
    proto = (result.protocol.id, int(result.protocol.version))
    try:
        ref = np.array([references[(*proto, t)] for t in result.sequence.tasks])
    except KeyError:
        return None
    sm = result.success_matrix
    return forward_transfer(np.asarray(sm.success, dtype=float), np.asarray(sm.steps), result.protocol.spec["steps_per_task"], ref)
