"""Evaluation: fixed episodes of every task, stepped in worker processes, one model call per step."""

from .episodes import EvalEpisode, evaluation_episodes
from .rollout import EnvPool, EvalResult, evaluate

__all__ = ["EnvPool", "EvalEpisode", "EvalResult", "evaluate", "evaluation_episodes"]
