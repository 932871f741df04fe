"""Data: Minari datasets loaded once into flat arrays, and vectorised K-step window sampling."""

from .loading import TaskData, load_task_data, locate_dataset
from .windows import Batch, SequenceDims, StateNormalizer, sample_windows

__all__ = ["Batch", "SequenceDims", "StateNormalizer", "TaskData", "load_task_data", "locate_dataset", "sample_windows"]
