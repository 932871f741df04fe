"""Collection speed against the bare env-plus-policy loop, measured in one run.

    python benchmarks/bench_collect.py [--episodes 60] [--tasks metaworld/hammer-v3 ...]

The reference is what a user would write by hand: `gym.make` the task, build its expert, and step
episodes with no recording. `collect` does the same work plus buffering, the Minari write and the
manifest; with 2 workers it splits chunks over two processes. Ratios are against the reference's
steps per second. Writes `benchmarks/results/collect.json`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from llit_bench.collect import CollectConfig, collect, rollout
from llit_bench.collect.rollout import plan_episodes
from llit_bench.envs import make_env
from llit_bench.envs.metaworld_env import goal_tasks
from llit_bench.experts import make_expert
from llit_bench.provenance import hardware, package_versions
from llit_bench.tasks import get_task

DEFAULT_TASKS = ["metaworld/hammer-v3", "metaworld/push-v3", "metaworld/window-close-v3", "metaworld/stick-pull-v3"]


def bare_loop(task_ids: list[str], episodes: int) -> tuple[int, float]:
    """Steps and seconds of the plain loop over the same episodes (same goals, same policy)."""
    steps, t0 = 0, time.perf_counter()
    for task_id in task_ids:
        card = get_task(task_id)
        env, expert = make_env(card), make_expert(card)
        for plan in plan_episodes(card, "expert", range(episodes), seed=0):
            obs, _ = env.reset(seed=plan.seed, options=plan.options)
            done = False
            while not done:
                obs, _, terminated, truncated, _ = env.step(expert(obs))
                steps += 1
                done = terminated or truncated
        env.close()
    return steps, time.perf_counter() - t0


def collect_run(task_ids: list[str], episodes: int, workers: int) -> tuple[int, float]:
    with tempfile.TemporaryDirectory() as root:
        cfg = CollectConfig(
            tasks=task_ids,
            episodes=episodes,
            workers=workers,
            root=root,
            progress=False,
            manifest=str(Path(root) / "m.json"),
            log=lambda m: None,
        )
        t0 = time.perf_counter()
        written = collect(cfg)
        return sum(w["steps"] for w in written), time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--tasks", nargs="+", default=DEFAULT_TASKS)
    p.add_argument("--output", default=str(Path(__file__).parent / "results" / "collect.json"))
    args = p.parse_args()
    rows = {}

    def cold(fn):  # every contender starts with empty per-process caches (env, Meta-World goals)
        def run():
            goal_tasks.cache_clear()
            rollout._ENV_CACHE.clear()
            return fn()

        return run

    for name, fn in [
        ("bare_loop", lambda: bare_loop(args.tasks, args.episodes)),
        ("collect_1_worker", lambda: collect_run(args.tasks, args.episodes, 1)),
        ("collect_2_workers", lambda: collect_run(args.tasks, args.episodes, 2)),
    ]:
        steps, seconds = cold(fn)()
        rows[name] = {"steps": steps, "seconds": round(seconds, 2), "steps_per_s": round(steps / seconds, 1)}
        print(f"{name:18s} {steps:7d} steps {seconds:7.1f} s {steps / seconds:8.0f} steps/s", file=sys.stderr)
    ref = rows["bare_loop"]["steps_per_s"]
    for r in rows.values():
        r["ratio_to_bare"] = round(r["steps_per_s"] / ref, 3)
    out = {
        "tasks": args.tasks,
        "episodes_per_task": args.episodes,
        "results": rows,
        "hardware": hardware(),
        "package_versions": package_versions(),
    }
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: v["ratio_to_bare"] for k, v in rows.items()}))


if __name__ == "__main__":
    main()
