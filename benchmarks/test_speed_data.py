"""Collection against the bare env-plus-policy loop (1 and 2 workers), and dataset loading.

Collection: the same episodes (same goals, same expert) stepped by a hand-written loop with no
recording, then by `collect` (buffering, the Minari write, the manifest), cold caches each time.
Loading: the cw10 expert set (needs `llit-bench collect --sequence cw10`; skipped otherwise),
llit-bench's flat-array loader against plain `minari.load_dataset` + reading every episode.
"""

from __future__ import annotations

import time
import tracemalloc

import pytest

from benchmarks.bench_collect import bare_loop, collect_run
from llit_bench.collect import rollout
from llit_bench.data.loading import load_task_data
from llit_bench.envs.metaworld_env import goal_tasks
from llit_bench.errors import LlitError
from llit_bench.store import dataset_path, locate_dataset
from llit_bench.tasks import get_sequence, get_task

COLLECT_TASKS = ["metaworld/hammer-v3", "metaworld/push-v3"]
COLLECT_EPISODES = 20


def _cold(fn):
    goal_tasks.cache_clear()
    rollout._ENV_CACHE.clear()
    return fn()


@pytest.mark.parametrize("workers", [1, 2])
def test_collect_steps_per_second(benchmark, record, workers):
    ref: list[tuple[int, float]] = []
    ours: list[int] = []

    def reference_round():
        t0 = time.perf_counter()
        n, _ = _cold(lambda: bare_loop(COLLECT_TASKS, COLLECT_EPISODES))
        ref.append((n, time.perf_counter() - t0))

    def collection():
        ours.append(_cold(lambda: collect_run(COLLECT_TASKS, COLLECT_EPISODES, workers))[0])

    benchmark.pedantic(collection, setup=reference_round, rounds=2, warmup_rounds=0)
    ours_sps = ours[-1] / benchmark.stats.stats.median
    ref_sps = ref[-1][0] / sorted(s for _, s in ref)[len(ref) // 2]
    record(
        f"collect_{workers}_worker{'s' if workers > 1 else ''}",
        tasks=COLLECT_TASKS,
        episodes_per_task=COLLECT_EPISODES,
        collect_steps_per_s=ours_sps,
        bare_loop_steps_per_s=ref_sps,
        ratio_to_bare_loop=ours_sps / ref_sps,
    )
    assert ours[-1] == ref[-1][0]


def _cw10_ids():
    out = []
    for t in get_sequence("cw10"):
        card = get_task(t)
        try:
            out.append((card, locate_dataset(card, "expert")))
        except LlitError:
            pytest.skip("cw10 expert datasets not collected (llit-bench collect --sequence cw10)")
    return out


def test_load_cw10(benchmark, record):
    import minari

    sets = _cw10_ids()
    ref: list[float] = []

    def reference_round():  # plain Minari: open each dataset and read every episode
        t0 = time.perf_counter()
        for _, did in sets:
            for ep in minari.load_dataset(did).iterate_episodes():
                ep.observations.sum()
        ref.append(time.perf_counter() - t0)

    def load():
        return [load_task_data(card, did) for card, did in sets]

    datas = benchmark.pedantic(load, setup=reference_round, rounds=2, warmup_rounds=0)
    tracemalloc.start()
    load()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    hdf5_bytes = sum((dataset_path(did) / "data" / "main_data.hdf5").stat().st_size for _, did in sets)
    array_bytes = sum(d.observations.nbytes + d.actions.nbytes + d.rewards.nbytes + d.rtg.nbytes + d.timesteps.nbytes for d in datas)
    record(
        "load_cw10_expert",
        datasets=len(sets),
        transitions=sum(len(d) for d in datas),
        llit_load_seconds=benchmark.stats.stats.median,
        minari_read_seconds=sorted(ref)[len(ref) // 2],
        ratio_time_to_minari=benchmark.stats.stats.median / sorted(ref)[len(ref) // 2],
        peak_python_mib=peak / 2**20,
        resident_arrays_mib=array_bytes / 2**20,
        hdf5_mib=hdf5_bytes / 2**20,
    )
    assert sum(len(d) for d in datas) > 0
