"""`llit-bench run`: one method, one sequence, one protocol, one seed, checkpointed and resumable."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from .. import __version__
from ..data.loading import TaskData, load_task_data, locate_dataset
from ..data.windows import SequenceDims, StateNormalizer
from ..errors import LlitError
from ..eval import EnvPool, evaluate, evaluation_episodes
from ..manifest import manifest_hashes
from ..methods import TrainConfig, method_class
from ..models.dt import DTConfig
from ..provenance import (
    RUN_PACKAGES,
    atomic_torch_save,
    atomic_write_text,
    command_line,
    git_revision,
    hardware,
    package_versions,
)
from ..tasks import TaskCard, get_sequence, get_task
from .metrics import compute_metrics
from .spec import load_protocol

RESULT_SCHEMA_VERSION = 1


@dataclass
class RunConfig:
    """What `llit-bench run` does."""

    method: str
    """method name (see `llit-bench methods`)"""
    sequence: str
    """sequence name (see `llit-bench sequences`)"""
    protocol: str = "lite"
    """protocol id: smoke, lite, standard, full"""
    seed: int = 0
    """seed of the run: model init, batch order, dropout"""
    out: str = "runs"
    """results go to <out>/<sequence>/<protocol>/<method>/seed<seed>/"""
    root: str | None = None
    """Minari datasets root"""
    manifest_dir: str = "datasets"
    """where the dataset manifests are (hashes are checked against them)"""
    allow_dataset_mismatch: bool = False
    """use datasets whose sha256 differs from the manifest (recorded in the result)"""
    eval_workers: int = 2
    """processes that step the evaluation envs"""
    resume: bool = True
    """continue from the run's checkpoint if there is one"""
    progress: bool = True
    """show a progress bar"""
    extra: dict[str, Any] = field(default_factory=dict)
    """method coefficients to override (e.g. {"coef": 100})"""
    max_steps: int | None = None
    """stop after this many gradient steps (for tests of resuming); the run stays resumable"""

    def run_dir(self) -> Path:
        return Path(self.out) / self.sequence / self.protocol / self.method / f"seed{self.seed}"


def _load_checkpoint(path: Path) -> dict:
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # torch raises many kinds on a damaged file
        raise LlitError(f"corrupt checkpoint {path} ({e.__class__.__name__}); delete it or rerun with --no-resume") from None


def dataset_loader(cfg: RunConfig, hashes: dict[str, str]) -> Callable[[TaskCard, str], TaskData]:
    """`load(card, quality)`: a dataset from the run's root, read once, its sha256 checked against
    the manifests' `hashes` unless the run allows a mismatch."""
    loaded: dict[str, TaskData] = {}

    def load(card: TaskCard, quality: str) -> TaskData:
        did = locate_dataset(card, quality, cfg.root)
        if did not in loaded:
            expected = None if cfg.allow_dataset_mismatch else hashes.get(did)
            loaded[did] = load_task_data(card, did, cfg.root, expected_sha256=expected)
        return loaded[did]

    return load


