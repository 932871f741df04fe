"""Paired comparison of two methods on the seeds they share: per-seed differences A − B.

A seed fixes the model's initialisation, the batch order and the evaluation episodes, and the
pool methods (l2m, llit and its ablations) of one seed start from one pre-trained backbone (the
same cache key). Differences taken seed by seed therefore vary less than a difference of two
means, and they are what an ablation asks about ("does the language help llit on these seeds?").

Per metric: the mean and sample std of the differences (the seed noise), the binomial standard
error of the mean difference from the episodes alone (P and F: the episode noise, which the seed
spread contains but which a seed-by-seed pairing cannot remove), their 90 % percentile-bootstrap interval
(as the boards), how many seeds A is better on, and the exact two-sided sign-flip test (under "no
difference" each difference is as likely positive as negative, so all 2^n sign patterns are
equally likely). Its smallest possible p is 2 / 2^n: 0.25 for 3 seeds, so three seeds can never
separate two methods at 0.05, whatever the effect; and a percentile bootstrap of so few values
covers too little. The report says both rather than let a table of means suggest more. It also says
which pairs ran on two machine kinds (`build.machine_of`), whose differences hold the machine's noise.
"""

from __future__ import annotations

import glob
from pathlib import Path

import numpy as np
from scipy import stats

from ..errors import LlitError
from ..protocol.metrics import f_standard_error, p_standard_error
from ..protocol.result import Result
from ..protocol.transfer import forward_transfer_of
from .build import bootstrap_interval, machine_of
from .validate import read_json, result_problems

LOWER_IS_BETTER = {"P": False, "F": True, "G": True, "FT": False}
MAX_EXACT_SEEDS = 16  # 2^16 sign patterns; beyond that the test would need sampling
# Metrics are means of episode successes, stored as floats: 0.56 against 0.5599999999999999 is a tie,
# not a win. Differences smaller than this are set to 0 before anything is counted.
TIE = 1e-9


def runs_of(spec: str, manifest_dir: str | Path = "datasets") -> list[Result]:
    """The validated runs named by `spec`: a submission file, one result file, or a glob of result files."""
    paths = [Path(spec)] if Path(spec).is_file() else [Path(p) for p in sorted(glob.glob(spec))]
    if not paths:
        raise LlitError(f"compare: {spec!r} names no file; give a submission, a result file or a quoted glob of result files")
    runs = []
    for path in paths:
        doc = read_json(path)
        for run in doc["runs"] if "runs" in doc else [doc]:
            problems = result_problems(run, manifest_dir)
            if problems:
                raise LlitError(f"{path}: {problems[0]} (llit-bench leaderboard validate {path})")
            runs.append(Result.from_dict(run))
    return runs


def sign_flip_p(diffs: np.ndarray) -> float:
    """Exact two-sided p of the mean difference under random signs (1.0 when every difference is 0)."""
    d = np.asarray(diffs, dtype=float)
    if len(d) > MAX_EXACT_SEEDS:
        raise LlitError(f"compare: the exact sign-flip test enumerates 2^n patterns; {len(d)} seeds is more than {MAX_EXACT_SEEDS}")
    if not np.any(d) or len(d) < 2:
        return 1.0  # one seed: both sign patterns give the same |mean|, so p = 1 exactly (scipy needs two)
    # one sample, permutation_type="samples": the null flips each difference's sign; every one of the
    # 2^n patterns is enumerated (n_resamples=inf). The null is symmetric, so scipy's two-sided p
    # (twice the smaller one-sided p) is P(|mean| ≥ |observed|).
    res = stats.permutation_test((d,), np.mean, permutation_type="samples", n_resamples=np.inf, alternative="two-sided")
    return float(min(1.0, res.pvalue))


def _backbone(run: Result) -> str | None:
    return (run.method.config.get("pretrained_on") or {}).get("key")


def _data(run: Result) -> tuple[str, ...]:
    return tuple(d["sha256"] for d in run.datasets)


