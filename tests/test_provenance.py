"""Provenance: what every artefact records about the code that made it."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from llit_bench import provenance


def test_git_revision_is_the_commit_the_process_started_from(monkeypatch):
    if not (Path(provenance.__file__).resolve().parent.parent / ".git").exists():
        pytest.skip("not a git checkout")
    head = {"sha": "a" * 40}

    def fake_git(args, **kwargs):  # `rev-parse HEAD` answers the current head; `status` says clean
        out = head["sha"] + "\n" if "rev-parse" in args else ""
        return subprocess.CompletedProcess(args, 0, stdout=out, stderr="")

    provenance.git_revision.cache_clear()
    monkeypatch.setattr(provenance.subprocess, "run", fake_git)
    try:
        assert provenance.git_revision() == "a" * 40
        head["sha"] = "b" * 40  # a commit lands in the checkout while a long run goes on
        assert provenance.git_revision() == "a" * 40
    finally:
        provenance.git_revision.cache_clear()
    monkeypatch.undo()
    real = provenance.git_revision()
    assert real is None or len(real.split("-")[0]) == 40
