"""Data qualities: which policy acts in an episode, and how.

- `expert`: the task card's expert.
- `medium`: the expert with action noise: Gaussian noise of std `MEDIUM_NOISE` x half the action
  range (then clipped) for continuous actions; a uniformly random action with probability
  `MEDIUM_NOISE` for discrete ones.
- `random`: uniformly random actions.
- `mixed`: each episode is expert, medium or random with the probabilities of `MIXED_BLEND`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

QUALITIES = ("expert", "medium", "random", "mixed")
MEDIUM_NOISE = 0.3
MIXED_BLEND = {"expert": 0.5, "medium": 0.3, "random": 0.2}


def episode_quality(quality: str, rng: np.random.Generator) -> str:
    """The policy of one episode: `quality` itself, or a draw from `MIXED_BLEND` for `mixed`."""
    if quality != "mixed":
        return quality
    names = list(MIXED_BLEND)
    return str(names[rng.choice(len(names), p=list(MIXED_BLEND.values()))])


def choose_action(quality: str, expert_action, space: gym.Space, rng: np.random.Generator):
    """The action actually taken, given the expert's and an episode quality (not `mixed`)."""
    if isinstance(space, gym.spaces.Discrete):
        if quality == "random" or (quality == "medium" and rng.random() < MEDIUM_NOISE):
            return int(space.start + rng.integers(space.n))
        return int(expert_action)
    low, high = space.low, space.high
    if quality == "random":
        return rng.uniform(low, high).astype(space.dtype)
    action = np.asarray(expert_action, dtype=space.dtype)
    if quality == "medium":
        action = action + rng.normal(0.0, MEDIUM_NOISE, size=action.shape) * (high - low) / 2
    return np.clip(action, low, high).astype(space.dtype)


def quality_record(quality: str) -> dict:
    """What a dataset's metadata says about its quality."""
    return {"quality": quality, "medium_noise": MEDIUM_NOISE, "mixed_blend": MIXED_BLEND if quality == "mixed" else None}
