"""Shipped pre-trained backbones: computed once, committed with their provenance, checked on load.

A pool method's backbone (l2m, llit) is a DT pre-trained on tasks outside the sequence
(`pretrain.py`). Pre-training it well costs more than a run (`analysis/results/backbone_sizing.json`),
so the backbone is trained once and shipped like the language cache: `llit_bench/backbones/<name>.pt`
(the state dict, fp32) beside `<name>.json`, its record:

- `inputs`: everything the weights depend on (`pretrain.backbone_inputs`: seed, model, dims,
  optimiser settings, the pre-training datasets' sha256s, the state statistics' hash, torch, code);
- `weights_sha256`: of the tensors (`provenance.state_sha256`), checked on every load;
- `command`, `git_revision`, `packages`, `hardware`, `seconds`: how it was made.

Loading refuses a file whose tensors do not match the record (tampered or truncated), and a run
whose model, dims or state statistics differ from those it was pre-trained for. `llit-bench backbone
build <name>` retrains it from the committed datasets and says whether the weights came out equal.
Every seed of a run starts from the one shipped backbone (pre-trained with seed 0): the seeds vary
the pool, the batches and dropout, as L2M's runs share one pre-trained model.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from ..data.loading import TaskData
from ..errors import LlitError
from ..jsonfile import read_json
from ..provenance import atomic_torch_save, atomic_write_text, git_revision, hardware, package_versions, state_sha256
from ..tasks import PRETRAINING_SETS
from .context import RunContext
from .pretrain import backbone_inputs, backbone_key, norm_sha256

SHIPPED_DIR = Path(__file__).resolve().parents[1] / "backbones"
SHIPPED: dict[str, str] = {"mt40": "mt40", "mt40-xd-s0": "mt40-xd-s0", "mt40-xd-s2": "mt40-xd-s2"}
"""pre-training sequence → the shipped backbone's name (`llit_bench/backbones/<name>.pt`)"""
PINNED_SHA256: dict[str, str] = {
    "mt40": "573fc65726b7bd182a513ce30598872af64a3003bd74881a46871b3683b5d9da",
    "mt40-xd-s0": "2cc6e8dbd645d5b6cc4e3a6c4a2edc44b39095b60d4c3daa8272ca754c437ff2",
    "mt40-xd-s2": "d446085c48f4aa2a82afb4cd7ac2736f74950bca2e7982e92b5b41783996c5fa",
}
"""each shipped backbone's weights sha256 (`provenance.state_sha256`), pinned in the package: the
record beside the weights could be edited with them, this only with a change to the code. A rebuilt
backbone that is to replace the shipped one needs its new hash here, in the same commit."""
CHECKED = ("model", "dims", "norm")
"""record entries a run must match to use a backbone (the weights would mean something else)"""


def shipped_path(name: str) -> Path:
    return SHIPPED_DIR / f"{name}.pt"


def shipped_for(sequence: str) -> Path | None:
    """The shipped backbone a run of `sequence` starts from (its pre-training set's), or None."""
    name = SHIPPED.get(PRETRAINING_SETS.get(sequence, ""))
    return shipped_path(name) if name else None


def load_start(model: torch.nn.Module, sequence: str, ctx: RunContext) -> dict[str, Any]:
    """Load the shipped backbone of `sequence` into a whole-DT method's `model` (`init=shipped`); what
    the result records of it. Modules the backbone has no weights for (multitask's task embedding)
    keep the seed's initialisation; a weight of the backbone the model lacks is an error."""
    path = shipped_for(sequence)
    state, record = load_backbone(path, ctx)
    missing, unexpected = model.load_state_dict(state, strict=False)
    if unexpected or any(not k.startswith("embed_task.") for k in missing):
        raise LlitError(f"init=shipped: {path.name} does not fit this method's DT (missing {missing[:3]}, unexpected {unexpected[:3]})")
    return run_record(record, "shipped")


def has_shipped(sequence: str | None) -> bool:
    return sequence in SHIPPED and shipped_path(SHIPPED[sequence]).exists()


