"""Accept an existing Minari dataset as a task, when its environment has an llit-bench card."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import LlitError
from ..store import dataset_entry, dataset_exists, dataset_path, datasets_root, minari_root, update_manifest
from ..tasks import card_for_env_id, list_tasks


def register_external(dataset_id: str, root: str | None = None, manifest: str | None = None) -> dict[str, Any]:
    """Check a local Minari dataset against the card of its env and add it to a manifest."""
    import minari

    base = datasets_root(root)
    if (
        Path(dataset_id).is_absolute()
        or ".." in Path(dataset_id).parts
        or not dataset_path(dataset_id, root).resolve().is_relative_to(base)
    ):
        raise LlitError(
            f"--dataset {dataset_id!r} is not a dataset id under the datasets root {base}; give an id such as namespace/name-v0"
        )
    if not dataset_exists(dataset_id, root):
        raise LlitError(
            f"no local Minari dataset {dataset_id!r} under {datasets_root(root)}; download it first (`minari download {dataset_id}`)"
        )
    with minari_root(datasets_root(root)):
        ds = minari.load_dataset(dataset_id)
    spec = ds.spec.env_spec
    if spec is None:
        raise LlitError(f"{dataset_id} stores no environment spec, so no task card can be matched")
    card = card_for_env_id(spec.id)
    if card is None:
        envs = list_tasks()
        raise LlitError(
            f"{dataset_id} was made on {spec.id!r}, which has no llit-bench task card; tasks with cards: {', '.join(envs[:8])}, …"
        )
    obs_dim = ds.observation_space.shape[0] if ds.observation_space.shape else None
    if obs_dim != len(card.obs_descriptions["space"]):
        raise LlitError(
            f"{dataset_id}: observation has {obs_dim} dims but the card of {card.id} describes {len(card.obs_descriptions['space'])}"
        )
    entry = dataset_entry(dataset_id, root)
    entry["task"] = card.id
    entry["external"] = True
    if manifest:
        update_manifest(manifest, "external", [entry])
    return entry
