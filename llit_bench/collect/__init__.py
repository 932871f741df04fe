"""Collection: expert (and noisy, random, mixed) rollouts written as one Minari dataset per task."""

from .external import register_external
from .qualities import MEDIUM_NOISE, MIXED_BLEND, QUALITIES
from .runner import DATASET_VERSION, CollectConfig, collect, dataset_id, tasks_for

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
