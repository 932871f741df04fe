"""Evaluation with the model in the loop against stepping the same environments with the expert alone.

100 episodes at once: the ten CW10 tasks × 10 held-out goals, horizon 200, as a protocol's
evaluation runs them (2 env worker processes, one batched model call per environment step).
The reference steps the same 100 episodes in one process with each task's scripted expert and
no model: the cost of the simulation itself. An untrained model acts: Meta-World episodes never
terminate early, so both sides step exactly 100 × 200 times.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from llit_bench.data.windows import SequenceDims, StateNormalizer
from llit_bench.envs import make_env
from llit_bench.eval import EnvPool, evaluate, evaluation_episodes
from llit_bench.experts import make_expert
from llit_bench.methods import RunContext, TrainConfig, build_method
from llit_bench.models.dt import DTConfig
from llit_bench.tasks import get_sequence, get_task

TASKS = list(get_sequence("cw10"))
EPISODES_PER_TASK = 10
HORIZON = 200


def expert_alone(episodes) -> int:
    """Step every episode with its task's expert, in this process; returns env steps."""
    steps = 0
    envs: dict[str, tuple] = {}
    for e in episodes:
        if e.task_id not in envs:
            card = get_task(e.task_id)
            envs[e.task_id] = (make_env(card, e.horizon), make_expert(card))
        env, expert = envs[e.task_id]
        obs, _ = env.reset(seed=e.seed, options=e.options)
        expert.reset()
        for _ in range(e.horizon):
            obs, _, term, trunc, _ = env.step(expert(obs))
            steps += 1
            if term or trunc:
                break
    for env, _ in envs.values():
        env.close()
    return steps


def test_eval_steps_per_second(benchmark, record):
    torch.set_num_threads(2)
    episodes = evaluation_episodes(TASKS, EPISODES_PER_TASK, eval_seed=0, horizon=HORIZON)
    cards = [get_task(t) for t in TASKS]
    dims = SequenceDims.of(cards)
    norm = StateNormalizer(np.zeros(dims.obs_dim), np.ones(dims.obs_dim))
    model = DTConfig(state_dim=dims.obs_dim, act_dim=dims.act_dim, max_timestep=dims.max_timestep)
    method = build_method("finetune", {}, RunContext(TrainConfig(), model, dims, norm, seed=0, sequence="cw10", n_tasks=len(TASKS)))
    pool = EnvPool(episodes, workers=2)
    ref: list[tuple[int, float]] = []
    ours: list[int] = []

    def reference_round():
        t0 = time.perf_counter()
        n = expert_alone(episodes)
        ref.append((n, time.perf_counter() - t0))

    def evaluation():
        ours.append(evaluate(pool, method.act, dims, norm, 20, 1.0, len(TASKS)).env_steps)

    try:
        benchmark.pedantic(evaluation, setup=reference_round, rounds=2, warmup_rounds=0)
    finally:
        pool.close()
    ours_sps = ours[-1] / benchmark.stats.stats.median
    ref_sps = ref[-1][0] / sorted(s for _, s in ref)[len(ref) // 2]
    record(
        "eval_100_episodes",
        episodes=len(episodes),
        env_steps=ours[-1],
        model_in_loop_steps_per_s=ours_sps,
        expert_alone_steps_per_s=ref_sps,
        ratio_to_expert_alone=ours_sps / ref_sps,
        eval_workers=2,
    )
    assert ours[-1] == ref[-1][0] == len(episodes) * HORIZON
