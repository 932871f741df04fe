"""Does a prompt with more worked examples make SmolLM2's task contents distinct? An experiment beside
the shipped prompt (which it does not change): the content prompt with four worked examples of
Meta-World tasks outside cw10 (drawer-open, button-press-topdown, door-close, pick-place; the
three new sentences written by hand from their task-level descriptions) instead of one.

    python analysis/language_prompt_experiment.py

Answers go to `analysis/results/language_prompt_experiment.json`; their separation (as
`language_separation.py` measures it) is added to `analysis/results/language_separation.json`
under `llm-4-examples`. Greedy decoding, the shipped model, cw10 at the task level.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from language_separation import OUTPUT as SEPARATION
from language_separation import separation

from llit_bench.language.backends import LocalBackend
from llit_bench.language.inference import _example, _template, describe, parse_content
from llit_bench.provenance import atomic_write_text, git_revision
from llit_bench.tasks import get_sequence, get_task

OUT = Path(__file__).parent / "results" / "language_prompt_experiment.json"
EXAMPLES = [
    ("metaworld/drawer-open-v3", _example()["content"]["task"]),
    (
        "metaworld/button-press-topdown-v3",
        "The robot moves its gripper above the button and presses the button down until it reaches the pressed-button position.",
    ),
    (
        "metaworld/door-close-v3",
        "The robot pushes the door handle with its gripper until the door is closed at the closed-door handle position.",
    ),
    ("metaworld/pick-place-v3", "The robot grasps the puck, lifts it and places it at the target position."),
]


def messages(task: str) -> list[dict[str, str]]:
    t = _template("content")
    out = [{"role": "system", "content": t["system"]}]
    for ex, content in EXAMPLES:
        obs, act = describe(get_task(ex), "task")
        out.append({"role": "user", "content": t["user"].format(observations=obs, actions=act)})
        out.append({"role": "assistant", "content": f"Task: {content}"})
    obs, act = describe(get_task(task), "task")
    out.append({"role": "user", "content": t["user"].format(observations=obs, actions=act)})
    return out


def main() -> None:
    tasks = list(dict.fromkeys(get_sequence("cw10")))
    llm = LocalBackend()
    answers, seconds = {}, {}
    for task in tasks:
        t0 = time.perf_counter()
        raw = llm.chat(messages(task))
        seconds[task] = round(time.perf_counter() - t0, 1)
        answers[task] = {"raw": raw, "content": parse_content(raw)}
        print(f"{task.split('/')[-1]:22s} {answers[task]['content']}")
    atomic_write_text(
        OUT,
        json.dumps(
            {"examples": EXAMPLES, "answers": answers, "seconds": seconds, "decoding": llm.decoding(), "git_revision": git_revision()},
            indent=1,
        )
        + "\n",
    )
    sep = json.loads(SEPARATION.read_text())
    sep["sources"]["llm-4-examples"] = separation([answers[t]["content"] for t in tasks], tasks)
    atomic_write_text(SEPARATION, json.dumps(sep, indent=1) + "\n")
    for name, r in sep["sources"].items():
        print(
            f"{name:16s} mean {r['mean_pair_similarity']:.3f}  max {r['max_pair_similarity']:.3f}  identical pairs {r['identical_text_pairs']}"
        )


if __name__ == "__main__":
    main()
