"""Shared fixtures: every test writes datasets into its own temporary Minari root."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    root.mkdir()
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


@pytest.fixture(scope="session")
def smoke_datasets(tmp_path_factory):
    """The smoke sequence, 3 expert episodes per task, collected once per test session through the CLI."""
    root = tmp_path_factory.mktemp("smoke-minari")
    manifests = tmp_path_factory.mktemp("smoke-manifests")
    res = run_cli(["collect", "--sequence", "smoke", "--episodes", "3", "--no-progress", "--manifest-dir", str(manifests)], root)
    assert res.returncode == 0, res.stderr
    return root, manifests / "smoke.json"


def run_cli(args: list[str], root: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run the real `llit-bench` entry point in a subprocess with its own Minari root."""
    env = {**os.environ, "MINARI_DATASETS_PATH": str(root)}
    return subprocess.run(
        [sys.executable, "-m", "llit_bench.cli", *args], capture_output=True, text=True, env=env, timeout=timeout, cwd=REPO
    )
