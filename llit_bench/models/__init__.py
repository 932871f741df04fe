"""Models: the Decision Transformer (with modulation hooks)."""

from .dt import DecisionTransformer, DTConfig, Modulation, configure_optimizer, dt_loss

__all__ = ["DTConfig", "DecisionTransformer", "Modulation", "configure_optimizer", "dt_loss"]
