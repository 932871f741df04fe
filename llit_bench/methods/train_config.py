"""Optimisation settings shared by every method."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings shared by every method (DT literature defaults, see the README)."""

    lr: float = 5e-4
    """peak AdamW learning rate"""
    weight_decay: float = 1e-4
    """AdamW weight decay on matrices"""
    warmup_steps: int = 200
    """linear warm-up at the start of every task (the optimiser is reset per task, as in Continual World)"""
    grad_clip: float = 0.25
    """global gradient-norm clip"""
    batch_size: int = 64
    """windows per gradient step"""
    amp: str = "auto"
    """bf16 autocast: auto (if the CPU has bf16 units), on, off"""
