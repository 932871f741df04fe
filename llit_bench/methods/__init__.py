"""Continual-learning methods, registered by name with string entry points (loaded lazily)."""

from __future__ import annotations

import importlib

from ..errors import LlitError
from .base import Method, TrainConfig

METHODS: dict[str, str] = {
    "finetune": "llit_bench.methods.base:Method",
    "l2": "llit_bench.methods.regularizers:L2",
    "ewc": "llit_bench.methods.regularizers:EWC",
    "mas": "llit_bench.methods.regularizers:MAS",
    "agem": "llit_bench.methods.agem:AGEM",
    "packnet": "llit_bench.methods.packnet:PackNet",
    "multitask": "llit_bench.methods.multitask:Multitask",
    "l2m": "llit_bench.methods.l2m:L2M",
    "llit": "llit_bench.methods.llit:LLIT",
    "llit-no-arm": "llit_bench.methods.llit:LLITNoARM",
    "llit-no-lang": "llit_bench.methods.llit:LLITNoLang",
    "llit-human": "llit_bench.methods.llit:LLITHuman",
}


def method_class(name: str) -> type[Method]:
    if name not in METHODS:
        raise LlitError(f"unknown method {name!r}; valid: {', '.join(METHODS)}")
    module, _, attr = METHODS[name].partition(":")
    return getattr(importlib.import_module(module), attr)


__all__ = ["METHODS", "Method", "TrainConfig", "method_class"]
