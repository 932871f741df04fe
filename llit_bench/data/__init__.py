"""Data: Minari datasets loaded once into flat arrays, and vectorised K-step window sampling."""

from ..store import locate_dataset
from .loading import DatasetLoader, TaskData, load_task_data
from .windows import Batch, SequenceDims, StateNormalizer, sample_windows

__all__ = ["Batch", "DatasetLoader", "SequenceDims", "StateNormalizer", "TaskData", "load_task_data", "locate_dataset", "sample_windows"]
