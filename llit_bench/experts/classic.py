"""Hand-written controllers for classic control, and gymnasium's LunarLander heuristic.

Gains were chosen by a small grid search on seeds 1000-1009; tests check them on other seeds.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np


class _Stateless:
    def reset(self) -> None:
        pass


class CartPoleExpert(_Stateless):
    """Push toward where the pole falls: sign of a linear feedback on (x, x_dot, theta, theta_dot)."""

    def __call__(self, obs):
        x, x_dot, theta, theta_dot = obs
        return int(theta + 0.5 * theta_dot + 0.05 * x + 0.2 * x_dot > 0)


class AcrobotExpert(_Stateless):
    """Energy pumping: torque with the sign of the second joint's velocity relative to the first's."""

    def __call__(self, obs):
        dtheta1, dtheta2 = obs[4], obs[5]
        return 2 if dtheta2 - dtheta1 > 0 else 0


class MountainCarContinuousExpert(_Stateless):
    """Bang-bang on velocity at half force (force costs 0.1 a^2 per step, so half force scores higher)."""

    def __call__(self, obs):
        return np.array([0.5 if obs[1] > 0 else -0.5], dtype=np.float32)


class PendulumExpert(_Stateless):
    """Energy-based swing-up, PD control once near upright (cos theta > 0.95)."""

    def __call__(self, obs):
        cos_t, sin_t, omega = obs
        theta = np.arctan2(sin_t, cos_t)
        if cos_t > 0.95:
            u = -(10.0 * theta + 2.0 * omega)
        else:
            # theta_ddot = 15 sin(theta) + 3 u, so E = omega^2/2 + 15 (cos theta - 1) is 0 upright at rest
            energy = 0.5 * omega**2 + 15.0 * (cos_t - 1.0)
            u = 2.0 if omega == 0 else (2.0 if energy < 0 else -2.0) * np.sign(omega)
        return np.array([np.clip(u, -2.0, 2.0)], dtype=np.float32)


class LunarLanderExpert(_Stateless):
    """gymnasium's `lunar_lander.heuristic` for the discrete lander."""

    def __init__(self, continuous: bool = False):
        from gymnasium.envs.box2d.lunar_lander import heuristic

        self._heuristic = heuristic
        self._env = SimpleNamespace(unwrapped=SimpleNamespace(continuous=continuous))  # all heuristic() reads

    def __call__(self, obs):
        return self._heuristic(self._env, obs)