def write_backbone(
    path: str | Path,
    state: dict[str, torch.Tensor],
    ctx: RunContext,
    sequence: str,
    datas: list[TaskData],
    steps: int,
    seconds: float,
    command: str,
) -> dict[str, Any]:
    """Write `path` (.pt) and its record (.json beside it), each atomically; return the record."""
    path = Path(path)
    state = {k: v.detach().cpu().contiguous() for k, v in state.items()}
    pre = {"sequence": sequence, "steps": int(steps), "datasets": {d.dataset_id: d.sha256 for d in datas}}
    record = {
        "format": 1,
        "name": path.stem,
        "sequence": sequence,
        "steps": int(steps),
        "parameters": sum(v.numel() for v in state.values()),
        "inputs": backbone_inputs(ctx, pre),
        "key": backbone_key(ctx, pre),
        "weights_sha256": state_sha256(state),
        "seconds": round(float(seconds), 1),
        "command": command,
        "git_revision": git_revision(),
        "packages": package_versions(),
        "hardware": hardware(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    atomic_torch_save(path, state)
    atomic_write_text(path.with_suffix(".json"), json.dumps(record, indent=1, sort_keys=True) + "\n")
    return record


def pinned_sha256(path: Path) -> str | None:
    """The pinned sha256 of the shipped backbone at `path`; None for any other file."""
    for name, sha in PINNED_SHA256.items():
        if Path(path).resolve() == shipped_path(name).resolve():
            return sha
    return None


def _read_backbone(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The weights at `path` and their record, the tensors checked against the record's sha256 and,
    for a shipped backbone, against the sha256 pinned in this module."""
    meta = path.with_suffix(".json")
    if not path.exists() or not meta.exists():
        raise LlitError(
            f"backbone {path}: {'weights' if not path.exists() else 'record ' + meta.name} missing; "
            f"build it with `llit-bench backbone build {path.stem}` or pass --set backbone=pretrain"
        )
    record = read_json(meta, "backbone record")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated or not a torch file
        raise LlitError(
            f"backbone {path}: unreadable ({e.__class__.__name__}); rebuild it with `llit-bench backbone build {path.stem}`"
        ) from None
    if state_sha256(state) != record.get("weights_sha256"):
        raise LlitError(
            f"backbone {path}: its weights do not match the sha256 in {meta.name}; "
            f"restore the committed file (git checkout {path}) or rebuild it with `llit-bench backbone build {path.stem}`"
        )
    pinned = pinned_sha256(path)
    if pinned is not None and record["weights_sha256"] != pinned:
        raise LlitError(
            f"backbone {path}: its weights and record do not match the sha256 pinned in llit_bench/methods/backbones.py "
            f"(PINNED_SHA256, {pinned[:16]}…); restore the committed files (git checkout {path} {meta})"
        )
    return state, record


def load_backbone(path: str | Path, ctx: RunContext) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The weights at `path` and their record, checked against the record and this run's model."""
    path = Path(path)
    state, record = _read_backbone(path)
    here = {"model": asdict(ctx.model), "dims": asdict(ctx.dims), "norm": norm_sha256(ctx)}
    for k in CHECKED:
        if record["inputs"].get(k) != here[k]:
            raise LlitError(
                f"backbone {path.name} was pre-trained for another {k} than this run's "
                f"({_diff(record['inputs'].get(k), here[k])}); pass --set backbone=pretrain to pre-train one for it"
            )
    return state, record


def _diff(a: Any, b: Any) -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        return ", ".join(f"{k}: {a.get(k)!r} there, {b.get(k)!r} here" for k in keys[:3])
    return "the state statistics differ" if isinstance(a, str) else f"{a!r} there, {b!r} here"


def run_record(record: dict[str, Any], source: str) -> dict[str, Any]:
    """What a result records of the backbone it started from."""
    keep = ("name", "sequence", "steps", "key", "weights_sha256", "git_revision")
    return {"source": source, **{k: record.get(k) for k in keep}, "datasets": record["inputs"]["pretrained_on"]["datasets"]}


SERVES: dict[str, tuple[str, str]] = {
    "mt40": ("cw10", "lite"),
    "mt40-xd-s0": ("mixed-8-s0", "lite-xd"),
    "mt40-xd-s2": ("mixed-8-s2", "lite-xd"),
}
"""pre-training set → the sequence and protocol whose run context (dims, model, statistics) it is
built under: each cross-domain draw has its own, outside its tasks (`tasks.XD_DRAWS`)."""


def _bytes_kinds(labels: list[str]) -> str:
    """ "40 Haswell-kernel, 3 reference = Haswell-kernel bytes" from `accepted_sha256`'s labels."""
    counts = Counter(" = ".join("reference" if p == "reference" else f"{p.split(':', 1)[1]}-kernel" for p in x.split(", ")) for x in labels)
    return ", ".join(f"{n} {kind}" for kind, n in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))) + " bytes"


def check_shipped(name: str, manifest_dir: str | Path = "datasets") -> list[str]:
    """Check a shipped backbone against its record and the committed manifests; lines to print.
    Raises on the first mismatch (the one-line error names it)."""
    from ..store import accepted_sha256, manifest_entries, manifest_path

    path = shipped_path(name)
    if not path.with_suffix(".json").exists():
        raise LlitError(f"no shipped backbone {name!r} (shipped: {', '.join(sorted(SHIPPED.values()))})")
    _, record = _read_backbone(path)
    sequence = record["sequence"]
    entries = manifest_entries(manifest_path(sequence, manifest_dir))
    accepted = {d: accepted_sha256(e) for d, e in entries.items()}  # the reference bytes, or a kernel's (portable builds)
    used = record["inputs"]["pretrained_on"]["datasets"]
    wrong = sorted(d for d, sha in used.items() if sha not in accepted.get(d, {}))
    missing = sorted(set(entries) - set(used))
    if wrong or missing:
        raise LlitError(
            f"backbone {name}: pre-trained on datasets that differ from {manifest_path(sequence, manifest_dir)} "
            f"({', '.join((wrong + missing)[:3])}); rebuild it with `llit-bench backbone build {name}`"
        )
    return [
        f"{name}: {record['parameters']:,} parameters, {record['steps']} steps on {sequence} ({len(used)} datasets, "
        f"all as in {manifest_path(sequence, manifest_dir)}: {_bytes_kinds([accepted[d][sha] for d, sha in used.items()])}), "
        f"{record['seconds']:.0f} s of wall time to pre-train" + (" (see the record's note)" if record.get("note") else ""),
        f"weights sha256 {record['weights_sha256']} (matches the file); built "
        + (f"at {record['git_revision']}" if record.get("git_revision") else "outside a git checkout")
        + f" by `{record['command']}`",
    ]
