"""Gymnasium environments that llit-bench registers with string entry points."""

from .metaworld_env import MetaWorldTaskEnv, goal_tasks

__all__ = ["MetaWorldTaskEnv", "goal_tasks"]
