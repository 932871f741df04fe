"""Evaluation with the model in the loop: the evaluation env (`envs/eval_env.py`) against gymnasium's.

100 episodes at once: the ten CW10 tasks × 10 evaluation goals, horizon 200, as a protocol's
evaluation runs them (2 env worker processes, one batched model call per environment step, an
untrained finetune DT acting; Meta-World episodes never end early, so every side steps exactly
100 × 200 times). Rounds alternate between a pool of `EvalEnv`s and a pool of the gymnasium envs
`make_env` builds, on the same episodes, so the two share the machine's state; their returns and
success must be equal. A third figure is the cost of the physics alone: `mj_step` × frame_skip on
the same models, in one process, per env step.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np
import torch

from llit_bench.data.windows import SequenceDims, StateNormalizer
from llit_bench.envs import evaluation_reset
from llit_bench.envs.eval_env import EvalEnv, GymEvalEnv
from llit_bench.eval import EnvPool, evaluate, evaluation_episodes
from llit_bench.methods import RunContext, TrainConfig, build_method
from llit_bench.models.dt import DTConfig
from llit_bench.tasks import get_sequence, get_task

TASKS = list(get_sequence("cw10"))
EPISODES_PER_TASK = 10
HORIZON = 200


def _per_step_seconds(make, card, steps: int = 200) -> float:
    """Seconds per step of one env of `card`, stepped in this process with uniform actions."""
    env = make(card, steps)
    env.reset(*evaluation_reset(0, 0, card.domain))
    acts = np.random.default_rng(0).uniform(-1, 1, (steps, 4)).astype(np.float32)
    t0 = time.perf_counter()
    for a in acts:
        env.step(a)
    out = (time.perf_counter() - t0) / steps
    env.close()
    return out


def _bare_physics_seconds(card, steps: int = 200) -> float:
    env = EvalEnv(card, steps)
    env.reset(*evaluation_reset(0, 0, card.domain))
    m, d, fs = env.inner.model, env.inner.data, env.inner.frame_skip
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d, nstep=fs)
    out = (time.perf_counter() - t0) / steps
    env.close()
    return out


def test_eval_steps_per_second(benchmark, record):
    torch.set_num_threads(2)
    episodes = evaluation_episodes(TASKS, EPISODES_PER_TASK, eval_seed=0, horizon=HORIZON)
    cards = [get_task(t) for t in TASKS]
    dims = SequenceDims.of(cards)
    norm = StateNormalizer(np.zeros(dims.obs_dim), np.ones(dims.obs_dim))
    model = DTConfig(state_dim=dims.obs_dim, act_dim=dims.act_dim, max_timestep=dims.max_timestep)
    method = build_method("finetune", {}, RunContext(TrainConfig(), model, dims, norm, seed=0, sequence="cw10", n_tasks=len(TASKS)))
    pools = {kind: EnvPool.for_episodes(episodes, workers=2, envs=kind) for kind in ("eval", "gym")}
    results, gym_seconds = {}, []

    def run(kind):
        return evaluate(pools[kind], episodes, method.act, dims, norm, 20, 1.0)

    def reference_round():
        t0 = time.perf_counter()
        results["gym"] = run("gym")
        gym_seconds.append(time.perf_counter() - t0)

    def evaluation():
        results["eval"] = run("eval")

    try:
        run("eval"), run("gym")  # every worker has drawn its goals and compiled its models
        benchmark.pedantic(evaluation, setup=reference_round, rounds=3, warmup_rounds=0)
    finally:
        for pool in pools.values():
            pool.close()
    a, b = results["eval"], results["gym"]
    assert a.env_steps == b.env_steps == len(episodes) * HORIZON
    assert np.array_equal(a.episode_return, b.episode_return) and np.array_equal(a.episode_success, b.episode_success)
    eval_sps = a.env_steps / benchmark.stats.stats.median
    gym_sps = b.env_steps / sorted(gym_seconds)[len(gym_seconds) // 2]
    per_task = {}
    for c in cards:  # the three alternate, three times each; the median of each
        times = {"eval_env_us": [], "gym_env_us": [], "bare_physics_us": []}
        for _ in range(3):
            times["eval_env_us"].append(_per_step_seconds(EvalEnv, c))
            times["gym_env_us"].append(_per_step_seconds(GymEvalEnv, c))
            times["bare_physics_us"].append(_bare_physics_seconds(c))
        per_task[c.id] = {k: round(float(np.median(v)) * 1e6, 1) for k, v in times.items()}
    mean = {k: float(np.mean([row[k] for row in per_task.values()])) for k in ("eval_env_us", "gym_env_us", "bare_physics_us")}
    record(
        "eval_100_episodes",
        episodes=len(episodes),
        env_steps=a.env_steps,
        eval_env_steps_per_s=eval_sps,
        gym_env_steps_per_s=gym_sps,
        ratio_eval_env_to_gym=eval_sps / gym_sps,
        eval_workers=2,
        torch_threads=2,
        env_step_in_process_mean_us=mean,
        eval_env_over_bare_physics=mean["eval_env_us"] / mean["bare_physics_us"],
        gym_env_over_bare_physics=mean["gym_env_us"] / mean["bare_physics_us"],
        env_step_in_process_us=per_task,
    )
