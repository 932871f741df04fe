"""The evaluation env (`envs/eval_env.py`) against gymnasium's `make` of the same card, bit for bit.

Every registered task, two evaluation episodes each from the protocol's own seeds and goals, with
actions that alternate between the task's scripted expert (so grasps, contacts and successes
happen) and uniform noise (so states leave the expert's path). Observations must be the same
bytes, rewards the same floats, ends and success flags the same.
"""

from __future__ import annotations

import numpy as np
import pytest

from llit_bench.envs import evaluation_reset, make_env
from llit_bench.envs.eval_env import EvalEnv, _DirectRotation
from llit_bench.experts import make_expert
from llit_bench.tasks import get_task, list_tasks

EPISODES = 2
STEPS = 60  # long enough for the experts to reach and grasp (the first contacts come within ~40 steps)


def _steps(env_step, card, obs, expert, rng, steps: int):
    out = []
    for t in range(steps):
        a = (
            np.asarray(expert(obs), dtype=np.float32)
            if t % 3
            else rng.uniform(-1, 1, len(card.action_descriptions["space"])).astype(np.float32)
        )
        if card.discrete_actions:
            a = int(a) if np.ndim(a) == 0 else int(np.argmax(a))
        obs, r, done, success = env_step(a)
        out.append((np.asarray(obs).tobytes(), np.asarray(obs).dtype.str, float(r), bool(done), bool(success)))
        if done:
            break
    return out


def _trace_gym(card, horizon):
    env = make_env(card, horizon)

    def step(a):
        obs, r, term, trunc, info = env.step(a)
        return obs, r, term or trunc, info.get(card.success.key, False)

    trace = []
    for j in range(EPISODES):
        seed, options = evaluation_reset(0, j, card.domain)
        obs, _ = env.reset(seed=seed, options=options)
        expert = make_expert(card)
        expert.reset()
        trace.append((obs.tobytes(), _steps(step, card, obs, expert, np.random.default_rng(j), horizon)))
    env.close()
    return trace


def _trace_eval(card, horizon):
    env = EvalEnv(card, horizon)
    trace = []
    for j in range(EPISODES):
        seed, options = evaluation_reset(0, j, card.domain)
        obs = env.reset(seed, options)
        expert = make_expert(card)
        expert.reset()
        trace.append((obs.tobytes(), _steps(env.step, card, obs, expert, np.random.default_rng(j), horizon)))
    env.close()
    return trace


@pytest.mark.parametrize("task_id", list_tasks())
def test_eval_env_equals_gymnasium(task_id):
    card = get_task(task_id)
    horizon = min(STEPS, card.horizon)
    expected, got = _trace_gym(card, horizon), _trace_eval(card, horizon)
    assert [len(s) for _, s in got] == [len(s) for _, s in expected]
    assert got == expected


def test_eval_env_ends_at_its_horizon():
    card = get_task("metaworld/reach-v3")
    env = EvalEnv(card, 5)
    env.reset(*evaluation_reset(0, 0, card.domain))
    ends = [env.step(np.zeros(4, dtype=np.float32))[2] for _ in range(5)]
    assert ends == [False] * 4 + [True]


def test_direct_quaternion_equals_scipy_and_defers_on_bad_matrices():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    for _ in range(200):
        m = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        assert np.array_equal(_DirectRotation.from_matrix(m).as_quat(), Rotation.from_matrix(m).as_quat())
    skew = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_matrix() + 1e-6  # not orthogonal: scipy orthogonalises
    assert np.array_equal(_DirectRotation.from_matrix(skew).as_quat(), Rotation.from_matrix(skew).as_quat())
    with pytest.raises(ValueError, match="determinant"):  # a reflection: scipy's own refusal
        _DirectRotation.from_matrix(np.diag([1.0, 1.0, -1.0])).as_quat()
