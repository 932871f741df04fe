"""When a run evaluates, which tasks, and with how many episodes: a pure function of the protocol.

From protocol v4 (lite), three kinds of evaluation share one step axis:
- a *probe* every `probe_every` steps of task t's window evaluates task t alone with
  `probe_episodes` episodes (G is resolved at this step: ≤ 10 % of δ);
- a *curve* evaluation every `eval_every` steps evaluates every task with `eval_episodes`
  (the success curves, and how an earlier task decays);
- at the end of task t's window, task t is evaluated with `end_episodes` (≥ 50 distinct held-out
  goals, so F's first term moves in steps of 0.02), and at the end of the sequence every task is
  (so P and F's second term do too).

Protocols without probe fields (v3 and older, and smoke) have probe_every = eval_every and every
count equal to eval_episodes, which is exactly their old schedule: every task at every evaluation.
Validation computes this schedule from the versioned protocol file and checks a result's step axis
and episode counts against it; a result's own counts are never trusted.
"""

from __future__ import annotations

from dataclasses import dataclass

from .spec import Protocol


@dataclass(frozen=True)
class Evaluation:
    step: int
    """gradient steps since the start of the sequence"""
    episodes: tuple[int, ...]
    """(T,) episodes of each sequence position at this evaluation; 0 where it is not evaluated"""


def evaluation_schedule(proto: Protocol, positions: list[int]) -> list[Evaluation]:
    """Every evaluation of a run over a sequence whose position p is evaluation task `positions[p]`
    (cw20 repeats tasks: both positions of a task get the same evaluation)."""
    delta, n = proto.steps_per_task, len(positions)
    probe_every = proto.probe_every or proto.eval_every
    probe_eps = proto.probe_episodes or proto.eval_episodes
    end_eps = proto.end_episodes or proto.eval_episodes
    out = []
    for t in range(n):
        for local in range(probe_every, delta + 1, probe_every):
            step, curve, task_end = t * delta + local, local % proto.eval_every == 0, local == delta
            final = task_end and t == n - 1
            per_task: dict[int, int] = {}
            for p in range(n):
                k = positions[p]
                if final:
                    count = end_eps
                elif k == positions[t]:
                    count = end_eps if task_end else max(probe_eps, proto.eval_episodes if curve else 0)
                else:
                    count = proto.eval_episodes if curve else 0
                per_task[k] = max(per_task.get(k, 0), count)
            out.append(Evaluation(step, tuple(per_task[positions[p]] for p in range(n))))
    return out


def positions_of(tasks: list[str]) -> list[int]:
    """Sequence position -> evaluation task (each task once, in first-occurrence order)."""
    first = list(dict.fromkeys(tasks))
    return [first.index(t) for t in tasks]


def schedule_of(proto: Protocol, tasks: list[str]) -> tuple[list[int], list[list[int]]]:
    """(steps, episodes (E, T)) of a run of `tasks` under `proto`: what its success matrix must have."""
    sched = evaluation_schedule(proto, positions_of(tasks))
    return [e.step for e in sched], [list(e.episodes) for e in sched]


def evaluation_cost(proto: Protocol, n_tasks: int) -> dict[str, int]:
    """Episodes a run of `n_tasks` distinct tasks evaluates, by kind (what the protocol file states)."""
    sched = evaluation_schedule(proto, list(range(n_tasks)))
    return {"evaluations": len(sched), "episodes": sum(sum(e.episodes) for e in sched)}
