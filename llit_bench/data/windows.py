"""K-step windows for the Decision Transformer, padded to the sequence's largest dims.

Windows are right-padded: a window starting at step s holds steps s..s+K-1 of its episode, and
positions past the episode's end are padding with `mask = 0`. Under causal attention real tokens
never attend to later (padding) positions, so no attention mask is needed, and at evaluation a
context shorter than K is simply the first positions of the window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .loading import TaskData


@dataclass(frozen=True)
class SequenceDims:
    """The padded dims one model serves for a whole sequence."""

    obs_dim: int
    act_dim: int
    max_timestep: int

    @classmethod
    def of(cls, cards) -> SequenceDims:
        return cls(
            obs_dim=max(len(c.obs_descriptions["space"]) for c in cards),
            act_dim=max(len(c.action_descriptions["space"]) for c in cards),
            max_timestep=max(c.horizon for c in cards),
        )


class StateNormalizer:
    """One set of statistics for every task (never a lookup by task): fitted once, then frozen.

    Dims with (almost) no spread keep scale 1, so padding and unused object slots stay at 0.
    """

    def __init__(self, mean: np.ndarray, std: np.ndarray):
        self.mean, self.std = mean.astype(np.float32), std.astype(np.float32)

    @classmethod
    def fit(cls, observations: np.ndarray, dim: int) -> StateNormalizer:
        mean = np.zeros(dim, dtype=np.float32)
        std = np.ones(dim, dtype=np.float32)
        d = observations.shape[1]
        mean[:d] = observations.mean(0)
        s = observations.std(0)
        std[:d] = np.where(s > 1e-3, s, 1.0)
        mean[:d] = np.where(s > 1e-3, mean[:d], 0.0)
        return cls(mean, std)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Normalise the first obs.shape[-1] dims (a task's own dims; padding is added after)."""
        d = obs.shape[-1]
        return (obs - self.mean[:d]) / self.std[:d]

    def state_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_state_dict(cls, d: dict) -> StateNormalizer:
        return cls(np.asarray(d["mean"]), np.asarray(d["std"]))


@dataclass
class Batch:
    """Model inputs for B windows of K steps (torch tensors)."""

    states: torch.Tensor  # (B, K, S) normalised, zero-padded
    actions: torch.Tensor  # (B, K, A) zero-padded; one-hot for discrete tasks
    rtg: torch.Tensor  # (B, K, 1)
    timesteps: torch.Tensor  # (B, K) int64
    mask: torch.Tensor  # (B, K) 1 for real steps
    act_mask: torch.Tensor  # (B, A) 1 for the task's action dims
    discrete: torch.Tensor  # (B,) bool


def sample_windows(data: TaskData, batch_size: int, K: int, dims: SequenceDims, norm: StateNormalizer, rng: np.random.Generator) -> Batch:
    """B windows with starts uniform over the task's steps (longer episodes give more windows)."""
    return windows_at(data, rng.integers(0, len(data), size=batch_size), K, dims, norm)


def windows_at(data: TaskData, start: np.ndarray, K: int, dims: SequenceDims, norm: StateNormalizer) -> Batch:
    """The K-step windows that begin at the given steps (B,), cut at each one's episode end."""
    end = data.starts[data.episode_of[start]] + data.lengths[data.episode_of[start]]  # (B,) episode ends
    idx = start[:, None] + np.arange(K)[None, :]  # (B, K)
    mask = idx < end[:, None]
    idx = np.where(mask, idx, start[:, None])  # gather something valid, zeroed below
    return make_batch(data, idx, mask, dims, norm)


def make_batch(data: TaskData, idx: np.ndarray, mask: np.ndarray, dims: SequenceDims, norm: StateNormalizer) -> Batch:
    B, K = idx.shape
    states = np.zeros((B, K, dims.obs_dim), dtype=np.float32)
    states[:, :, : data.obs_dim] = norm(data.observations[idx]) * mask[..., None]
    actions = np.zeros((B, K, dims.act_dim), dtype=np.float32)
    actions[:, :, : data.act_dim] = data.actions[idx] * mask[..., None]
    act_mask = np.zeros((B, dims.act_dim), dtype=np.float32)
    act_mask[:, : data.act_dim] = 1.0
    return Batch(
        states=torch.from_numpy(states),
        actions=torch.from_numpy(actions),
        rtg=torch.from_numpy((data.rtg[idx] * mask)[..., None].astype(np.float32)),
        timesteps=torch.from_numpy(np.minimum(data.timesteps[idx] * mask, dims.max_timestep - 1)),
        mask=torch.from_numpy(mask.astype(np.float32)),
        act_mask=torch.from_numpy(act_mask),
        discrete=torch.full((B,), data.discrete, dtype=torch.bool),
    )


def concat_batches(batches: list[Batch]) -> Batch:
    """One batch from several (multitask and replay mix tasks in a batch)."""
    return Batch(**{f: torch.cat([getattr(b, f) for b in batches]) for f in Batch.__dataclass_fields__})
