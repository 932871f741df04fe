"""Load one task's Minari dataset into flat NumPy arrays, once; check it against the manifest."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from ..collect.runner import dataset_id as make_dataset_id
from ..collect.writer import dataset_path, datasets_root
from ..errors import LlitError
from ..provenance import sha256_file
from ..tasks import TaskCard


@dataclass
class TaskData:
    """One task's transitions as flat arrays (step t: observation before the action, action, reward).

    `rtg[t]` is the undiscounted return-to-go from t divided by the card's reward scale; episode k
    spans `[starts[k], starts[k] + lengths[k])`. Discrete actions are stored one-hot.
    """

    card: TaskCard
    dataset_id: str
    sha256: str
    observations: np.ndarray  # (N, obs_dim) float32
    actions: np.ndarray  # (N, act_dim) float32
    rewards: np.ndarray  # (N,) float32, raw
    rtg: np.ndarray  # (N,) float32, scaled
    timesteps: np.ndarray  # (N,) int64
    episode_of: np.ndarray  # (N,) int64
    starts: np.ndarray  # (E,) int64
    lengths: np.ndarray  # (E,) int64
    episode_success: np.ndarray  # (E,) bool
    discrete: bool

    @property
    def obs_dim(self) -> int:
        return self.observations.shape[1]

    @property
    def act_dim(self) -> int:
        return self.actions.shape[1]

    def __len__(self) -> int:
        return len(self.rewards)


def locate_dataset(card: TaskCard, quality: str, root: str | None = None) -> str:
    """Id of the task's dataset; a clear error with the command to make it if it is missing."""
    did = make_dataset_id(card, quality)
    if not (dataset_path(did, root) / "data" / "main_data.hdf5").exists():
        raise LlitError(
            f"dataset {did} not found under {datasets_root(root)}; make it with `llit-bench collect --task {card.id} --quality {quality}`"
        )
    return did


def load_task_data(card: TaskCard, dataset_id: str, root: str | None = None, expected_sha256: str | None = None) -> TaskData:
    """Read a dataset with h5py once (Minari's on-disk layout) into flat arrays."""
    import h5py

    data_dir = dataset_path(dataset_id, root) / "data"
    hdf5 = data_dir / "main_data.hdf5"
    digest = sha256_file(hdf5)
    if expected_sha256 is not None and digest != expected_sha256:
        raise LlitError(
            f"{hdf5}: sha256 {digest[:12]}… differs from the manifest's {expected_sha256[:12]}…; "
            "re-collect it, or pass --allow-dataset-mismatch to use it anyway (the result records the hash)"
        )
    meta = json.loads((data_dir / "metadata.json").read_text())
    discrete = json.loads(meta["action_space"]).get("type") == "Discrete"
    n_actions = json.loads(meta["action_space"]).get("n") if discrete else None
    obs, act, rew, ts, ep_of, starts, lengths, succ = [], [], [], [], [], [], [], []
    with h5py.File(hdf5, "r") as f:
        keys = sorted(f.keys(), key=lambda k: int(k.split("_")[1]))
        offset = 0
        for e, key in enumerate(keys):
            g = f[key]
            o, a, r = g["observations"][()], g["actions"][()], g["rewards"][()]
            n = len(r)
            obs.append(o[:n].astype(np.float32))
            a = np.eye(n_actions, dtype=np.float32)[a.astype(np.int64)] if discrete else a.astype(np.float32).reshape(n, -1)
            act.append(a)
            rew.append(r.astype(np.float32))
            ts.append(np.arange(n, dtype=np.int64))
            ep_of.append(np.full(n, e, dtype=np.int64))
            starts.append(offset)
            lengths.append(n)
            if card.success.kind == "info" and "infos" in g:
                succ.append(bool(g["infos"][card.success.key][()].any()))
            else:
                succ.append(float(r.sum()) >= (card.success.threshold or 0.0))
            offset += n
    rewards = np.concatenate(rew)
    rtg = np.concatenate([np.cumsum(r[::-1])[::-1] for r in rew]).astype(np.float32) / np.float32(card.reward_scale)
    return TaskData(
        card=card,
        dataset_id=dataset_id,
        sha256=digest,
        observations=np.concatenate(obs),
        actions=np.concatenate(act),
        rewards=rewards,
        rtg=rtg,
        timesteps=np.concatenate(ts),
        episode_of=np.concatenate(ep_of),
        starts=np.asarray(starts, dtype=np.int64),
        lengths=np.asarray(lengths, dtype=np.int64),
        episode_success=np.asarray(succ),
        discrete=discrete,
    )
