"""One task's env as evaluation steps it: the simulator's own step, without the layers that add nothing there.

An evaluation asks an env for four things per step: the observation, the reward, whether the
episode ended, and the card's success flag. `make_env`'s gymnasium env answers them through
TimeLimit, OrderEnforcing and (for Meta-World) `MetaWorldTaskEnv`, and Meta-World's step computes
more than that on the way. `EvalEnv` calls the inner env directly and, for Meta-World, replaces
three of its helpers, on this env instance only, by versions that compute the same numbers with
less Python:

- `touching_object` (asked for the `grasp_success` info of most tasks): Meta-World builds a Python
  object per contact, twice; here the contact arrays are filtered at once and the forces summed
  in the same order, so the flag is the same.
- `_get_curr_obs_combined_no_goal`: the same values copied into one array, without `np.split`
  and nested `hstack`s.
- `Rotation.from_matrix(m).as_quat()` in the tasks' `_get_quat_objects`: scipy's compiled kernel
  called directly, without its array-API dispatch. It skips the orthogonality check only where
  the matrix is orthogonal 100 times tighter than scipy's own tolerance (1e-12), so the kernel
  scipy would reach is the one called; any other matrix goes through scipy's whole path. Only
  for the scipy versions the equality test ran on (`QUAT_SCIPY`); elsewhere scipy is used as is.

The gymnasium env stays the definition: `tests/test_eval_env.py` steps every Meta-World task and
the classic-control and MuJoCo tasks through both, from the evaluation's seeds and goals, and
requires equal observations, rewards, ends and success flags bit for bit. Other domains step
their gymnasium env unchanged (their step is cheap next to the policy's).
"""

from __future__ import annotations

import types
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..tasks import TaskCard

QUAT_SCIPY = ("1.17.",)
"""scipy versions (prefixes) whose `Rotation.from_matrix` the direct quaternion path was tested equal to"""
ORTHOGONAL = 1e-14
"""|m mᵀ - I| below which a matrix is taken for orthogonal without scipy's check (scipy's tolerance: 1e-12)"""


class GymEvalEnv:
    """The gymnasium env of `make_env` behind the evaluation interface: reset(seed, options) ->
    observation; step(action) -> (observation, reward, ended, success flag)."""

    def __init__(self, card: TaskCard, horizon: int):
        from . import make_env

        self.card, self.env, self.success_key = card, make_env(card, horizon), card.success.key

    def reset(self, seed: int | None, options: dict | None) -> np.ndarray:
        return self.env.reset(seed=seed, options=options)[0]

    def step(self, action) -> tuple[np.ndarray, float, bool, bool]:
        obs, r, term, trunc, info = self.env.step(int(action) if self.card.discrete_actions else action)
        return obs, float(r), bool(term or trunc), bool(info.get(self.success_key, False))

    def close(self) -> None:
        self.env.close()


class EvalEnv(GymEvalEnv):
    """The same interface, stepping Meta-World's env directly with the cheaper helpers (`accelerate`)."""

    def __init__(self, card: TaskCard, horizon: int):
        super().__init__(card, horizon)  # the gymnasium env still resets (rare next to steps)
        self.horizon = horizon
        self.t = 0
        self.inner = None
        if card.domain == "metaworld":
            self.inner = self.env.unwrapped._env  # MetaWorldTaskEnv's Meta-World env
            accelerate(self.inner)

    def reset(self, seed: int | None, options: dict | None) -> np.ndarray:
        self.t = 0
        return super().reset(seed, options)

    def step(self, action) -> tuple[np.ndarray, float, bool, bool]:
        if self.inner is None:
            return super().step(action)
        self.t += 1
        # MetaWorldTaskEnv.step's clip and dtype, then Meta-World's step; TimeLimit's truncation by count
        obs, r, term, trunc, info = self.inner.step(np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0))
        return obs, float(r), bool(term or trunc or self.t >= self.horizon), bool(info["success"])