def run(cfg: RunConfig) -> dict[str, Any]:
    """Train `cfg.method` through the sequence under the protocol; returns the result dict."""
    t_start = time.perf_counter()
    git_revision()  # the code this process was loaded from, before the checkout can move on
    cls = method_class(cfg.method)
    tasks = list(get_sequence(cfg.sequence))
    proto = load_protocol(cfg.protocol, cfg.sequence)
    cards = [get_task(t) for t in tasks]
    delta, n_tasks = proto.steps_per_task, len(tasks)
    run_dir = cfg.run_dir()
    result_path, ckpt_path = run_dir / "result.json", run_dir / "checkpoint.pt"

    # data: every dataset once, checked against the manifests
    t0 = time.perf_counter()
    hashes = manifest_hashes(cfg.manifest_dir)
    load_dataset = dataset_loader(cfg, hashes)
    datas = [load_dataset(card, proto.quality) for card in cards]
    by_id = {d.dataset_id: d for d in datas}
    load_seconds = time.perf_counter() - t0

    dims = SequenceDims.of(cards)
    norm = StateNormalizer.for_sequence(datas, dims.obs_dim, proto.state_statistics)  # per domain, frozen
    model_cfg = DTConfig(state_dim=dims.obs_dim, act_dim=dims.act_dim, context=proto.context, max_timestep=dims.max_timestep)
    method = cls(TrainConfig(batch_size=proto.batch_size, extra=dict(cfg.extra)), model_cfg, dims, norm, cfg.seed, n_tasks=n_tasks)
    method.load_dataset = load_dataset  # data outside the sequence (l2m's pre-training set), same checks
    method.sequence_name, method.cache_dir, method.progress = cfg.sequence, str(Path(cfg.out) / ".cache"), cfg.progress
    t0 = time.perf_counter()
    method.begin_sequence(datas)
    sequence_setup_seconds = time.perf_counter() - t0  # LLIT: language, grounding, sentence model

    eval_tasks = list(dict.fromkeys(tasks))  # cw20 repeats tasks: evaluate each once, map back to positions
    position_of = [eval_tasks.index(t) for t in tasks]
    episodes = evaluation_episodes(eval_tasks, proto.eval_episodes, proto.eval_seed, proto.horizon)

    state = {"task": 0, "step": 0, "success": [], "returns": [], "steps": [], "sps": [], "train_seconds": 0.0, "eval_seconds": 0.0}
    if cfg.resume and ckpt_path.exists():
        ckpt = _load_checkpoint(ckpt_path)
        if ckpt.get("config") != _identity(cfg, proto):
            raise LlitError(f"checkpoint {ckpt_path} belongs to a different run configuration; delete it or rerun with --no-resume")
        state = ckpt["progress"]
        t = state["task"]
        method.load_state_dict(ckpt["method"], datas[t] if t < n_tasks else None, delta)
        if hasattr(method, "attach_datasets"):
            method.attach_datasets(by_id)
        if cfg.progress:
            print(f"resuming {run_dir} at task {t}, step {state['step']}", file=sys.stderr)
    run_dir.mkdir(parents=True, exist_ok=True)

    pool = EnvPool(episodes, workers=cfg.eval_workers)
    total = n_tasks * delta
    done_steps = state["task"] * delta + state["step"]
    bar = tqdm(total=total, initial=done_steps, unit="step", desc=f"{cfg.method} {cfg.sequence}", disable=not cfg.progress, file=sys.stderr)
    stopped_early = False
    try:
        for t in range(state["task"], n_tasks):
            if state["step"] == 0:
                t0 = time.perf_counter()
                method.begin_task(t, datas[t], delta)
                state["task_setup_seconds"] = state.get("task_setup_seconds", 0.0) + time.perf_counter() - t0  # LLIT: ARM training
            t_seg, seg_steps = time.perf_counter(), 0
            for step in range(state["step"], delta):
                if cfg.max_steps is not None and done_steps >= cfg.max_steps:
                    stopped_early = True
                    break
                loss = method.train_step()
                seg_steps += 1
                done_steps += 1
                bar.update(1)
                if (step + 1) % proto.eval_every == 0:
                    seg = time.perf_counter() - t_seg
                    state["train_seconds"] += seg
                    state["sps"].append({"step": done_steps, "steps_per_s": round(seg_steps / seg, 2)})
                    res = evaluate(pool, method.act, dims, norm, proto.context, proto.target_return, len(eval_tasks), method.eval_shaping())
                    state["eval_seconds"] += res.seconds
                    state["success"].append([float(res.success[p]) for p in position_of])
                    state["returns"].append([float(res.returns[p]) for p in position_of])
                    state["steps"].append(done_steps)
                    bar.set_postfix(loss=f"{float(loss):.3f}", sps=f"{seg_steps / seg:.1f}", cur=f"{res.success[position_of[t]]:.2f}")
                    state["task"], state["step"] = t, step + 1
                    if step + 1 == delta:
                        method.end_task(t, datas[t])
                        state["task"], state["step"] = t + 1, 0
                    atomic_torch_save(ckpt_path, {"config": _identity(cfg, proto), "progress": state, "method": method.state_dict()})
                    t_seg, seg_steps = time.perf_counter(), 0
            if stopped_early:
                break
    except KeyboardInterrupt:
        raise LlitError(f"interrupted; the last checkpoint is {ckpt_path}; rerun the same command to resume") from None
    finally:
        bar.close()
        pool.close()
    if stopped_early:
        return {"stopped_at": done_steps, "checkpoint": str(ckpt_path)}

    success = np.asarray(state["success"])
    metrics = compute_metrics(success, np.asarray(state["steps"]), delta, proto.threshold, proto.consecutive)
    result = {
        "schema_version": RESULT_SCHEMA_VERSION,
        "method": {
            "name": cfg.method,
            "config": method.config(),
            "task_aware": cls.task_aware,
            "joint": cls.joint,
            "uses_language": cls.uses_language,
            "diagnostics": method.diagnostics(),
        },
        "protocol": {"id": proto.id, "version": proto.version, "spec": proto.to_dict()},
        "sequence": {"name": cfg.sequence, "tasks": tasks},
        "datasets": [
            {"task": d.card.id, "id": d.dataset_id, "sha256": d.sha256, "in_manifest": hashes.get(d.dataset_id) == d.sha256} for d in datas
        ],
        "state_normalisation": norm.describe(),
        "seed": cfg.seed,
        "success_matrix": {"steps": state["steps"], "tasks": tasks, "success": state["success"]},
        "returns_matrix": state["returns"],
        "metrics": metrics,
        "timing": {
            "load_seconds": round(load_seconds, 2),
            "train_seconds": round(state["train_seconds"], 2),
            "eval_seconds": round(state["eval_seconds"], 2),
            "setup_seconds": round(sequence_setup_seconds + state.get("task_setup_seconds", 0.0), 2),
            "wall_seconds_this_process": round(time.perf_counter() - t_start, 2),
            "train_steps_per_s": state["sps"],
        },
        "package_versions": package_versions(RUN_PACKAGES),
        "llit_bench_version": __version__,
        "git_revision": git_revision(),
        "hardware": hardware(),
        "command": command_line(),
        "run_config": {k: v for k, v in asdict(cfg).items() if k not in ("progress",)},
    }
    atomic_write_text(result_path, json.dumps(result, indent=1) + "\n")
    atomic_torch_save(run_dir / "model.pt", method.model.state_dict())
    try:
        from .plots import plot_success

        plot_success(result, run_dir / "success.png")
        if "pool_usage" in result["method"]["diagnostics"]:
            from .plots import plot_pool

            plot_pool(result, run_dir / "pool.png")
    except ImportError:
        pass
    return result


def _identity(cfg: RunConfig, proto) -> dict:
    """What must match for a checkpoint to be resumed: the method's defaults too, so a checkpoint
    written before a default changed is refused rather than finished under the new one."""
    return {
        "method": cfg.method,
        "sequence": cfg.sequence,
        "protocol": [proto.id, proto.version],
        "seed": cfg.seed,
        "extra": cfg.extra,
        "defaults": method_class(cfg.method).defaults,
    }


def summary_table(result: dict) -> str:
    m = result["metrics"]
    lines = [
        f"{result['method']['name']} on {result['sequence']['name']} ({result['protocol']['id']} v{result['protocol']['version']}, seed {result['seed']})"
    ]
    lines.append(f"  P {m['P']:.3f}   F {m['F']:.3f}   G {m['G']:.3f}")
    final = result["success_matrix"]["success"][-1]
    for task, s in zip(result["sequence"]["tasks"], final):
        lines.append(f"  {task:40s} final success {s:.2f}")
    tm = result["timing"]
    lines.append(
        f"  train {tm['train_seconds']:.0f} s, eval {tm['eval_seconds']:.0f} s, setup {tm.get('setup_seconds', 0):.0f} s, load {tm['load_seconds']:.1f} s"
    )
    return "\n".join(lines)
