"""A method added the way a contributor adds one: this file plus one line in `methods.METHODS`
(the test registers it with monkeypatch). Fine-tuning whose learning rate is scaled by a coefficient."""

from __future__ import annotations

from dataclasses import dataclass

from llit_bench.methods import Method, MethodConfig


@dataclass(frozen=True)
class ScaledLRConfig(MethodConfig):
    lr_scale: float = 1.0
    """factor on every parameter group's learning rate (a test method: no source)"""


class ScaledLR(Method):
    """Fine-tuning at `lr_scale` × the learning rate."""

    name = "scaled-lr"
    Config = ScaledLRConfig

    def make_optimizer(self):
        opt = super().make_optimizer()
        for g in opt.param_groups:
            g["lr_scale"] = g.get("lr_scale", 1.0) * self.cfg.lr_scale  # Method.train_step honours it under warm-up
        return opt
