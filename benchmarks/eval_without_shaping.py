"""Does llit forget through its auxiliary reward model? Its final model, evaluated with and without
the ARM's shaping of the return-to-go, on the final evaluation's episodes.

    PYTHONPATH=<checkout of the run's revision> python benchmarks/eval_without_shaping.py --root ROOT --out RUNS

The run's checkpoint after its last task holds the final model and ARM. With shaping, the
evaluation must reproduce the result's final row exactly (checked); without it, the same
episodes and model tell how much of each task's final success the shaping by the final ARM gives
or takes. Writes `benchmarks/results/llit_shaping_ablation.json`.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from llit_bench.eval import EnvPool, evaluate
from llit_bench.protocol.run import SLOTS_PER_TASK, RunConfig, _episodes, load_checkpoint, prepare
from llit_bench.provenance import atomic_write_text, git_revision, hardware, package_versions

OUT = Path(__file__).parent / "results" / "llit_shaping_ablation.json"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", required=True)
    ap.add_argument("--out", required=True, help="the runs folder that holds the finished run's checkpoint")
    ap.add_argument("--method", default="llit")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = RunConfig(method=args.method, sequence="cw10", protocol="lite", seed=args.seed, root=args.root, out=args.out, progress=False)
    run = prepare(cfg)
    progress = load_checkpoint(run)
    assert progress is not None and progress.task == len(run.tasks), "the run has not finished"
    final = run.schedule[-1]
    eps = _episodes(run, final)
    pool = EnvPool.for_episodes(eps, per_task=SLOTS_PER_TASK, workers=cfg.eval_workers)
    rows, seconds = {}, {}
    try:
        for name, shaping in (("shaped", run.method.eval_shaping()), ("unshaped", None)):
            t0 = time.perf_counter()
            res = evaluate(pool, eps, run.method.act, run.dims, run.norm, run.proto.context, run.proto.target_return, shaping)
            seconds[name] = round(time.perf_counter() - t0, 1)
            success, _, _ = res.per_task(len(run.eval_tasks))
            rows[name] = [float(success[p]) for p in run.position_of]
    finally:
        pool.close()
    recorded = progress.success[-1]
    assert rows["shaped"] == recorded, f"the shaped evaluation does not reproduce the final row: {rows['shaped']} vs {recorded}"
    out = {
        "what": f"{args.method} cw10 lite v4 seed {args.seed}: the final model on the final evaluation's 50 episodes per task, with the ARM's return-to-go shaping (as the run) and without it",
        "tasks": list(run.tasks),
        "episodes_per_task": list(final.episodes),
        "final_success_shaped": rows["shaped"],
        "final_success_unshaped": rows["unshaped"],
        "shaped_reproduces_the_result": True,
        "seconds": seconds,
        "git_revision": git_revision(),
        "hardware": hardware(),
        "package_versions": package_versions(["torch", "metaworld", "mujoco"]),
        "date": time.strftime("%Y-%m-%d"),
    }
    atomic_write_text(OUT, json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: out[k] for k in ("final_success_shaped", "final_success_unshaped")}))


if __name__ == "__main__":
    main()
