"""Is a DT forward of N rows the same bits as the forward of the same rows in smaller batches?

    python analysis/batch_split_exactness.py

Why it matters: an evaluation round steps its envs and runs the policy's forward in turn, so on 2
cores one side always waits. Overlapping them (the forward of one half of the round's rows while
the other half's envs step) would change the batch the forward sees. That is allowed only if a
row's output does not depend on which other rows share its batch. This script measures it: an
untrained finetune DT of the cw10 shape (the act() path evaluation uses), 100 rows of random
windows at K = 1, 5 and 20 (5 draws each), the whole batch against the same rows in chunks of 50,
37, 10 and 1, at 1 and 2 torch threads, with and without bf16 autocast. Writes
`analysis/results/batch_split_exactness.json`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from llit_bench.data.windows import SequenceDims, StateNormalizer
from llit_bench.device import cpu_has_bf16
from llit_bench.methods import RunContext, TrainConfig, build_method
from llit_bench.models.dt import DTConfig
from llit_bench.provenance import git_revision, hardware, package_versions
from llit_bench.tasks import get_sequence, get_task

OUT = Path(__file__).parent / "results" / "batch_split_exactness.json"
N, CHUNKS, WINDOWS, DRAWS = 100, (50, 37, 10, 1), (1, 5, 20), 5


def main() -> None:
    cards = [get_task(t) for t in get_sequence("cw10")]
    dims = SequenceDims.of(cards)
    norm = StateNormalizer(np.zeros(dims.obs_dim), np.ones(dims.obs_dim))
    model = DTConfig(state_dim=dims.obs_dim, act_dim=dims.act_dim, max_timestep=dims.max_timestep)
    rows = []
    for threads in (1, 2):
        torch.set_num_threads(threads)
        method = build_method("finetune", {}, RunContext(TrainConfig(), model, dims, norm, seed=0, sequence="cw10", n_tasks=len(cards)))
        for amp in (True, False) if cpu_has_bf16() else (False,):
            method.use_amp = amp
            unequal: dict[str, int] = {}
            for K in WINDOWS:
                for draw in range(DRAWS):
                    g = torch.Generator().manual_seed(draw)
                    s, a = torch.randn(N, K, dims.obs_dim, generator=g), torch.randn(N, K, dims.act_dim, generator=g)
                    r, ts = torch.randn(N, K, 1, generator=g), torch.randint(0, 180, (N, 1), generator=g) + torch.arange(K)
                    mask, disc = torch.ones(N, dims.act_dim), torch.zeros(N, dtype=torch.bool)
                    whole = method.act(s, a, r, ts, K - 1, mask, disc, None)
                    for c in CHUNKS:
                        parts = [
                            method.act(
                                s[i : i + c], a[i : i + c], r[i : i + c], ts[i : i + c], K - 1, mask[i : i + c], disc[i : i + c], None
                            )
                            for i in range(0, N, c)
                        ]
                        key = f"K={K},chunk={c}"
                        unequal[key] = unequal.get(key, 0) + int(not torch.equal(whole, torch.cat(parts)))
            rows.append(
                {
                    "torch_threads": threads,
                    "bf16_autocast": amp,
                    "comparisons": len(WINDOWS) * DRAWS * len(CHUNKS),
                    "unequal": sum(unequal.values()),
                    "unequal_by_case": unequal,
                }
            )
    out = {
        "what": __doc__.split("\n\n")[0].strip('"'),
        "rows": rows,
        "date": time.strftime("%Y-%m-%d"),
        "git_revision": git_revision(),
        "hardware": hardware(),
        "package_versions": package_versions(),
    }
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    for row in rows:
        print(f"threads {row['torch_threads']} bf16 {row['bf16_autocast']}: {row['unequal']} of {row['comparisons']} unequal")


if __name__ == "__main__":
    main()
