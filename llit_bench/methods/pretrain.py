"""Backbone pre-training for the pool methods: a DT trained alone on tasks outside the sequence.

The pre-trained backbone is a function of the seed, the model and optimiser settings and the
pre-training datasets only. It is a fresh `Method` (the plain learner: the same initialisation as
every method of the seed, the same training step and warm-up), sampling every batch across the
pre-training tasks, under its own random streams (numpy `[seed, 3]`, dropout `seed + 3_000_017`)
inside a forked torch RNG, so nothing the calling method built before changes it and every pool
method of one seed starts from the same backbone (paired comparisons).

Content-addressed cache: `<cache_dir>/backbones/<key>.pt`, the key a sha256 of everything the
weights depend on (seed, model, dims, optimiser settings, bf16, the datasets' sha256s, the state
statistics, torch's version and the source of the modules it runs, `BACKBONE_CODE`). A cache hit gives the same weights as a miss;
the record carries the weights' own sha256 so two machines can tell whether they match.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import trange

from ..data.loading import TaskData
from ..data.windows import Batch, concat_batches, sample_windows
from ..errors import LlitError
from ..provenance import atomic_torch_save, stable_hash, state_sha256
from ..tasks import get_sequence, get_task
from .base import Method, amp_enabled
from .config import MethodConfig
from .context import RunContext

DROPOUT_SEED_OFFSET = 3_000_017
# The code the pre-trained weights depend on (loading, windows, the model, the training step): a
# change elsewhere (a new method, the protocol, the board) keeps the cache valid; one here does not.
BACKBONE_CODE = (
    "data",
    "tasks",
    "models/dt.py",
    "methods/base.py",
    "methods/config.py",
    "methods/context.py",
    "methods/pretrain.py",
    "methods/train_config.py",
    "provenance.py",
)


@dataclass(frozen=True)
class Pretrained:
    """A pre-trained backbone and what the result records about it."""

    state_dict: dict[str, torch.Tensor]
    record: dict[str, Any]
    """sequence, steps, datasets (id → sha256), key, weights_sha256"""
    cache: str
    """"hit" or "miss" ("off" without a cache folder)"""


class _Pretraining(Method):
    """The plain learner, sampling each batch across every pre-training task."""

    name = "pretrain"

    def __init__(self, ctx: RunContext, datas: list[TaskData]):
        super().__init__(MethodConfig(), ctx)
        torch.manual_seed(self.seed + DROPOUT_SEED_OFFSET)
        self.rng = np.random.default_rng([self.seed, 3])
        self.datas = datas

    def sample(self) -> Batch:
        B, K = self.train_cfg.batch_size, self.model_cfg.context
        pick = self.rng.choice(len(self.datas), size=B)
        return concat_batches(
            [sample_windows(self.datas[i], int((pick == i).sum()), K, self.dims, self.norm, self.rng) for i in np.unique(pick)]
        )


def pretrain_backbone(ctx: RunContext, sequence: str, steps: int, method_name: str) -> Pretrained:
    """The backbone pre-trained on `sequence` for `steps` steps: from the cache, else trained and cached."""
    cards = [get_task(t) for t in get_sequence(sequence)]
    try:
        datas = [ctx.datasets(c, "expert", sequence) for c in cards]
    except LlitError as e:
        raise LlitError(
            f"{method_name} pre-trains its backbone on {sequence}: {e} (all at once: llit-bench collect --sequence {sequence}; "
            "or --set backbone=first-task)"
        ) from None
    record: dict[str, Any] = {"sequence": sequence, "steps": int(steps), "datasets": {d.dataset_id: d.sha256 for d in datas}}
    key = backbone_key(ctx, record)
    path = Path(ctx.cache_dir) / "backbones" / f"{key}.pt" if ctx.cache_dir else None
    if path is not None and path.exists():
        state, cache = torch.load(path, map_location="cpu", weights_only=True), "hit"
    else:
        state = train_backbone(ctx, datas, int(steps), desc=f"pre-training on {sequence}")
        if path is not None:
            atomic_torch_save(path, state)  # two runs writing one key write the same bytes
        cache = "miss" if path is not None else "off"
    # the weights themselves: equal keys on two machines say the inputs matched; this says the result did
    record |= {"key": key, "weights_sha256": state_sha256(state)}
    return Pretrained(state, record, cache)


def train_backbone(
    ctx: RunContext,
    datas: list[TaskData],
    steps: int,
    desc: str = "pre-training",
    snapshot: Callable[[int, dict[str, torch.Tensor]], None] | None = None,
    snapshot_every: int = 0,
) -> dict[str, torch.Tensor]:
    """The weights after `steps` steps of the plain learner on `datas`; `snapshot(step, state)` is
    called every `snapshot_every` steps on the way. The learning rate is constant after warm-up, so
    the weights at step n of a longer run are those of a run of n steps (the sizing benchmark's
    snapshots are the backbones `pretrain_backbone` would train)."""
    device = torch.device(ctx.device)
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        learner = _Pretraining(replace(ctx, progress=False), datas)
        for step in trange(1, steps + 1, desc=desc, disable=not ctx.progress, leave=False):
            learner.train_step()
            if snapshot is not None and snapshot_every and step % snapshot_every == 0:
                snapshot(step, {k: v.detach().clone() for k, v in learner.model.state_dict().items()})
        return learner.model.state_dict()


def backbone_key(ctx: RunContext, record: dict[str, Any]) -> str:
    """sha256 of everything the pre-trained backbone depends on."""
    return stable_hash(backbone_inputs(ctx, record), 32)


def norm_sha256(ctx: RunContext) -> str:
    """sha256 of the state statistics the backbone sees its inputs through."""
    norm = ctx.norm
    arrays = [norm.mean, norm.std] + [a for k in sorted(norm.by_domain) for a in norm.by_domain[k]]
    return hashlib.sha256(b"".join(np.ascontiguousarray(a).tobytes() for a in arrays)).hexdigest()


def backbone_inputs(ctx: RunContext, record: dict[str, Any]) -> dict[str, Any]:
    """Everything the pre-trained weights depend on (JSON): the cache key's inputs, a shipped backbone's record."""
    package = Path(__file__).resolve().parents[1]
    files = sorted(f for dep in BACKBONE_CODE for f in ([package / dep] if dep.endswith(".py") else (package / dep).rglob("*.py")))
    code = b"".join(f.relative_to(package).as_posix().encode() + f.read_bytes() for f in files)
    what = {
        "seed": ctx.seed,
        "model": asdict(ctx.model),
        "dims": asdict(ctx.dims),
        "train": {k: getattr(ctx.train, k) for k in ("lr", "weight_decay", "warmup_steps", "grad_clip", "batch_size")},
        "bf16": amp_enabled(ctx.train),
        "pretrained_on": {k: record[k] for k in ("sequence", "steps", "datasets")},
        "norm": norm_sha256(ctx),
        "torch": torch.__version__,
        "code": hashlib.sha256(code).hexdigest(),
    }
    device = torch.device(ctx.device)
    if device.type != "cpu":  # other kernels, other weights; CPU keys stay what they were
        what |= {"device": device.type, "bf16": amp_enabled(ctx.train, device)}
    return what
