"""Pack runs into a submission; re-run one seed of a submission and compare success matrices.

The rerun is rebuilt from what the result records, not from what it was given: the method and its
resolved config (`methods.from_record`), the sequence, protocol and seed.

Tolerance: the largest absolute difference between two entries of the success matrix. On the
machine kind a run was made on, a rerun is exact (0.0; the protocol fixes every seed). Across
CPUs, float reductions differ in their last bits and a policy can flip an episode: the default
tolerance, 0.2, allows one episode of five to flip in an entry of a `lite` run.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..errors import LlitError
from ..methods import from_record
from ..protocol.result import Result
from ..provenance import atomic_write_text, git_revision, hardware
from .validate import read_json, submission_problems

DEFAULT_TOLERANCE = 0.2


def pack(result_files: list[Path], submitter: str, code: str) -> dict:
    runs = [Result.from_dict(read_json(p)) for p in result_files]
    if not runs:
        raise LlitError("pack: no result files given")
    first = runs[0]
    return {
        "schema_version": 1,
        "method": first.method.name,
        "sequence": first.sequence.name,
        "protocol": first.protocol.id,
        "submitter": submitter,
        "code": code,
        "runs": [r.to_dict() for r in sorted(runs, key=lambda r: r.seed)],
    }


def verify(
    path: Path,
    seed: int | None = None,
    root: str | None = None,
    tolerance: float = DEFAULT_TOLERANCE,
    write: bool = False,
    manifest_dir: str = "datasets",
    keep: str | None = None,
) -> dict:
    """Re-run one seed from its recorded config; returns the verification record.

    With `keep`, the rerun's run folder goes there and stays (its result.json, for a look at a failed
    verification), and an interrupted verification resumes from its checkpoint; without it, the
    rerun runs in a temporary folder that is removed."""
    from ..protocol import RunConfig, run

    git_revision()  # read now: the rerun takes as long as the run, and the checkout may move on
    sub = read_json(path)
    problems = submission_problems(sub, manifest_dir)
    if problems:
        raise LlitError(f"{path}: {problems[0]}; fix it before verifying (llit-bench leaderboard validate {path})")
    runs = {r.seed: r for r in (Result.from_dict(d) for d in sub["runs"])}
    seed = min(runs) if seed is None else seed
    if seed not in runs:
        raise LlitError(f"{path}: no run with seed {seed}; it has {sorted(runs)}")
    recorded = runs[seed]
    rc = recorded.run_config
    config = from_record(recorded.method.name, recorded.method.config)
    threads = recorded.hardware.get("torch_threads")
    if threads:  # the run's float reductions split over this many threads; rerun with the same
        import torch

        torch.set_num_threads(int(threads))
    folder = contextlib.nullcontext(keep) if keep else tempfile.TemporaryDirectory()
    with folder as tmp:
        cfg = RunConfig(
            method=recorded.method.name,
            sequence=recorded.sequence.name,
            protocol=recorded.protocol.id,
            seed=recorded.seed,
            out=tmp,
            root=root if root is not None else rc.get("root"),
            manifest_dir=manifest_dir,
            eval_workers=rc.get("eval_workers", 2),
            resume=bool(keep),
            progress=False,
            extra=config.to_dict(),
        )
        fresh = run(cfg)
    a, b = np.asarray(recorded.success_matrix.success), np.asarray(fresh.success_matrix.success)
    if a.shape != b.shape:
        raise LlitError(f"verify: the rerun's success matrix has shape {b.shape}, the submission's {a.shape}")
    gap = np.abs(a - b)
    diff = float(gap.max())
    differ = np.argwhere(gap > 1e-9)  # (evaluation, task) of every entry that changed
    record = {
        "seed": seed,
        "max_abs_diff": round(diff, 6),
        "tolerance": tolerance,
        "passed": diff <= tolerance,
        "entries_differing": int(len(differ)),
        "first_difference": _first_difference(recorded.success_matrix, a, b, differ),
        "hardware": hardware().get("cpu"),
        # a rerun on other code can pass only by tolerance: say which code ran, next to the run's
        "git_revision": git_revision(),
        "run_git_revision": recorded.git_revision,
        "date": datetime.now(timezone.utc).date().isoformat(),
    }
    if keep:
        record["rerun"] = str(cfg.run_dir() / "result.json")
    if write and record["passed"]:
        sub["verified"] = record
        atomic_write_text(Path(path), json.dumps(sub, indent=1) + "\n")
    return record


def _first_difference(matrix, a: np.ndarray, b: np.ndarray, differ: np.ndarray) -> dict | None:
    """The earliest evaluation at which the rerun differs: where to start looking."""
    if not len(differ):
        return None
    i, j = (int(x) for x in differ[0])  # argwhere is in row-major order: earliest evaluation first
    return {"step": matrix.steps[i], "task": matrix.tasks[j], "recorded": float(a[i, j]), "rerun": float(b[i, j])}
