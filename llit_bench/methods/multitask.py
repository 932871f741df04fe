"""Multitask: joint training on every task of the sequence from the first step (the upper bound).

It sees all datasets at once (not continual), and each batch holds an equal share of every task.
It does not use a task index to act; the result marks it `joint`.
"""

from __future__ import annotations

from ..data.windows import concat_batches, sample_windows
from .base import Method


class Multitask(Method):
    name = "multitask"
    joint = True

    def begin_sequence(self, datas):
        unique = {d.dataset_id: d for d in datas}
        self.all_data = list(unique.values())

    def begin_task(self, task, data, steps):
        # one optimiser and warm-up for the whole run: the "tasks" are only the protocol's clock
        self.task, self.task_steps = task, steps
        if task == 0:
            super().begin_task(task, data, steps)
        self.data = data

    def sample(self):
        B, n = self.train_cfg.batch_size, len(self.all_data)
        sizes = [B // n + (1 if i < B % n else 0) for i in range(n)]
        return concat_batches(
            [sample_windows(d, s, self.model_cfg.context, self.dims, self.norm, self.rng) for d, s in zip(self.all_data, sizes) if s]
        )
