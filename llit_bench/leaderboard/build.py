"""Leaderboards from `leaderboards/submissions/*.json`: one Markdown table (and PNG, optional HTML)
per sequence and protocol. Deterministic: the same submissions give the same bytes.

Per metric: mean ± sample std over seeds, and a 90 % percentile-bootstrap interval of the mean
(10 000 resamples of the seeds, numpy seed 0), as Continual World reports intervals. Rows are
grouped by setting (what a method receives at evaluation: task-agnostic, task-descriptor,
task-aware, joint; `protocol.result.setting_of`) and ranked by mean P within it; language use is
marked with its description level and source. Joint training has no task windows, so its F, G and
FT are "–". "verified" counts the runs that have a verification record bound to
their content as it is now (`verify.py`), never a field a submission sets about itself. Every text
from a submission is escaped for Markdown and HTML; file names come from the registry's names.
FT (forward transfer, Continual World's) is shown where every task of the sequence has a
single-task reference run under the same protocol (`leaderboards/references/`, see
`protocol/transfer.py`), and "–" otherwise.
"""

from __future__ import annotations

import html
import re
from pathlib import Path

import numpy as np
from scipy import stats

from ..errors import LlitError
from ..protocol.metrics import as_matrix, p_standard_error, p_wilson_interval
from ..protocol.result import Result, setting_of
from ..protocol.spec import load_protocol
from ..protocol.transfer import forward_transfer_of
from ..provenance import atomic_write_text
from .references import load_references
from .validate import MIN_SEEDS, read_json, submission_problems
from .verify import DEFAULT_RECORDS, run_identity, tolerances, verification_of

METRICS = ("P", "F", "G")


def bootstrap_interval(values: np.ndarray, level: float = 0.9, n: int = 10_000) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean (`scipy.stats.bootstrap`, numpy seed 0); a point when
    the values cannot vary (one seed, or all equal)."""
    v = np.asarray(values, dtype=float)
    if len(v) < 2 or np.ptp(v) == 0:
        return float(v.mean()), float(v.mean())
    res = stats.bootstrap((v,), np.mean, n_resamples=n, confidence_level=level, method="percentile", rng=np.random.default_rng(0))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def machine_of(hardware: dict) -> str:
    """The CPU and, where recorded, torch's vector ISA and whether it has bf16 units (where it has, the
    default `amp=auto` trains in bf16, else fp32): two AMD EPYCs with and without AVX-512 run other
    kernels and precisions, so their runs are not bit-comparable."""
    cpu = hardware.get("cpu", "?")
    if hardware.get("numerics") == "portable":  # fp32 and AVX2 kernels by choice: say so, and which kind of machine ran it
        kind = "AVX512" if "avx512f" in (hardware.get("cpu_flags") or []) else "AVX2"
        return f"{cpu} ({kind} machine, portable numerics)"
    cap = hardware.get("torch_cpu_capability")
    bf16 = (hardware.get("device") or {}).get("bf16")
    detail = ", ".join([cap] * bool(cap) + ([("bf16 units" if bf16 else "no bf16 units")] if bf16 is not None else []))
    return f"{cpu} ({detail})" if detail else cpu


def _aggregate(values: list[float]) -> tuple[float, float, float, float]:
    """Mean, sample std (0 for one seed) and the bootstrap interval of the mean."""
    v = np.array(values, dtype=float)
    return (float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0, *bootstrap_interval(v))


def init_of(config: dict) -> str:
    """Where a run's DT started, from its method config: a pool method's frozen backbone, or a whole DT's start."""
    extra = (config.get("train") or {}).get("extra") or {}
    return str(extra.get("init") or extra.get("backbone") or "scratch")


