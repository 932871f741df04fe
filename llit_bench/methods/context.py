"""What a run gives a method at construction: one object, so no attribute is set on a method later."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..data.loading import DatasetLoader
from ..data.windows import SequenceDims, StateNormalizer
from ..models.dt import DTConfig
from .train_config import TrainConfig


@dataclass
class RunContext:
    """The run's side of the method interface."""

    train: TrainConfig
    """optimisation settings (the protocol fixes the batch size)"""
    model: DTConfig
    """the Decision Transformer's shape (the sequence's padded dims, the protocol's context)"""
    dims: SequenceDims
    """the sequence's largest observation and action dims (every task is padded to them)"""
    norm: StateNormalizer
    """state statistics, frozen for the whole run"""
    seed: int
    """the run's seed: initialisation, batch order, dropout"""
    sequence: str
    """the sequence's name (l2m resolves backbone=auto from it)"""
    n_tasks: int
    """tasks in the sequence (positions, so cw20 counts 20)"""
    datasets: DatasetLoader = field(default_factory=DatasetLoader)
    """`datasets(card, quality, sequence)`: data outside the sequence (l2m's pre-training set), with the
    run's root and manifest checks; `datasets.by_id(id)` for the datasets the run has loaded"""
    cache_dir: Path | None = None
    """where results that depend only on their inputs' hash are kept (pre-trained backbones); None: no cache"""
    progress: bool = False
    """show progress bars of long set-up work (pre-training)"""
    device: str = "cpu"
    """where the model lives (only "cpu" today)"""
