"""Leaderboards: validate results and submissions, build the boards, pack and verify submissions."""

from .build import build
from .validate import result_problems, submission_problems, validate_file
from .verify import pack, verify

__all__ = ["build", "pack", "result_problems", "submission_problems", "validate_file", "verify"]
