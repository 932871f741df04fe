"""A grid of runs, methods × seeds on one sequence and protocol, that skips finished runs.

Each cell is exactly `llit-bench run` (same result file, same checkpoint), so a grid that is
interrupted resumes where it stopped: finished cells are skipped and the interrupted one goes on
from its checkpoint. A cell that fails is reported and the grid goes on with the next one. With
`pack_dir`, each method whose seeds have all finished is packed into a leaderboard submission
(`<pack_dir>/<method>-<sequence>-<protocol>.json`), so a long grid is never lost.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .errors import Interrupted, LlitError
from .leaderboard import pack, submission_problems
from .protocol import Result, RunConfig, Stopped, run
from .provenance import atomic_write_text


@dataclass
class GridConfig:
    """What `llit-bench grid` does."""

    methods: list[str]
    """method names, run in this order"""
    seeds: list[int]
    """seeds of every method"""
    sequence: str
    """sequence name"""
    protocol: str = "lite"
    """protocol id"""
    base: RunConfig | None = None
    """everything else of a run (out, root, eval workers, method coefficients); method, sequence, protocol and seed are set per cell"""
    pack_dir: str | None = None
    """pack each finished method into a submission here (None: do not pack)"""
    submitter: str = "llit-bench developers"
    """who submits (for packing)"""
    code: str = ""
    """link to the code that made the runs (for packing)"""
    cells: list[tuple[str, int]] = field(init=False)

    def __post_init__(self):
        if not self.methods or not self.seeds:
            raise LlitError("grid: give at least one method and one seed, e.g. --methods finetune,l2m --seeds 0,1,2")
        self.cells = [(m, s) for m in self.methods for s in self.seeds]


def cell_config(cfg: GridConfig, method: str, seed: int) -> RunConfig:
    base = cfg.base or RunConfig(method=method, sequence=cfg.sequence)
    return replace(base, method=method, sequence=cfg.sequence, protocol=cfg.protocol, seed=seed)


def run_grid(cfg: GridConfig, log=print) -> list[dict[str, Any]]:
    """Run every unfinished cell; returns one row per cell: method, seed, status, P, F, G, error, result path."""
    rows = []
    for i, (method, seed) in enumerate(cfg.cells, 1):
        rc = cell_config(cfg, method, seed)
        path = rc.run_dir() / "result.json"
        row: dict[str, Any] = {"method": method, "seed": seed, "result": str(path)}
        metrics: dict[str, float] = {}
        if path.exists():
            row["status"] = "skipped (finished)"
            metrics = Result.from_json(path.read_text()).metrics
        else:
            log(f"[{i}/{len(cfg.cells)}] {method} seed {seed}: running")
            try:
                result = run(rc)
            except Interrupted:
                raise
            except LlitError as e:
                row |= {"status": "failed", "error": str(e)}
                log(f"[{i}/{len(cfg.cells)}] {method} seed {seed}: failed: {e}")
                rows.append(row)
                continue
            if isinstance(result, Stopped):
                row["status"] = f"stopped at step {result.stopped_at}"
            else:
                row["status"] = "done"
                metrics = result.metrics
        row |= metrics
        rows.append(row)
        log(
            f"[{i}/{len(cfg.cells)}] {method} seed {seed}: {row['status']}"
            + (f", P {row['P']:.3f} F {row['F']:.3f} G {row['G']:.3f}" if "P" in row else "")
        )
        if cfg.pack_dir and seed == cfg.seeds[-1]:
            mine = [r for r in rows if r["method"] == method and "P" in r]
            if len(mine) == len(cfg.seeds):
                sub = pack([Path(r["result"]) for r in mine], cfg.submitter, cfg.code)
                problems = submission_problems(sub, rc.manifest_dir)
                out = Path(cfg.pack_dir) / f"{method}-{cfg.sequence}-{cfg.protocol}.json"
                if problems:
                    log(f"{method}: not packed: {problems[0]}")
                else:
                    out.parent.mkdir(parents=True, exist_ok=True)
                    atomic_write_text(out, json.dumps(sub, indent=1) + "\n")
                    log(f"{method}: packed {len(mine)} seeds into {out}")
    return rows


def grid_table(rows: list[dict[str, Any]]) -> str:
    """One line per cell, then P, F, G mean ± std per method over its finished seeds."""
    import numpy as np

    lines = [f"{'method':<16}{'seed':>5}  {'P':>6} {'F':>6} {'G':>6}  status"]
    for r in rows:
        m = "".join(f" {r[k]:6.3f}" if k in r else "      -" for k in ("P", "F", "G"))
        lines.append(f"{r['method']:<16}{r['seed']:>5} {m}  {r['status']}")
    lines.append("")
    for method in dict.fromkeys(r["method"] for r in rows):
        done = [r for r in rows if r["method"] == method and "P" in r]
        if done:
            stats = "  ".join(f"{k} {np.mean([r[k] for r in done]):.3f} ± {np.std([r[k] for r in done]):.3f}" for k in ("P", "F", "G"))
            lines.append(f"{method:<16}{len(done)} seeds  {stats}")
    return "\n".join(lines)
