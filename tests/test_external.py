"""An existing Minari dataset made by someone else is accepted as a task when its env has a card."""

import gymnasium as gym
import minari
import numpy as np
import pytest
from minari.data_collector import EpisodeBuffer

from llit_bench.collect import register_external
from llit_bench.errors import LlitError


def _foreign_dataset(env_id: str, dataset_id: str):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    observations, actions, rewards = [obs], [], []
    for _ in range(10):
        a = env.action_space.sample()
        obs, r, term, trunc, _ = env.step(a)
        observations.append(obs), actions.append(a), rewards.append(r)
        if term or trunc:
            break
    n = len(actions)
    buf = EpisodeBuffer(
        observations=np.array(observations),
        actions=np.array(actions),
        rewards=np.array(rewards),
        terminations=np.zeros(n, bool),
        truncations=np.zeros(n, bool),
    )
    with pytest.warns(UserWarning):
        minari.create_dataset_from_buffers(dataset_id, [buf], env=env_id)


def test_external_dataset_with_a_card_is_accepted(tmp_path):
    _foreign_dataset("CartPole-v1", "someone/cartpole/random-v0")
    entry = register_external("someone/cartpole/random-v0", manifest=str(tmp_path / "external.json"))
    assert entry["task"] == "classic/CartPole-v1" and entry["external"] and len(entry["sha256"]) == 64
    assert (tmp_path / "external.json").exists()


def test_external_dataset_without_a_card_is_refused():
    _foreign_dataset("MountainCar-v0", "someone/mountaincar/random-v0")
    with pytest.raises(LlitError, match="made on 'MountainCar-v0', which has no llit-bench task card"):
        register_external("someone/mountaincar/random-v0")