def compare(runs_a: list[Result], runs_b: list[Result], references: dict | None = None) -> dict:
    """Per-seed differences A − B of P, F, G (and FT where both have it) over the seeds both have."""
    ids = {r.identity for r in runs_a + runs_b}
    if len(ids) != 1:
        found = ", ".join(f"{s} · {p} v{v}" for s, p, v in sorted(ids))
        raise LlitError(f"compare: the runs are on different sequences or protocol versions ({found}); compare like with like")
    by_a, by_b = ({r.seed: r for r in runs} for runs in (runs_a, runs_b))
    for name, runs, by in (("A", runs_a, by_a), ("B", runs_b, by_b)):
        if len(by) != len(runs):
            raise LlitError(f"compare: side {name} has two runs of one seed; give each seed once")
    seeds = sorted(set(by_a) & set(by_b))
    if not seeds:
        raise LlitError(f"compare: no seed in common (A has {sorted(by_a)}, B has {sorted(by_b)})")
    sequence, protocol, version = ids.pop()
    out = {
        "A": runs_a[0].method.name,
        "B": runs_b[0].method.name,
        "sequence": sequence,
        "protocol": f"{protocol} v{version}",
        "seeds": seeds,
        "same_backbone": [_backbone(by_a[s]) is not None and _backbone(by_a[s]) == _backbone(by_b[s]) for s in seeds],
        # a manifest accepts other OpenBLAS kernels' bytes of a dataset (store.accepted_sha256): a pair
        # collected on two kernels is still one seed, but not the very same data
        "same_data": [_data(by_a[s]) == _data(by_b[s]) for s in seeds],
        # two CPU kinds run other kernels (and, with bf16 units, another precision): measured on cw10
        # lite, one llit config and seed moved P by ~0.06 between Zen 1 fp32 and Zen 5 bf16, as much as
        # a seed, so a pair from two machine kinds carries that noise besides the method's difference
        "machines": [[machine_of(by_a[s].hardware), machine_of(by_b[s].hardware)] for s in seeds],
        "metrics": {},
    }
    values = {m: ([by_a[s].metrics[m] for s in seeds], [by_b[s].metrics[m] for s in seeds]) for m in ("P", "F", "G")}
    if references:
        fa, fb = ([forward_transfer_of(by[s], references) for s in seeds] for by in (by_a, by_b))
        if all(x is not None for x in fa + fb):
            values["FT"] = (fa, fb)
    noise = {m: _episode_noise([by_a[s] for s in seeds], [by_b[s] for s in seeds], m) for m in ("P", "F")}
    for m, (va, vb) in values.items():
        d = np.array(va, dtype=float) - np.array(vb, dtype=float)
        d[np.abs(d) < TIE] = 0.0
        better = d < 0 if LOWER_IS_BETTER[m] else d > 0
        out["metrics"][m] = {
            "A": float(np.mean(va)),
            "B": float(np.mean(vb)),
            "diff": d.tolist(),
            "mean": float(d.mean()),
            "std": float(d.std(ddof=1)) if len(d) > 1 else 0.0,
            "interval": bootstrap_interval(d),
            "A_better": int(better.sum()),
            "tied": int((d == 0).sum()),
            "p": sign_flip_p(d),
            "episode_se": noise.get(m),
        }
    return out


def _episode_noise(runs_a: list[Result], runs_b: list[Result], metric: str) -> float:
    """Binomial standard error of the mean difference A − B over the seeds from the episodes alone:
    what the difference would scatter by if every seed were rerun on fresh goals."""
    var = 0.0
    for r in runs_a + runs_b:
        sm, delta = r.success_matrix, r.protocol.spec["steps_per_task"]
        counts = r.episode_counts()
        se = p_standard_error(sm.success[-1], counts[-1]) if metric == "P" else f_standard_error(sm.success, sm.steps, delta, counts)
        var += se**2
    return float(np.sqrt(var) / len(runs_a))


def _se(x: float | None) -> str:
    return "–" if x is None else f"±{x:.3f}"


def format_comparison(c: dict) -> str:
    n = len(c["seeds"])
    shared = sum(c["same_backbone"])
    backbone = f"; the same pre-trained backbone on {shared} of {n}" if shared else ""
    same_data = c.get("same_data", [True] * n)
    data = "" if all(same_data) else f"; the same dataset bytes on {sum(same_data)} of {n} (the others: two OpenBLAS kernels' collections)"
    machines = c.get("machines", [])
    crossed = [(s, a, b) for s, (a, b) in zip(c["seeds"], machines) if a != b]
    lines = [
        f"{c['A']} − {c['B']} on {c['sequence']} · {c['protocol']}, seeds {', '.join(map(str, c['seeds']))}{backbone}{data}",
        f"{'metric':6s} {'A':>7s} {'B':>7s} {'A − B, mean ± std':>19s} {'episode SE':>10s} {'90 % interval':>17s} {'A better':>9s} {'sign-flip p':>11s}",
    ]
    for m, r in c["metrics"].items():
        lo, hi = r["interval"]
        notes = ["lower is better"] * LOWER_IS_BETTER[m] + [f"{r['tied']} tied"] * bool(r["tied"])
        lines.append(
            f"{m:6s} {r['A']:7.3f} {r['B']:7.3f} {r['mean']:+9.3f} ± {r['std']:.3f}   {_se(r['episode_se']):>10s} [{lo:+.3f}, {hi:+.3f}] {r['A_better']:4d} of {n} {r['p']:11.3f}"
            + (f" ({'; '.join(notes)})" if notes else "")
        )
    noisy = [m for m, r in c["metrics"].items() if r["episode_se"] is not None and abs(r["mean"]) < 2 * r["episode_se"]]
    if noisy:
        lines.append(
            f"{', '.join(noisy)}: the mean difference is within 2 episode SE (the noise of the goals drawn, without any seed noise); "
            "it says nothing about which method is better."
        )
    if crossed:
        pairs = "; ".join(f"seed {s}: A on {a}, B on {b}" for s, a, b in crossed)
        lines.append(
            f"{len(crossed)} of {n} pairs ran on two machine kinds ({pairs}): other kernels and precision move a run "
            "by as much as a seed, so those differences hold machine noise besides the methods'; pair runs of one kind."
        )
    floor = 2 / 2**n
    if floor > 0.05:
        lines.append(f"With {n} seeds the smallest possible p is {floor:.3g}: no difference can reach p < 0.05; run more seeds.")
    if n < 5:  # a percentile bootstrap of n values has few distinct means and covers too little
        lines.append(
            f"A bootstrap interval of {n} seeds is too narrow to trust; read it as a range of the seeds, not a confidence interval."
        )
    return "\n".join(lines)
