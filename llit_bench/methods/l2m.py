"""L2M (Schmied et al. 2023): a frozen Decision Transformer modulated by a pool of (IA)^3 vectors.

The pool's mechanics are in `llit_bench/models/pool.py`. What trains when:
- backbone = "pretrain": before the first task the DT trains alone for `pretrain_steps` on
  `pretrain_sequence` (tasks outside the sequence: mt40 for cw10/cw20, as L2M pre-trains on MT40),
  then only the pool trains, on every task;
- backbone = "first-task": on the first task the whole DT trains together with the pool; from the
  second task on, only the pool trains;
- backbone = "auto" (default): "pretrain" on a sequence that declares a pre-training set
  (`PRETRAINING_SETS`: cw10 and cw20 → mt40), else "first-task" (smoke, mixed, single-task).
The result records the resolved choice. On cw10 lite v3, seed 0, first-task gave P 0.28 and an
mt40-pretrained backbone P 0.64 (0.40 against 0.66 on each task at the end of its own training).
When the backbone is frozen, so are its embeddings and action head (L2M's `freeze()`).

The pre-trained backbone is a function of the seed, the model and optimiser settings and the
pre-training datasets only: it trains a fresh DT initialised as the method's own, under its own
random streams, so every pool method (l2m, llit, its ablations) of one seed starts from the same
backbone (paired comparisons) and the backbone can be cached (`<out>/.cache/backbones/`, keyed by
the sha256 of all of that and of llit_bench's source). A cache hit gives the same result as a miss.
The pool trains at `pool_lr_scale` × the learning rate; the default is L2M's 10× (1e-3 against
1e-4 for fine-tuning), and every committed l2m/llit result used it.
It knows only the observation window, never the task (no task index).
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import trange

from ..data.windows import concat_batches, sample_windows
from ..errors import LlitError
from ..models.dt import DecisionTransformer, configure_optimizer, dt_loss
from ..models.pool import ModulationPool, state_query
from ..provenance import atomic_torch_save, stable_hash, state_sha256
from .base import Method


class L2M(Method):
    name = "l2m"
    defaults = {
        "pool_size": 30,
        "pull": 0.5,
        "backbone": "auto",
        "pretrain_sequence": "auto",
        "pretrain_steps": 5000,
        "pool_lr_scale": 10.0,
    }

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        if self.extra["backbone"] not in ("auto", "first-task", "pretrain"):
            raise LlitError(f"l2m: backbone must be auto, first-task or pretrain, not {self.extra['backbone']!r}")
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
        self._resolve_backbone()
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
        out = {"pool_usage": self.pool_usage()} if getattr(self, "sequence_datas", None) else {}
        return out | ({"backbone_cache": self.backbone_cache} if hasattr(self, "backbone_cache") else {})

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
    def _resolve_backbone(self) -> None:
        """Turn "auto" into the choice the result records (see the module docstring)."""
        from ..tasks import PRETRAINING_SETS

        declared = PRETRAINING_SETS.get(self.sequence_name or "")
        if self.extra["pretrain_sequence"] == "auto":
            self.extra["pretrain_sequence"] = declared
        if self.extra["backbone"] == "auto":
            self.extra["backbone"] = "pretrain" if self.extra["pretrain_sequence"] else "first-task"
        if self.extra["backbone"] == "pretrain" and not self.extra["pretrain_sequence"]:
            raise LlitError(
                f"l2m: sequence {self.sequence_name!r} declares no pre-training set; "
                "pass --set pretrain_sequence=<sequence> (e.g. mt40) or --set backbone=first-task"
            )

    def _pretrain(self) -> None:
        from ..data.loading import load_task_data, locate_dataset
        from ..tasks import get_sequence, get_task

        seq = self.extra["pretrain_sequence"]
        cards = [get_task(t) for t in get_sequence(seq)]
        load = self.load_dataset or (lambda c, q: load_task_data(c, locate_dataset(c, q)))
        try:
            datas = [load(c, "expert") for c in cards]
        except LlitError as e:
            raise LlitError(
                f"{self.name} pre-trains its backbone on {seq}: {e} (all at once: llit-bench collect --sequence {seq}; "
                "or --set backbone=first-task)"
            ) from None
        self.pretrained_on = {
            "sequence": seq,
            "steps": int(self.extra["pretrain_steps"]),
            "datasets": {d.dataset_id: d.sha256 for d in datas},
        }
        key = self._backbone_key()
        path = Path(self.cache_dir) / "backbones" / f"{key}.pt" if self.cache_dir else None
        if path is not None and path.exists():
            self.model.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
            self.backbone_cache = "hit"
        else:
            self.model.load_state_dict(self._pretrained_backbone(datas))
            if path is not None:
                atomic_torch_save(path, self.model.state_dict())  # two runs writing one key write the same bytes
            self.backbone_cache = "miss"
        self.pretrained_on["key"] = key
        # the weights themselves: equal keys on two machines say the inputs matched; this says the result did
        self.pretrained_on["weights_sha256"] = state_sha256(self.model.state_dict())
        self._set_frozen(True)

    def _backbone_key(self) -> str:
        """sha256 of everything the pre-trained backbone depends on."""
        package = Path(__file__).resolve().parents[1]  # all of llit_bench: loading, windows, model, loop
        code = b"".join(p.relative_to(package).as_posix().encode() + p.read_bytes() for p in sorted(package.rglob("*.py")))
        norm = [self.norm.mean, self.norm.std] + [a for k in sorted(self.norm.by_domain) for a in self.norm.by_domain[k]]
        what = {
            "seed": self.seed,
            "model": asdict(self.model_cfg),
            "dims": asdict(self.dims),
            "train": {k: getattr(self.train_cfg, k) for k in ("lr", "weight_decay", "warmup_steps", "grad_clip", "batch_size")},
            "bf16": bool(self.use_amp),
            "pretrained_on": {k: self.pretrained_on[k] for k in ("sequence", "steps", "datasets")},
            "norm": hashlib.sha256(b"".join(np.ascontiguousarray(a).tobytes() for a in norm)).hexdigest(),
            "torch": torch.__version__,
            "code": hashlib.sha256(code).hexdigest(),
        }
        return stable_hash(what, 32)

    def _pretrained_backbone(self, datas) -> dict[str, torch.Tensor]:
        """A fresh DT, initialised as Method.__init__ initialises the method's own, trained on `datas`
        under its own random streams, so nothing the method built before changes it."""
        B, n, cfg = self.train_cfg.batch_size, len(datas), self.train_cfg
        rng = np.random.default_rng([self.seed, 3])
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            model = DecisionTransformer(self.model_cfg)
            torch.manual_seed(self.seed + 3_000_017)  # dropout
            opt = configure_optimizer(model.parameters(), cfg.lr, cfg.weight_decay)
            for step in trange(
                int(self.extra["pretrain_steps"]),
                desc=f"pre-training on {self.extra['pretrain_sequence']}",
                disable=not self.progress,
                leave=False,
            ):
                lr = cfg.lr * min(1.0, (step + 1) / max(1, cfg.warmup_steps))
                for g in opt.param_groups:
                    g["lr"] = lr
                pick = rng.choice(n, size=B)
                batch = concat_batches(
                    [
                        sample_windows(datas[i], int((pick == i).sum()), self.model_cfg.context, self.dims, self.norm, rng)
                        for i in np.unique(pick)
                    ]
                )
                with self.autocast():
                    pred, _ = model(batch.states, batch.actions, batch.rtg, batch.timesteps)
                loss = dt_loss(pred, batch)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                opt.step()
        return model.state_dict()

    # -- checkpoints and provenance -------------------------------------------------------------
    def extra_state(self):
        return {"pool": self.pool.state_dict(), "pretrained_on": getattr(self, "pretrained_on", None)}

    def load_extra_state(self, state):
        self.pool.load_state_dict(state["pool"])
        self.pretrained_on = state["pretrained_on"]
        self._set_frozen(self.extra["backbone"] == "pretrain" or self.task > 0)

    def config(self):
        return super().config() | {"backbone": self.extra["backbone"], "pretrained_on": getattr(self, "pretrained_on", None)}
