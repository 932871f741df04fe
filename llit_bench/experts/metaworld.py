"""Meta-World's own scripted policies, with actions clipped to the action space."""

from __future__ import annotations

import warnings

import numpy as np


class ScriptedPolicy:
    """`metaworld.policies.ENV_POLICY_MAP[task_name]`; its proportional gains give unclipped actions, so clip."""

    def __init__(self, task_name: str):
        from metaworld.policies import ENV_POLICY_MAP

        self._policy = ENV_POLICY_MAP[task_name]()

    def reset(self) -> None:
        pass  # the scripted policies are stateless

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        with warnings.catch_warnings():  # "Constant(s) may be too high": expected, we clip
            warnings.simplefilter("ignore", UserWarning)
            action = self._policy.get_action(obs)
        return np.clip(action, -1.0, 1.0).astype(np.float32)