def verified_cell(sub: dict, records: Path | None, allowed_signers: Path | None = None) -> str:
    """How many of the submission's runs a rerun verified, from the records' evidence (`records.py`):
    exact reruns count; reruns that are not exact count only if every one is within its entries'
    bounds and their mean ΔP and ΔF within the pooled bounds of `verify.tolerances` (a bound on P of
    1 or more cannot fail, so then only exact reruns count). Says who signed, or "unsigned"."""
    checks = [c for r in sub["runs"] if (c := verification_of(r, records, allowed_signers)) is not None]
    if not checks:  # nothing rerun yet (and no mean of nothing to take)
        return "no"
    proto = load_protocol(sub["protocol"])
    tol = tolerances(proto.eval_episodes, len(sub["runs"][0]["sequence"]["tasks"]), max(1, len(checks)), proto.end_episodes)
    noisy = [c for c in checks if not c.exact]
    pooled = (
        tol["P"] < 1
        and all(c.within for c in noisy)
        and abs(float(np.mean([c.dP for c in checks]))) <= tol["P"] + 1e-9
        and abs(float(np.mean([c.dF for c in checks]))) <= tol["F"] + 1e-9
    )
    counted = checks if not noisy or pooled else [c for c in checks if c.exact]
    if not counted:
        return "no"
    who = f"signed {', '.join(sorted({c.signer for c in counted}))}" if allowed_signers is not None else "unsigned"
    return f"{len(counted)}/{len(sub['runs'])}" + (" exact" if all(c.exact for c in counted) else "") + f", {who}"


def summarise(sub: dict, references: dict | None = None, records: Path | None = None, allowed_signers: Path | None = None) -> dict:
    runs = sorted((Result.from_dict(r) for r in sub["runs"]), key=lambda r: r.seed)
    row = {"method": sub["method"], "seeds": [r.seed for r in runs], "submitter": sub["submitter"], "code": sub["code"]}
    for m in METRICS:
        row[m] = _aggregate([r.metrics[m] for r in runs])
    fts = [forward_transfer_of(r, references or {}) for r in runs]
    row["FT"] = _aggregate(fts) if all(ft is not None for ft in fts) else None
    first = runs[0].method
    row["setting"] = setting_of(first)
    if row["setting"] == "joint":  # no task of its own to forget, learn or transfer to
        row["F"] = row["G"] = row["FT"] = None
    marks = []
    lang = first.config.get("language")
    sources = sorted({t["provenance"]["content"].get("backend", "?") for t in (lang or {}).get("tasks", {}).values()}) or ["?"]
    if first.uses_language:
        if lang is None:  # cotasp and its ablations: a sentence embedding of each task's written description
            marks.append("language (task descriptions)")
        else:
            marks.append(f"language ({lang.get('level', '?')} level, {'/'.join(sources)})")
    elif lang is not None:  # task-agnostic llit: the language shapes training; evaluation sees observations only
        marks.append(f"language in training only ({lang.get('level', '?')} level, {'/'.join(sources)})")
    row["marks"] = ", ".join(marks)
    row["init"] = init_of(first.config)
    row["P_fresh"] = _fresh_gap(runs)
    row["hardware"] = "; ".join(dict.fromkeys(machine_of(r.hardware) for r in runs))  # each kind the seeds ran on
    row["verified"] = verified_cell(sub, records, allowed_signers)
    se = [p_standard_error(r.success_matrix.success[-1], r.episode_counts()[-1]) for r in runs]
    row["P_se"] = float(np.sqrt(np.sum(np.square(se))) / len(se))  # of the mean over seeds, from episodes alone
    row["P_wilson"] = p_wilson_interval([r.success_matrix.success[-1] for r in runs], [r.episode_counts()[-1] for r in runs])
    # the curve: evaluations of every task (v4's probes evaluate one task)
    mats = [as_matrix(r.success_matrix.success) for r in runs]
    full = ~np.isnan(mats[0]).any(axis=1)
    steps = np.asarray(runs[0].success_matrix.steps)[full]
    row["curve"] = (steps, np.mean([m[full].mean(axis=1) for m in mats], axis=0))
    return row


