"""Write one Minari dataset atomically with `minari.create_dataset_from_buffers`.

The dataset is built in a hidden staging folder inside the datasets root (same filesystem) and
moved into place with one `rename`, so a crash or Ctrl-C never leaves a half-written dataset
where `minari.load_dataset` would find it. Minari skips hidden folders when it lists datasets.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import uuid
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym

from ..errors import LlitError
from ..store import STAGING, datasets_root, minari_root
from ..tasks import TaskCard


def env_spec(card: TaskCard, horizon: int) -> gym.envs.registration.EnvSpec:
    """The spec Minari stores: the card's env id and kwargs, with the collection horizon."""
    spec = gym.spec(card.env_id)
    return dataclasses.replace(spec, max_episode_steps=horizon, kwargs={**spec.kwargs, **card.env_kwargs}, disable_env_checker=True)


class _SpecRecord(gym.Env):
    """The spec and spaces of an env, without building it.

    `create_dataset_from_buffers(env=<EnvSpec>)` calls `gym.make` only to read the spaces; for
    Meta-World that costs about a second per dataset (MT1 draws 50 goals), on the writer's core.
    """

    def __init__(self, spec, observation_space, action_space):
        self.spec, self.observation_space, self.action_space = spec, observation_space, action_space


def write_dataset(
    dataset_id: str,
    card: TaskCard,
    horizon: int,
    episodes: list[dict[str, Any]],
    llit_metadata: dict[str, Any],
    description: str,
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
    spaces: tuple[gym.Space, gym.Space] | None = None,
) -> Path:
    """Write `episodes` (dicts of arrays, see `rollout.run_episode`) as Minari dataset `dataset_id`.

    `spaces` (observation, action) avoids building the env just to read them.
    """
    import minari
    from minari.namespace import create_namespace, list_local_namespaces

    root = datasets_root(root)
    final = root / dataset_id
    if final.exists() and not overwrite:
        raise LlitError(f"{final} exists; rerun with --overwrite to replace it")
    stage = root / STAGING / uuid.uuid4().hex
    stage.mkdir(parents=True)
    buffers = [minari.data_collector.EpisodeBuffer(**ep) for ep in episodes]
    try:
        spec = env_spec(card, horizon)
        with minari_root(stage), warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # Minari warns about unset author_email etc.
            ds = minari.create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=buffers,
                env=_SpecRecord(spec, *spaces) if spaces else spec,
                eval_env=spec,
                algorithm_name=card.expert
                if llit_metadata["quality"]["quality"] == "expert"
                else f"{llit_metadata['quality']['quality']}:{card.expert}",
                author="llit-bench",
                author_email="llit-bench",
                code_permalink=None,  # no public repository is known; a made-up link would be worse than none
                description=description,
                data_format="hdf5",
                requirements=list(card.requirements),
            )
            ds.storage.update_metadata({"llit": llit_metadata})
        final.parent.mkdir(parents=True, exist_ok=True)
        trash = None
        if final.exists():  # overwrite: move the old one aside first, delete it only after the swap
            trash = root / STAGING / f"old-{uuid.uuid4().hex}"
            os.rename(final, trash)
        os.rename(stage / dataset_id, final)
        if trash is not None:
            shutil.rmtree(trash, ignore_errors=True)
        namespace = minari.dataset.minari_dataset.parse_dataset_id(dataset_id)[0]
        with minari_root(root):
            if namespace is not None and namespace not in list_local_namespaces():
                create_namespace(namespace)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return final


def clean_staging(root: str | os.PathLike | None = None) -> None:
    """Remove leftovers of killed writes (never a finished dataset: those were renamed away)."""
    stage = datasets_root(root) / STAGING
    if stage.exists():
        for child in stage.iterdir():
            if child.name != "partial":
                shutil.rmtree(child, ignore_errors=True)
