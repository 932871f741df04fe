"""How well each language source tells the cw10 tasks apart: pairwise cosine similarity of their content
embeddings (all-MiniLM-L6-v2, unit norm), for the shipped LLM cache and the human-written source.

    python analysis/language_separation.py [--sequence cw10] [--cache FILE] [--label NAME]

Figures per source: the (T, T) similarity matrix, the mean and max over distinct pairs, the most
similar pair, and how many pairs have identical texts; and the groups of tasks whose LLM inputs
(observation and action descriptions) are identical, in the sequence and in all of Meta-World. `--cache` reads another LLM cache (a new
prompt's answers) and stores its row under `--label`. Writes `analysis/results/language_separation.json`
(rows of earlier calls kept, so "before" and "after" sit side by side).
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from llit_bench.language import task_language
from llit_bench.language.grounding import embed
from llit_bench.language.inference import describe, human_language
from llit_bench.provenance import atomic_write_text, git_revision
from llit_bench.tasks import get_sequence, get_task, list_tasks

OUTPUT = Path(__file__).parent / "results" / "language_separation.json"


def separation(texts: list[str], tasks: list[str]) -> dict:
    e = embed(texts)  # (T, 384), unit norm
    sim = e @ e.T
    pairs = list(itertools.combinations(range(len(texts)), 2))
    off = np.array([sim[i, j] for i, j in pairs])
    i, j = pairs[int(off.argmax())]
    return {
        "mean_pair_similarity": round(float(off.mean()), 4),
        "max_pair_similarity": round(float(off.max()), 4),
        "most_similar_pair": [tasks[i].split("/")[-1], tasks[j].split("/")[-1]],
        "identical_text_pairs": sum(texts[a] == texts[b] for a, b in pairs),
        "similarity": sim.round(4).tolist(),
        "texts": dict(zip((t.split("/")[-1] for t in tasks), texts)),
    }


def identical_inputs(tasks: list[str]) -> list[list[str]]:
    """Groups of tasks whose LLM prompts are the same (the same observation and action descriptions):
    no model, however strong, can tell them apart from what it is given."""
    groups: dict[tuple[str, str], list[str]] = {}
    for t in tasks:
        groups.setdefault(describe(get_task(t), "task"), []).append(t.split("/")[-1])
    return [g for g in groups.values() if len(g) > 1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequence", default="cw10")
    ap.add_argument("--cache", help="an LLM cache file to read instead of the shipped one")
    ap.add_argument("--label", help="the row's name (default: llm-shipped, or the cache file's stem)")
    args = ap.parse_args()
    tasks = list(dict.fromkeys(get_sequence(args.sequence)))
    old = json.loads(OUTPUT.read_text()) if OUTPUT.exists() else {}
    rows = old.get("sources", {}) if old.get("sequence") == args.sequence else {}
    cache = Path(args.cache) if args.cache else None
    llm = [task_language(t, "task", "local", cache=cache, generate=False).content for t in tasks]
    rows[args.label or (cache.stem if cache else "llm-shipped")] = separation(llm, tasks)
    rows["human"] = separation([human_language(t, "task").content for t in tasks], tasks)
    metaworld = [t for t in list_tasks() if t.startswith("metaworld/")]
    out = {
        "sequence": args.sequence,
        "tasks": tasks,
        "identical_llm_inputs": identical_inputs(tasks),
        "identical_llm_inputs_metaworld": identical_inputs(metaworld),
        "sources": rows,
        "git_revision": git_revision(),
    }
    atomic_write_text(OUTPUT, json.dumps(out, indent=1) + "\n")
    for name, r in rows.items():
        print(
            f"{name:14s} mean {r['mean_pair_similarity']:.3f}  max {r['max_pair_similarity']:.3f} "
            f"({' / '.join(r['most_similar_pair'])})  identical pairs {r['identical_text_pairs']}"
        )


if __name__ == "__main__":
    main()
