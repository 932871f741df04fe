"""Analytic MuJoCo experts: LQR from the model's own linearisation, and inverse-kinematics PD for Reacher.

The LQR gains are not hand-tuned: the env's dynamics are linearised at the upright equilibrium by
central finite differences of one env step (`frame_skip` MuJoCo steps with the control held), and
the discrete Riccati equation is solved by fixed-point iteration.
"""

from __future__ import annotations

from functools import cache

import numpy as np


def solve_dare_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, iters: int = 10000) -> np.ndarray:
    """Gain K of the infinite-horizon discrete LQR (u = -K x), by iterating the Riccati recursion."""
    P = Q.copy()
    for _ in range(iters):
        BtP = B.T @ P
        K = np.linalg.solve(R + BtP @ B, BtP @ A)
        P_next = Q + A.T @ P @ (A - B @ K)
        if np.max(np.abs(P_next - P)) < 1e-10:
            P = P_next
            break
        P = P_next
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def linearise(env_id: str, eps: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of x' = A x + B u for one env step around qpos = qvel = 0, u = 0; x = (qpos, qvel)."""
    import gymnasium as gym

    env = gym.make(env_id).unwrapped
    model, data = env.model, env.data
    nq, nv, nu = model.nq, model.nv, model.nu

    def step(x, u):
        env.set_state(x[:nq], x[nq:])
        env.do_simulation(u, env.frame_skip)
        return np.concatenate([data.qpos, data.qvel])

    x0, u0 = np.zeros(nq + nv), np.zeros(nu)
    A = np.stack([(step(x0 + eps * e, u0) - step(x0 - eps * e, u0)) / (2 * eps) for e in np.eye(nq + nv)], axis=1)
    B = np.stack([(step(x0, u0 + eps * e) - step(x0, u0 - eps * e)) / (2 * eps) for e in np.eye(nu)], axis=1)
    env.close()
    return A, B


@cache
def _lqr_gain(env_id: str, q: tuple[float, ...], r: tuple[float, ...]) -> np.ndarray:
    A, B = linearise(env_id)
    return solve_dare_gain(A, B, np.diag(q), np.diag(r))


class InvertedPendulumLQR:
    """LQR on (cart, angle, cart velocity, angular velocity); the observation is the state."""

    env_id = "InvertedPendulum-v5"

    def __init__(self, q: tuple[float, ...] = (1.0, 10.0, 0.1, 0.1), r: tuple[float, ...] = (0.1,)):
        self.K = _lqr_gain(self.env_id, tuple(q), tuple(r))

    def reset(self) -> None:
        pass

    def __call__(self, obs):
        return np.clip(-self.K @ obs, -3.0, 3.0).astype(np.float32)


class InvertedDoublePendulumLQR:
    """LQR on (cart, angle 1, angle 2, velocities); angles recovered from the sin/cos observations."""

    env_id = "InvertedDoublePendulum-v5"

    def __init__(self, q: tuple[float, ...] = (1.0, 10.0, 10.0, 0.1, 0.1, 0.1), r: tuple[float, ...] = (1.0,)):
        self.K = _lqr_gain(self.env_id, tuple(q), tuple(r))

    def reset(self) -> None:
        pass

    def __call__(self, obs):
        state = np.concatenate([obs[:1], np.arctan2(obs[1:3], obs[3:5]), obs[5:8]])
        return np.clip(-self.K @ state, -1.0, 1.0).astype(np.float32)


def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


class ReacherIK:
    """Analytic two-link inverse kinematics to the target, then joint-space PD with saturated torques.

    Link lengths 0.1 and 0.11 are those of `reacher.xml`; of the two elbow solutions the one nearer
    the current joint angles is used. Small saturated torques score best: torque^2 is a cost.
    """

    l1, l2 = 0.1, 0.11

    def __init__(self, kp: float = 0.5, kd: float = 0.08, max_torque: float = 0.3):
        self.kp, self.kd, self.max_torque = kp, kd, max_torque

    def reset(self) -> None:
        pass

    def __call__(self, obs):
        cos_q, sin_q, q_dot = obs[0:2], obs[2:4], obs[6:8]
        q = np.arctan2(sin_q, cos_q)
        l1, l2 = self.l1, self.l2
        tip = np.array([l1 * np.cos(q[0]) + l2 * np.cos(q.sum()), l1 * np.sin(q[0]) + l2 * np.sin(q.sum())])
        target = tip - obs[8:10]  # obs[8:10] is fingertip - target
        r2 = min(float(target @ target), (l1 + l2) ** 2 * 0.9999)
        cos_elbow = np.clip((r2 - l1**2 - l2**2) / (2 * l1 * l2), -1.0, 1.0)
        best = None
        for sign in (1.0, -1.0):
            elbow = sign * np.arccos(cos_elbow)
            shoulder = np.arctan2(target[1], target[0]) - np.arctan2(l2 * np.sin(elbow), l1 + l2 * np.cos(elbow))
            err = _wrap(np.array([shoulder, elbow]) - q)
            if best is None or np.abs(err).sum() < np.abs(best).sum():
                best = err
        torque = self.kp * best - self.kd * q_dot
        return np.clip(torque, -self.max_torque, self.max_torque).astype(np.float32)
