"""Routing diagnostics of pool methods (l2m, llit): which key each task's episodes used, and when a
task's evaluation episodes were taken over by a key that a later task trained.

Forgetting in a pool method is routing: the weights a task trained are kept, but at evaluation its
query can select another task's key. Three task × key matrices say where routing went wrong:
- *training*: the keys each task's training batches selected (the method's own count);
- *expert windows*: the keys its expert windows select after training (`pool_usage.selection`);
- *evaluation*: the keys its closed-loop rollouts selected at the final evaluation, as fractions of
  steps; these rollouts are the success numbers.
An episode is *hijacked* when the key it used most was first trained on a task after its own (the
key's owner), and *untrained* when that key was never selected in training. `hijacked[e][i]` is
the fraction of task i's episodes at evaluation e that were hijacked (None where not evaluated).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..eval import EvalResult


def first_trained(train_counts: np.ndarray) -> np.ndarray:
    """(M,) the first sequence position whose training selected each key; -1 for a key never trained."""
    trained = np.asarray(train_counts) > 0  # (T, M)
    return np.where(trained.any(0), trained.argmax(0), -1)


class RoutingLog:
    """What the evaluations of a run selected, kept in the run's progress (a plain dict) so that a
    resumed run continues it."""

    def __init__(self, state: dict[str, Any], position_of: list[int]):
        self.state = state
        self.position_of = position_of
        self.first_position = {k: position_of.index(k) for k in set(position_of)}
        state.setdefault("hijacked", [])
        state.setdefault("untrained", [])

    def add(self, res: EvalResult, train_counts: np.ndarray, final: bool) -> None:
        owner = first_trained(train_counts)[res.routing.argmax(1)]  # (N,) owner of each episode's main key
        hijacked, untrained = {}, {}
        for k in np.unique(res.task_index):
            sel = res.task_index == k
            hijacked[int(k)] = float(np.mean(owner[sel] > self.first_position[int(k)]))
            untrained[int(k)] = float(np.mean(owner[sel] == -1))
        self.state["hijacked"].append([hijacked.get(k) for k in self.position_of])
        self.state["untrained"].append([untrained.get(k) for k in self.position_of])
        if final:
            n_eval = len(self.first_position)
            steps = np.zeros((n_eval, res.routing.shape[1]))
            for k in range(n_eval):
                steps[k] = res.routing[res.task_index == k].sum(0)
            self.state["final_keys"] = (steps / steps.sum(1, keepdims=True).clip(min=1)).round(4).tolist()
            self.state["final_episodes"] = [
                [int(x) for x in res.routing[res.task_index == k].argmax(1)] for k in range(n_eval)
            ]  # main key of every final episode, per evaluation task

    def report(self, tasks: list[str], train_counts: np.ndarray) -> dict[str, Any]:
        """The routing section of the result's diagnostics."""
        counts = np.asarray(train_counts, dtype=float)
        owner = first_trained(counts)
        eval_tasks = list(dict.fromkeys(tasks))
        final_hijacks = []
        for k, keys in enumerate(self.state.get("final_episodes", [])):
            owners = [int(owner[x]) for x in keys]
            to: dict[str, int] = {}
            for o in sorted(owners):
                name = tasks[o] if o >= 0 else "untrained"
                to[name] = to.get(name, 0) + 1
            later = [o for o in owners if o > self.first_position[k]]
            final_hijacks.append(
                {
                    "task": eval_tasks[k],
                    "episodes": len(keys),
                    "hijacked": len(later),
                    "routed_to": to,  # owner of each final episode's main key (its own task, earlier, later, untrained)
                }
            )
        return {
            "keys": int(counts.shape[1]),
            "first_trained": [tasks[o] if o >= 0 else None for o in owner],
            "training": (counts / counts.sum(1, keepdims=True).clip(min=1)).round(4).tolist(),
            "evaluation": self.state.get("final_keys"),
            "final_hijacks": final_hijacks,
            "final_main_keys": self.state.get("final_episodes"),
            "hijacked": self.state["hijacked"],
            "untrained": self.state["untrained"],
        }
