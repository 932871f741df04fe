"""The reference runs committed so far, one markdown row per method: which seeds are done and each
seed's P, fresh-goal P and F, at which revision. For leaderboards/README while a board's runs are
under way (a board itself needs 3 seeds per method: `llit-bench leaderboard pack`).

    python tools/results_table.py [FOLDER]   # default leaderboards/results (cw10 lite)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from llit_bench.leaderboard.build import SETTING_ORDER, init_of  # noqa: E402  (the boards' order and init)


def rows(folder: Path) -> list[dict]:
    """Every result file directly in `folder`, grouped by method (its own record, not its file name)."""
    by_method: dict[str, dict] = {}
    for path in sorted(folder.glob("*.json")):
        doc = json.loads(path.read_text())
        if "success_matrix" not in doc:
            continue
        m = doc["method"]
        row = by_method.setdefault(
            m["name"], {"method": m["name"], "setting": m.get("setting", "?"), "init": init_of(m["config"]), "runs": []}
        )
        fresh = (doc.get("fresh_goals") or {}).get("P")
        row["runs"].append(
            {
                "seed": doc["seed"],
                "P": doc["metrics"]["P"],
                "fresh": fresh,
                "F": doc["metrics"]["F"],
                "rev": doc["git_revision"][:7],
                "file": path.name,
            }
        )
    for row in by_method.values():
        row["runs"].sort(key=lambda r: r["seed"])
    return sorted(by_method.values(), key=lambda r: (SETTING_ORDER.index(r["setting"]), -max(x["P"] for x in r["runs"]), r["method"]))


def markdown(table: list[dict]) -> str:
    def each(row: dict, key: str) -> str:
        return ", ".join("–" if r[key] is None else f"{r[key]:.3f}" for r in row["runs"])

    lines = ["| method | setting | init | seeds | P | P fresh | F | revision |", "|---|---|---|---|---|---|---|---|"]
    for r in table:
        seeds = ", ".join(str(x["seed"]) for x in r["runs"])
        revs = ", ".join(dict.fromkeys(x["rev"] for x in r["runs"]))
        lines.append(
            f"| {r['method']} | {r['setting']} | {r['init']} | {seeds} | {each(r, 'P')} | {each(r, 'fresh')} | {each(r, 'F')} | {revs} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(markdown(rows(Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "leaderboards" / "results")))