def accelerate(env) -> None:
    """Give one Meta-World env the equal, cheaper helpers (this instance only; the class is untouched)."""
    data = env.data
    env._llit_pads = (data.geom("leftpad_geom").id, data.geom("rightpad_geom").id)
    env.touching_object = types.MethodType(_touching_object, env)
    env._get_curr_obs_combined_no_goal = types.MethodType(_curr_obs, env)
    quat = _quat_objects(type(env))
    if quat is not None:
        env._get_quat_objects = types.MethodType(quat, env)


def _touching_object(self, object_geom_id: int) -> bool:
    """Meta-World's `touching_object`: both pads in contact with the object with positive force."""
    c = self.data.contact
    g1, g2 = c.geom1, c.geom2
    on_object = (g1 == object_geom_id) | (g2 == object_geom_id)
    forces = []
    for pad in self._llit_pads:
        rows = np.flatnonzero(on_object & ((g1 == pad) | (g2 == pad)))
        f = self.data.efc_force
        forces.append(sum(f[a] for a in c.efc_address[rows]))  # Python's sum, in contact order, from 0
    return 0 < forces[0] and 0 < forces[1]


def _curr_obs(self) -> np.ndarray:
    """Meta-World's `_get_curr_obs_combined_no_goal`: hand (3), gripper opening (1), then each
    object's position (3) and quaternion (4), zero-padded to `_obs_obj_max_len`."""
    pos_hand = self.get_endeff_pos()
    right, left = self.data.body("rightclaw"), self.data.body("leftclaw")
    opening = np.clip(np.linalg.norm(right.xpos - left.xpos) / 0.1, 0.0, 1.0)
    obj_pos = self._get_pos_objects()
    assert len(obj_pos) % 3 == 0
    obj_quat = self._get_quat_objects()
    assert len(obj_quat) % 4 == 0
    out = np.zeros(4 + self._obs_obj_max_len)
    out[:3] = pos_hand
    out[3] = opening
    for i in range(min(len(obj_pos) // 3, len(obj_quat) // 4)):  # zip's pairing, as Meta-World's
        out[4 + 7 * i : 7 + 7 * i] = obj_pos[3 * i : 3 * i + 3]
        out[7 + 7 * i : 11 + 7 * i] = obj_quat[4 * i : 4 * i + 4]
    return out


def _quat_objects(cls):
    """`cls._get_quat_objects` with `Rotation` bound to the direct path, or None where it does not use
    scipy (or scipy is not a tested version)."""
    import scipy

    fn = cls._get_quat_objects
    if "Rotation" not in fn.__code__.co_names or not scipy.__version__.startswith(QUAT_SCIPY):
        return None
    scope = dict(fn.__globals__) | {"Rotation": _DirectRotation}
    return types.FunctionType(fn.__code__, scope, fn.__name__, fn.__defaults__, fn.__closure__)


class _DirectRotation:
    """`Rotation.from_matrix(m).as_quat()` for one (3, 3) matrix, through scipy's compiled kernel."""

    __slots__ = ("m",)

    def __init__(self, m):
        self.m = m

    @classmethod
    def from_matrix(cls, m):
        return cls(np.asarray(m, dtype=np.float64))

    def as_quat(self) -> np.ndarray:
        from scipy.spatial.transform import Rotation, _rotation_cy

        m = self.m
        if m.shape != (3, 3):
            return Rotation.from_matrix(m).as_quat()
        g = m @ m.T
        g.flat[::4] -= 1.0
        if not (np.abs(g).max() < ORTHOGONAL and np.dot(np.cross(m[0], m[1]), m[2]) > 0.5):  # orthogonal, det +1
            return Rotation.from_matrix(m).as_quat()  # scipy decides (and raises for a reflection)
        q = _rotation_cy._from_matrix_orthogonal(m)
        return _rotation_cy.as_quat(q[None], canonical=False, scalar_first=False)[0]
