"""llit-bench: offline datasets and a continual-RL benchmark for LLIT (Learning with Language Inference and Tips)."""

__version__ = "0.1.0"
