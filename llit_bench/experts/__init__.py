"""Expert policies: `policy(obs) -> action`, built from a task card's `expert` entry point."""

from __future__ import annotations

import importlib
from typing import Any, Protocol

import numpy as np


class Policy(Protocol):
    def reset(self) -> None: ...

    def __call__(self, obs: np.ndarray) -> Any: ...


def load_policy(entry_point: str, **kwargs: Any) -> Policy:
    """Instantiate `module:Class` with kwargs."""
    module, _, attr = entry_point.partition(":")
    return getattr(importlib.import_module(module), attr)(**kwargs)


def make_expert(card) -> Policy:
    """The expert policy of a task card."""
    return load_policy(card.expert, **card.expert_kwargs)