MD_INERT = str.maketrans({c: "\\" + c for c in "\\`|[]*_~"})
"""Markdown punctuation a free text could format with, backslash-escaped: `[` `]` (links and images),
`|` (a table cell's end), backticks, emphasis, and the backslash itself (so `\\[` stays escaped)."""


def md(text: object) -> str:
    """Free text inert in a Markdown table cell: one line, no HTML, no cell break, no link or image, and
    no bare-URL autolink either (GitHub's Markdown links `https://…` and `www.…` in plain text: a zero-
    width space after the scheme's colon and in `www.` keeps the text as it reads and unlinked)."""
    one_line = html.escape(" ".join(str(text).split()), quote=False).translate(MD_INERT)
    return re.sub(r"(?i)(:)(//)|\b(www)(\.)", lambda m: (m[1] or m[3]) + "&#8203;" + (m[2] or m[4]), one_line)


def safe_name(name: str) -> str:
    """A registry name used in a file name: letters, digits, `.`, `_`, `-`; no separator, no `..`."""
    if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9._-]*", name) or ".." in name:
        raise LlitError(f"{name!r} cannot name a board file; sequence and protocol names come from the registry")
    return name


def _fmt(mean, std, lo, hi) -> str:
    return f"{mean:.3f} ± {std:.3f} [{lo:.3f}, {hi:.3f}]"


def _fmt_ft(ft) -> str:
    return _fmt(*ft) if ft is not None else "–"


def _fresh_gap(runs: list[Result]) -> tuple[float, float, float] | None:
    """(mean P on fresh goals, mean of P − P fresh, the episode SE of that gap) over the seeds, or None
    where a run has no fresh goals. The two P come from disjoint goal sets, so their episode noise
    adds: SE = sqrt(Σ_seeds se_fixed² + se_fresh²) / n."""
    if not runs or not all(r.fresh_goals for r in runs):
        return None
    fresh = [r.fresh_goals["P"] for r in runs]
    gap = [r.metrics["P"] - f for r, f in zip(runs, fresh)]
    var = [
        p_standard_error(r.success_matrix.success[-1], r.episode_counts()[-1]) ** 2
        + p_standard_error(r.fresh_goals["success"], [r.fresh_goals["episodes"]] * len(r.fresh_goals["success"])) ** 2
        for r in runs
    ]
    return float(np.mean(fresh)), float(np.mean(gap)), float(np.sqrt(np.sum(var)) / len(runs))


def _fmt_fresh(p: tuple[float, float, float] | None) -> str:
    """P on fresh goals and the gap to P; "fitted?" where the gap is beyond twice its episode SE."""
    if p is None:
        return "–"
    fresh, gap, se = p
    return f"{fresh:.3f} (P − it {gap:+.3f} ± {se:.3f}{', fitted?' if gap > 2 * se else ''})"


SETTING_ORDER = ("task-agnostic", "task-descriptor", "task-aware", "joint")


def _who(row: dict) -> str:
    return md(row["submitter"]) + (f" ({md(row['code'])})" if row["code"] else "")


def shown_folder(submissions: Path) -> str:
    """The submissions folder as the board names it: from its `leaderboards` component on (the same for
    an absolute and a relative path), else its own name."""
    parts = Path(submissions).resolve().parts
    tail = parts[parts.index("leaderboards") :] if "leaderboards" in parts else parts[-1:]
    return "/".join(tail) + "/"


