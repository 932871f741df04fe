"""L2M (Schmied et al. 2023): a frozen Decision Transformer modulated by a pool of (IA)^3 vectors.

The pool's mechanics are in `llit_bench/models/pool.py`. What trains when:
- backbone = "first-task" (default): on the first task the whole DT trains together with the pool
  (there is no other data to pre-train on); from the second task on, only the pool trains.
- backbone = "pretrain": before the first task the DT trains alone for `pretrain_steps` on
  `pretrain_sequence` (default mt40, the MT50 tasks outside cw10, as L2M pre-trains on MT40),
  then only the pool trains, on every task.
When the backbone is frozen, so are its embeddings and action head (L2M's `freeze()`).
The pool trains at `pool_lr_scale` × the learning rate; the default is L2M's 10× (1e-3 against
1e-4 for fine-tuning), and every committed l2m/llit result used it. On cw10 lite v3, seed 0, the
mt40-pretrained backbone gave P 0.64 against first-task's 0.28 (0.66 against 0.40 on each task at
the end of its own training); it is not the default yet because every committed l2m/llit result
uses first-task, and a new default means rerunning them all. Pool lr 30× was tried only under lite v2.
It knows only the observation window, never the task (no task index).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..data.windows import concat_batches, sample_windows
from ..errors import LlitError
from ..models.dt import configure_optimizer, dt_loss
from ..models.pool import ModulationPool, state_query
from .base import Method


class L2M(Method):
    name = "l2m"
    defaults = {
        "pool_size": 30,
        "pull": 0.5,
        "backbone": "first-task",
        "pretrain_sequence": "mt40",
        "pretrain_steps": 5000,
        "pool_lr_scale": 10.0,
    }

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        if self.extra["backbone"] not in ("first-task", "pretrain"):
            raise LlitError(f"l2m: backbone must be first-task or pretrain, not {self.extra['backbone']!r}")
        cfg = self.model_cfg
        self.pool = ModulationPool(int(self.extra["pool_size"]), cfg.n_layer, cfg.n_embd, self.query_dim())
        self.pull_sim = torch.zeros(())
        self._set_frozen(self.extra["backbone"] == "pretrain")
        self.optimizer = self.make_optimizer()

    # -- the query ------------------------------------------------------------------------------
    def query_dim(self) -> int:
        return self.model_cfg.n_embd

    def query(self, tokens: torch.Tensor, mask: torch.Tensor | None, task_index: torch.Tensor | None) -> torch.Tensor:
        return state_query(tokens, mask).detach()  # the embeddings are not shaped by the pull term

    # -- what trains ----------------------------------------------------------------------------
    def _set_frozen(self, frozen: bool) -> None:
        self.backbone_frozen = frozen
        for p in self.model.parameters():
            p.requires_grad_(not frozen)

    def trainable_parameters(self):
        pool = list(getattr(self, "pool", torch.nn.Module()).parameters())
        return pool + ([] if getattr(self, "backbone_frozen", False) else list(self.model.parameters()))

    def make_optimizer(self):
        # modulators start at 1 and keys are directions: no weight decay on the pool
        pool = self.pool.parameters() if hasattr(self, "pool") else ()  # Method.__init__ calls this before the pool exists
        # L2M trains its pool at 10x the fine-tuning rate (1e-3 vs 1e-4 in its Meta-World configs)
        return configure_optimizer(
            self.trainable_parameters(),
            self.train_cfg.lr,
            self.train_cfg.weight_decay,
            no_decay=pool,
            no_decay_lr_scale=float(self.extra["pool_lr_scale"]),
        )

    def begin_sequence(self, datas):
        # kept for the pool-usage diagnostics after training only; training sees one task at a time
        self.sequence_datas = list({d.card.id: d for d in datas}.values())
        if self.extra["backbone"] == "pretrain":
            self._pretrain()

    def task_index_of(self, k: int, n: int) -> torch.Tensor | None:
        return None

    @torch.no_grad()
    def pool_usage(self, windows: int = 256) -> dict:
        """Which keys each task's windows select at evaluation, and how alike the tasks' modulations are.

        The modulation of a task is the selection-weighted mean of (l_k, l_v, l_ff) − 1 (the
        deviation from identity); similarity is the cosine between two tasks' modulations."""
        from ..data.windows import sample_windows

        self.model.eval()
        self.pool.eval()
        rng = np.random.default_rng([self.seed, 3])
        hist = []
        for k, d in enumerate(self.sequence_datas):
            b = sample_windows(d, windows, self.model_cfg.context, self.dims, self.norm, rng)
            tokens = self.model.embed(b.states, b.actions, b.rtg, b.timesteps)
            idx, _ = self.pool.select(self.query(tokens, b.mask, self.task_index_of(k, windows)))
            hist.append(torch.bincount(idx, minlength=self.pool.size).float() / windows)
        H = torch.stack(hist)  # (T, M)
        vec = torch.cat([self.pool.l_k.flatten(1), self.pool.l_v.flatten(1), self.pool.l_ff.flatten(1)], dim=1) - 1.0  # (M, P)
        mod = F.normalize(H @ vec, dim=1)
        return {
            "tasks": [d.card.id for d in self.sequence_datas],
            "selection": H.double().numpy().round(4).tolist(),
            "modulation_similarity": (mod @ mod.T).double().numpy().round(4).tolist(),
        }

    def diagnostics(self):
        return {"pool_usage": self.pool_usage()} if getattr(self, "sequence_datas", None) else {}

    def begin_task(self, task, data, steps):
        self.task, self.data, self.task_steps, self.steps_in_task = task, data, steps, 0
        self._set_frozen(self.extra["backbone"] == "pretrain" or task > 0)
        self.pool.begin_task(task)
        self.optimizer = self.make_optimizer()

    # -- forward passes -------------------------------------------------------------------------
    def train_step(self):
        self.pool.train()
        return super().train_step()

    def _modulated(self, states, actions, rtg, timesteps, mask, task_index):
        tokens = self.model.embed(states, actions, rtg, timesteps)  # (B, 3K, d)
        idx, sim = self.pool.select(self.query(tokens, mask, task_index))
        self.last_selection = idx.detach()
        pred, state_tokens = self.model(states, actions, rtg, timesteps, modulation=self.pool.modulation(idx), tokens=tokens)
        return pred, state_tokens, sim

    def forward(self, batch):
        pred, state_tokens, sim = self._modulated(
            batch.states, batch.actions, batch.rtg, batch.timesteps, batch.mask, self.train_task_index(batch)
        )
        self.pull_sim = sim.mean()
        return pred, state_tokens

    def train_task_index(self, batch) -> torch.Tensor | None:
        return None

    def penalty(self, batch, tokens):
        return -float(self.extra["pull"]) * self.pull_sim  # L2P's pull constraint: keys move towards their queries

    def forward_eval(self, states, actions, rtg, timesteps, task_index):
        self.pool.eval()
        return self._modulated(states, actions, rtg, timesteps, None, task_index)[0]

    # -- pre-training on tasks outside the sequence ---------------------------------------------
    def _pretrain(self) -> None:
        from ..data.loading import load_task_data, locate_dataset
        from ..tasks import get_sequence, get_task

        cards = [get_task(t) for t in get_sequence(self.extra["pretrain_sequence"])]
        load = self.load_dataset or (lambda c, q: load_task_data(c, locate_dataset(c, q)))
        datas = [load(c, "expert") for c in cards]
        self._set_frozen(False)
        opt = configure_optimizer(self.model.parameters(), self.train_cfg.lr, self.train_cfg.weight_decay)
        B, n = self.train_cfg.batch_size, len(datas)
        for step in range(int(self.extra["pretrain_steps"])):
            lr = self.train_cfg.lr * min(1.0, (step + 1) / max(1, self.train_cfg.warmup_steps))
            for g in opt.param_groups:
                g["lr"] = lr
            pick = self.rng.choice(n, size=B)
            batch = concat_batches(
                [
                    sample_windows(datas[i], int((pick == i).sum()), self.model_cfg.context, self.dims, self.norm, self.rng)
                    for i in set(pick.tolist())
                ]
            )
            with self.autocast():
                pred, _ = self.model(batch.states, batch.actions, batch.rtg, batch.timesteps)
            loss = dt_loss(pred, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.train_cfg.grad_clip)
            opt.step()
        self.pretrained_on = {
            "sequence": self.extra["pretrain_sequence"],
            "steps": int(self.extra["pretrain_steps"]),
            "datasets": {d.dataset_id: d.sha256 for d in datas},
        }
        self._set_frozen(True)

    # -- checkpoints and provenance -------------------------------------------------------------
    def extra_state(self):
        return {"pool": self.pool.state_dict(), "pretrained_on": getattr(self, "pretrained_on", None)}

    def load_extra_state(self, state):
        self.pool.load_state_dict(state["pool"])
        self.pretrained_on = state["pretrained_on"]
        self._set_frozen(self.extra["backbone"] == "pretrain" or self.task > 0)

    def config(self):
        return super().config() | {"backbone": self.extra["backbone"], "pretrained_on": getattr(self, "pretrained_on", None)}
