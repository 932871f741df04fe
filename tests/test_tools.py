"""The repository's own scripts (tools/): what they refuse before they run anything."""

from __future__ import annotations

import subprocess

from .conftest import REPO


def test_a_reference_lane_refuses_a_set_without_a_tag(tmp_path):
    """A `--set` row (init=scratch) written under the shipped row's file name would overwrite it."""
    lane = subprocess.run(
        ["bash", str(REPO / "tools" / "reference_lane.sh"), str(REPO), str(tmp_path / "out"), "finetune@0"],
        env={"PATH": "/usr/bin:/bin", "SET": "init=scratch", "HOME": str(tmp_path)},
        capture_output=True,
        text=True,
    )
    assert lane.returncode == 2 and lane.stdout.strip() == "lane: SET needs a TAG for its files (e.g. TAG=-scratch)"
    assert not (tmp_path / "out").exists()  # nothing ran


def test_the_results_table_groups_a_methods_seeds_by_its_record(tmp_path):
    """Rows by the result's own method name and seed, whatever the files are called."""
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location("results_table", REPO / "tools" / "results_table.py")
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    sub = json.loads((REPO / "leaderboards" / "submissions" / "finetune-smoke-smoke.json").read_text())
    for i, run in enumerate(reversed(sub["runs"])):
        (tmp_path / f"x{i}.json").write_text(json.dumps(run))
    (tmp_path / "notes.json").write_text("{}")  # not a result: left out
    rows = table.rows(tmp_path)
    assert [r["method"] for r in rows] == ["finetune"] and [x["seed"] for x in rows[0]["runs"]] == [0, 1, 2]
    P = ", ".join(f"{r['metrics']['P']:.3f}" for r in sub["runs"])
    assert (
        table.markdown(rows).splitlines()[2].startswith(f"| finetune | {sub['runs'][0]['method']['setting']} | scratch | 0, 1, 2 | {P} |")
    )
