"""Fit a domain's state statistics on a pre-training sequence and commit them as a file.

    python -m llit_bench.data.fit_stats --sequence mt40 --name metaworld-mt40

writes `llit_bench/data/state_stats/<name>.json`: per-dim mean and std over every step of every
dataset of the sequence, with the datasets' ids and sha256 as provenance. Protocols name such a
file per domain (`state_statistics`), so that evaluation normalises every task of the domain alike.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

from ..provenance import package_versions
from ..store import locate_dataset
from ..tasks import get_sequence, get_task
from .loading import load_task_data
from .windows import state_moments


def fit(sequence: str, root: str | None = None) -> dict:
    cards = [get_task(t) for t in get_sequence(sequence)]
    domains = {c.domain for c in cards}
    if len(domains) != 1:
        raise SystemExit(f"sequence {sequence} spans domains {sorted(domains)}; state statistics are per domain")
    datas = [load_task_data(c, locate_dataset(c, "expert", root), root) for c in cards]
    dim = len(cards[0].obs_descriptions["space"])
    mean, std = state_moments(np.concatenate([d.observations for d in datas]), dim)
    return {
        "domain": domains.pop(),
        "fitted_on": sequence,
        "steps": int(sum(len(d) for d in datas)),
        "mean": [round(float(x), 6) for x in mean],
        "std": [round(float(x), 6) for x in std],
        "datasets": [{"id": d.dataset_id, "sha256": d.sha256} for d in datas],
        "rule": "per-dim mean and std over all steps; dims with std <= 1e-3 keep mean 0, std 1",
        "package_versions": package_versions(),
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sequence", default="mt40", help="pre-training sequence whose expert datasets are fitted")
    p.add_argument("--name", default="metaworld-mt40", help="file name under llit_bench/data/state_stats/")
    p.add_argument("--root", default=os.environ.get("MINARI_DATASETS_PATH"), help="Minari datasets root")
    a = p.parse_args(argv)
    out = Path(__file__).parent / "state_stats" / f"{a.name}.json"
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(fit(a.sequence, a.root), indent=1) + "\n")
    tmp.replace(out)
    print(out)


if __name__ == "__main__":
    main()