def render_markdown(
    sequence: str, protocol: str, rows: list[dict], preview: bool = False, source: str = "leaderboards/submissions/"
) -> str:
    lines = [
        f"# {md(sequence)} · {md(protocol)}" + (" (preview)" if preview else ""),
        "",
        *(
            [f"**Preview, not a leaderboard**: submissions with fewer than {MIN_SEEDS} seeds; one seed cannot rank methods.", ""]
            if preview
            else []
        ),
        f"Generated by `llit-bench leaderboard build` from `{source}`; do not edit by hand.",
        "Each metric: mean ± std over seeds [90 % bootstrap interval of the mean]. P: average final success (higher is better);",
        "F: forgetting (lower is better); G: share of each task's budget until two consecutive evaluations reach 0.9 (lower is better).",
        "FT: forward transfer against single-task reference runs in `leaderboards/references/` (higher is better; – where a task has none, or for joint training);",
        "FT is Continual World's (AUC − AUC^b) / (1 − AUC^b): unbounded below when a reference's AUC^b is near 1, so compare it between methods, not to 0.",
        "Rows are ranked by P within a setting, what a method receives at evaluation: task-agnostic (observations only), task-descriptor",
        "(text that names the task or its objects), task-aware (the task index), joint (trained on every task at once; F, G and FT are –).",
        "P episodes: the 95 % Wilson interval of the mean P from the final evaluations' episodes alone (the goals drawn; every seed's pooled), beside the seed spread; unlike a binomial SE it is not zero at 0 or 1.",
        "init: where the DT's weights start (shipped: the pre-trained backbone, frozen for the pool methods, trained in full by the others; scratch: the seed's initialisation; first-task: the pool method's DT trained on the first task, then frozen).",
        "P fresh: the mean P of the final models on fresh goals drawn from each run's seed (recorded, never scored; – where the protocol has none), with P minus it and that gap's episode SE; \"fitted?\" where the gap is above twice its SE: the method may have been fitted to the fixed goals.",
        "verified: runs with a verification record bound to their content (`leaderboards/verifications/`), its outcome recomputed from the rerun's evidence; who signed it, or unsigned.",
        "",
        "| method | setting | init | P | P episodes | P fresh | F | G | FT | seeds | marks | verified | hardware | submitter |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        seeds = ",".join(str(s) for s in r["seeds"])
        lines.append(
            f"| {md(r['method'])} | {r['setting']} | {md(r['init'])} | {_fmt(*r['P'])} | [{r['P_wilson'][0]:.3f}, {r['P_wilson'][1]:.3f}] | {_fmt_fresh(r['P_fresh'])} | {_fmt_ft(r['F'])} | {_fmt_ft(r['G'])} | {_fmt_ft(r['FT'])} | {seeds} | {md(r['marks'])} | {r['verified']} | {md(r['hardware'])} | {_who(r)} |"
        )
    return "\n".join(lines) + "\n"


def render_html(sequence: str, protocol: str, rows: list[dict]) -> str:
    head = "".join(
        f"<th>{h}</th>" for h in ("method", "setting", "P", "P episodes", "F", "G", "FT", "seeds", "marks", "verified", "hardware")
    )
    body = "".join(
        "<tr>"
        + "".join(
            f"<td>{html.escape(str(x))}</td>"
            for x in (
                r["method"],
                r["setting"],
                r["init"],
                _fmt(*r["P"]),
                f"[{r['P_wilson'][0]:.3f}, {r['P_wilson'][1]:.3f}]",
                _fmt_fresh(r["P_fresh"]),
                _fmt_ft(r["F"]),
                _fmt_ft(r["G"]),
                _fmt_ft(r["FT"]),
                ",".join(map(str, r["seeds"])),
                r["marks"],
                r["verified"],
                r["hardware"],
            )
        )
        + "</tr>"
        for r in rows
    )
    title = html.escape(f"{sequence} · {protocol}")
    return f"<!doctype html><meta charset='utf-8'><title>{title}</title><h1>{title}</h1><table border='1'><tr>{head}</tr>{body}</table>\n"


def plot_curves(sequence: str, protocol: str, rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams["svg.hashsalt"] = "llit-bench"  # deterministic ids
    fig, ax = plt.subplots(figsize=(8, 4))
    for r in rows:
        steps, mean = r["curve"]
        ax.plot(steps, mean, marker=".", label=r["method"])
    ax.set(xlabel="gradient step", ylabel="mean success over all tasks", ylim=(-0.02, 1.02), title=f"{sequence} · {protocol}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)


def build(
    submissions: Path,
    out: Path,
    manifest_dir: str | Path = "datasets",
    html_page: bool = False,
    references: Path | None = None,
    records: Path | None = DEFAULT_RECORDS,
    min_seeds: int = MIN_SEEDS,
    allowed_signers: Path | None = None,
) -> list[Path]:
    """Validate every submission, then write one board per (sequence, protocol), and one per protocol
    and draw size over two or more cross-domain draws (`draws.py`); returns the files written.

    `references`: a folder of single-task results for forward transfer (none: no FT column values).
    `records`: the folder of verification records (none: nothing is shown as verified).
    `min_seeds` below the protocol's rule makes a *preview*: the board says so in its first line.
    `allowed_signers`: count only verification records signed by a key listed there (`records.py`).
    """
    if not Path(submissions).is_dir():
        raise LlitError(f"leaderboard build: {submissions} is not a folder of submissions (--submissions DIR)")
    refs = load_references(references, manifest_dir) if references is not None and Path(references).is_dir() else {}
    groups = _summarised_groups(Path(submissions), manifest_dir, min_seeds, refs, records, allowed_signers)
    written = []
    out.mkdir(parents=True, exist_ok=True)
    for (sequence, protocol), rows in sorted(groups.items()):
        rows.sort(key=lambda r: (SETTING_ORDER.index(r["setting"]), -r["P"][0], r["method"]))
        stem = out / f"{sequence}-{protocol}"
        atomic_write_text(
            stem.with_suffix(".md"),
            render_markdown(sequence, protocol, rows, preview=min_seeds < MIN_SEEDS, source=shown_folder(submissions)),
        )
        plot_curves(sequence, protocol, rows, stem.with_suffix(".png"))
        written += [stem.with_suffix(".md"), stem.with_suffix(".png")]
        if html_page:
            atomic_write_text(stem.with_suffix(".html"), render_html(sequence, protocol, rows))
            written.append(stem.with_suffix(".html"))
    from .draws import draw_groups, render_draws  # it renders each draw's section with this module

    for (n, protocol), by_draw in sorted(draw_groups(groups).items()):  # two or more draws of one mixed-<n>
        path = out / f"mixed-{n}-{protocol}.md"
        atomic_write_text(path, render_draws(n, protocol, by_draw, preview=min_seeds < MIN_SEEDS, source=shown_folder(submissions)))
        written.append(path)
    return written


def _summarised_groups(
    submissions: Path, manifest_dir: str | Path, min_seeds: int, refs: dict, records: Path | None, allowed_signers: Path | None
) -> dict[tuple[str, str], list[dict]]:
    """(sequence, protocol) -> the board rows of its submissions, each validated; a run submitted twice is refused."""
    groups: dict[tuple[str, str], list[dict]] = {}
    paths = sorted(Path(submissions).glob("*.json"))
    if not paths:
        raise LlitError(f"leaderboard build: no submissions (*.json) in {submissions}")
    seen: dict[str, str] = {}  # run identity -> where it was first found
    for path in paths:
        sub = read_json(path)
        problems = submission_problems(sub, manifest_dir, min_seeds)
        if problems:
            raise LlitError(
                f"{path}: {problems[0]}"
                + (f" (and {len(problems) - 1} more; run `llit-bench leaderboard validate {path}`)" if len(problems) > 1 else "")
            )
        for i, run in enumerate(sub["runs"]):
            here, first = f"{path.name} runs[{i}]", seen.setdefault(run_identity(run), f"{path.name} runs[{i}]")
            if first != here:
                raise LlitError(
                    f"leaderboard build: {here} is the run of {first} (the same method, config, seed and results); "
                    "a run is submitted once: remove the copy"
                )
        groups.setdefault((safe_name(sub["sequence"]), safe_name(sub["protocol"])), []).append(
            summarise(sub, refs, records, allowed_signers)
        )
    return groups
