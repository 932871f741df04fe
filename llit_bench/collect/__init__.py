"""Collection: expert (and noisy, random, mixed) rollouts written as one Minari dataset per task."""

from ..store import DATASET_VERSION, dataset_id
from .external import register_external
from .qualities import MEDIUM_NOISE, MIXED_BLEND, QUALITIES
from .runner import CollectConfig, collect, tasks_for

__all__ = [
    "DATASET_VERSION",
    "MEDIUM_NOISE",
    "MIXED_BLEND",
    "QUALITIES",
    "CollectConfig",
    "collect",
    "dataset_id",
    "register_external",
    "tasks_for",
]
