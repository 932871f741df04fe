"""Continual-learning methods, registered by name with string entry points (loaded lazily).

Adding a method: one module with a `Method` subclass (its `Config` dataclass of coefficients, each
field with a docstring naming the default's source) and one line in `METHODS`.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

from ..errors import LlitError
from .base import Method
from .config import MethodConfig, field_docs
from .context import RunContext
from .train_config import TrainConfig

METHODS: dict[str, str] = {
    "finetune": "llit_bench.methods.base:Method",
    "l2": "llit_bench.methods.regularizers:L2",
    "ewc": "llit_bench.methods.regularizers:EWC",
    "mas": "llit_bench.methods.regularizers:MAS",
    "agem": "llit_bench.methods.agem:AGEM",
    "er": "llit_bench.methods.er:ER",
    "er-clone": "llit_bench.methods.er:ERClone",
    "vcl": "llit_bench.methods.vcl:VCL",
    "hat": "llit_bench.methods.hat:HAT",
    "packnet": "llit_bench.methods.packnet:PackNet",
    "multitask": "llit_bench.methods.multitask:Multitask",
    "l2m": "llit_bench.methods.l2m:L2M",
    "l2p": "llit_bench.methods.l2p:L2P",
    "cotasp": "llit_bench.methods.cotasp:CoTASP",
    "cotasp-d-frozen": "llit_bench.methods.cotasp:CoTASPDictFrozen",
    "cotasp-alpha-frozen": "llit_bench.methods.cotasp:CoTASPAlphaFrozen",
    "cotasp-both-frozen": "llit_bench.methods.cotasp:CoTASPBothFrozen",
    "cotasp-lazy-d": "llit_bench.methods.cotasp:CoTASPLazyDict",
    "l2m-infer": "llit_bench.methods.llit_agnostic:L2MInfer",
    "llit": "llit_bench.methods.llit_agnostic:LLIT",
    "llit-descriptor": "llit_bench.methods.llit:LLITDescriptor",
    "llit-descriptor-own": "llit_bench.methods.llit:LLITDescriptorOwn",
    "llit-no-arm": "llit_bench.methods.llit:LLITNoARM",
    "llit-no-lang": "llit_bench.methods.llit:LLITNoLang",
    "llit-human": "llit_bench.methods.llit:LLITHuman",
}


def method_class(name: str) -> type[Method]:
    if name not in METHODS:
        raise LlitError(f"unknown method {name!r}; valid: {', '.join(METHODS)}")
    module, _, attr = METHODS[name].partition(":")
    return getattr(importlib.import_module(module), attr)


def method_config(name: str, overrides: dict[str, Any] | None = None) -> MethodConfig:
    """The method's config with `overrides` (from `--set`) applied; a one-line error listing the
    valid keys on an unknown key or a wrong type. Nothing is loaded or trained."""
    return method_class(name).Config.from_overrides(overrides or {}, name)


def build_method(name: str, overrides: dict[str, Any] | None, ctx: RunContext) -> Method:
    return method_class(name)(method_config(name, overrides), ctx)


def check_twins(trainer: str, twins: list[str], overrides: dict[str, Any] | None = None) -> None:
    """Refuse `--twins` that would not train exactly as `trainer` does, by the registry's classes (never
    by the user's word): `trainer` must train as a method T (`Method.trains_as`) and hold T's state (a
    subclass of it), and each twin must be T or a method that trains as T and keeps only T's state;
    every `--set` key must be a setting of every twin, so both runs get it."""
    if not twins:
        return
    cls = method_class(trainer)
    if cls.trains_as is None:
        raise LlitError(
            f"--twins: {trainer} trains only as itself; run --method with a method that trains as {twins[0]} "
            "(l2m-infer trains as l2m, llit and llit-descriptor-own as llit-descriptor)"
        )
    base = method_class(cls.trains_as)
    for i, name in enumerate(twins):
        other = method_class(name)
        if name == trainer or name in twins[:i]:
            raise LlitError(f"--twins {name}: it is the run's own method or listed twice; list each other method once")
        same_training = name == cls.trains_as or other.trains_as == cls.trains_as
        if not (same_training and issubclass(cls, base) and other.extra_state is base.extra_state):
            raise LlitError(f"--twins {name}: it does not train as {trainer} (which trains as {cls.trains_as}); run it on its own")
        missing = sorted(set(overrides or {}) - {f.name for f in dataclasses.fields(other.Config)})
        if missing:
            raise LlitError(f"--twins {name}: it has no setting {missing[0]!r} that --set gives {trainer}; run it on its own")


def from_record(name: str, config: dict[str, Any]) -> MethodConfig:
    """The resolved config a result's method record (`method.name`, `method.config`) was run with;
    the same errors as `--set` when the record names a coefficient this version does not have."""
    try:
        coefficients = config["train"]["extra"]
    except (KeyError, TypeError):
        raise LlitError(f"{name}: the result records no method config (method.config.train.extra)") from None
    return method_config(name, method_class(name).Config.RECORD_DEFAULTS | coefficients)


__all__ = [
    "METHODS",
    "Method",
    "MethodConfig",
    "RunContext",
    "TrainConfig",
    "build_method",
    "check_twins",
    "field_docs",
    "from_record",
    "method_class",
    "method_config",
]
