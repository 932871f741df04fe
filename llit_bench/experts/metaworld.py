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


class _PatchedPolicy:
    """A scripted policy with one of its steps replaced; `_desired_pos(obs) -> xyz`, `_grab(obs) -> effort`."""

    gain = 10.0

    def __init__(self, task_name: str):  # the task is fixed by the subclass; the card passes its name
        from metaworld.policies.policy import move

        self._move = move

    def reset(self) -> None:
        pass  # stateless, like the policies they patch

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        action = np.zeros(4, dtype=np.float32)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            action[:3] = self._move(obs[:3], to_xyz=self._desired_pos(obs), p=self.gain)
        action[3] = self._grab(obs)
        return np.clip(action, -1.0, 1.0)


class PushBackPolicy(_PatchedPolicy):
    """Meta-World's push-back policy, aligned to 2 cm (not 4 cm) over the puck and lifted 0.1 (not 0.3).

    With 4 cm the open fingers often land on the puck and the hand stalls above it for the rest
    of the episode (55 % success at horizon 200 on goals 0-39 of seed 0; 95 % with this change).
    """

    def _desired_pos(self, obs):
        hand, puck, goal = obs[:3], obs[4:7], obs[36:39]
        if np.linalg.norm(hand[:2] - puck[:2]) > 0.02:
            return puck + np.array([0.0, 0.0, 0.1])
        if abs(hand[2] - puck[2]) > 0.055:
            return puck
        return np.array([goal[0], goal[1], hand[2]])

    def _grab(self, obs):
        hand, puck = obs[:3], obs[4:7]
        return 0.0 if np.linalg.norm(hand[:2] - puck[:2]) > 0.02 or abs(hand[2] - puck[2]) > 0.05 else 0.9


class StickPullPolicy(_PatchedPolicy):
    """Meta-World's stick-pull policy, with the pull aimed at putting the thermos on the goal.

    The original aims the hand 5 cm short of the goal, which leaves the thermos just outside the
    success radius for goals far in x (85 % success at horizon 200 on 80 goals).
    """

    gain = 25.0

    def _desired_pos(self, obs):
        hand = obs[:3]
        stick = obs[4:7] + np.array([-0.015, 0.0, 0.03])
        thermos = obs[11:14] + np.array([-0.015, 0.0, 0.03])
        if abs(stick[0] - thermos[0]) <= 0.04:
            # pull: move the hand by the thermos's remaining offset to the goal, so the thermos
            # (not the hand) ends on the goal; the original aimed the hand 5 cm short of the goal
            # and left the thermos a few cm off in y
            goal, thermos_raw = obs[36:39], obs[11:14]
            return np.array([hand[0] + goal[0] - thermos_raw[0], hand[1] + goal[1] - thermos_raw[1], goal[2]])
        if np.linalg.norm(hand[:2] - stick[:2]) > 0.02:
            return stick + np.array([0.0, 0.0, 0.1])
        if abs(hand[2] - stick[2]) > 0.02:
            return stick
        if abs(stick[1] - thermos[1]) > 0.02:
            return np.array([stick[0], thermos[1], stick[2]])
        if abs(stick[2] - thermos[2]) > 0.02:
            return np.array([stick[0], *thermos[1:]])
        return thermos

    def _grab(self, obs):
        hand, stick = obs[:3], obs[4:7] + np.array([-0.015, 0.0, 0.03])
        return -1.0 if np.linalg.norm(hand[:2] - stick[:2]) > 0.02 or abs(hand[2] - stick[2]) > 0.1 else 0.7
