"""The speed suite: every figure is measured side by side with its reference in the same run.

    python -m pytest benchmarks                  # all of it, about 5 minutes on 2 cores
    python -m pytest benchmarks -k train         # one part

pytest-benchmark times llit-bench's side; the reference runs in the (untimed by pytest-benchmark)
setup of every round, timed here, so the two alternate round by round and share the machine's
state. Figures and ratios go to `benchmarks/results/latest.json` (with the hardware and package
versions); BENCHMARKS.md quotes them.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from llit_bench.provenance import git_revision, hardware, package_versions

RESULTS: dict[str, dict] = {}
OUTPUT = Path(__file__).parent / "results" / "latest.json"


@pytest.fixture
def record():
    """record(name, **figures): keep a benchmark's figures for the JSON written at the end."""

    def _record(name: str, **figures) -> None:
        RESULTS[name] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in figures.items()}
        print(f"\n{name}: " + ", ".join(f"{k}={v}" for k, v in RESULTS[name].items()))

    return _record


def pytest_sessionfinish(session, exitstatus):
    if not RESULTS:
        return
    old = json.loads(OUTPUT.read_text()) if OUTPUT.exists() else {}
    figures = {**old.get("figures", {}), **RESULTS}  # a partial run (-k) updates only its own rows
    out = {
        "figures": dict(sorted(figures.items())),
        "hardware": hardware(),
        "package_versions": package_versions(),
        "git_revision": git_revision(),
    }
    OUTPUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUTPUT.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2) + "\n")
    tmp.replace(OUTPUT)
