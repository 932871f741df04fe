"""Single-task reference runs for forward transfer, read from a folder of result files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import LlitError
from ..protocol.transfer import ReferenceKey, reference_auc
from .validate import load_result


def load_references(directory: str | Path, manifest_dir: str | Path = "datasets") -> dict[ReferenceKey, float]:
    """AUC per (protocol, version, task) from every valid `*.json` result under `directory` (mean over seeds)."""
    aucs: dict[ReferenceKey, list[float]] = {}
    for path in sorted(Path(directory).glob("**/*.json")):
        try:
            result = load_result(path, manifest_dir)
        except LlitError as e:
            raise LlitError(f"{e} (a forward-transfer reference must validate)") from None
        try:
            key, auc = reference_auc(result)
        except LlitError as e:
            raise LlitError(f"{path}: {e}") from None
        aucs.setdefault(key, []).append(auc)
    return {k: float(np.mean(v)) for k, v in aucs.items()}
