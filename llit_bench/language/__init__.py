"""Language for LLIT: task content and tips from an LLM (inference), tips bound to observation dims (grounding)."""

from .inference import LEVELS, TaskLanguage, describe, prompt, task_language

__all__ = ["LEVELS", "TaskLanguage", "describe", "prompt", "task_language"]
