"""Success curves per task over the whole sequence, as in Continual World's figures."""

from __future__ import annotations

from pathlib import Path


def plot_success(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sm = result["success_matrix"]
    steps, tasks, success = sm["steps"], sm["tasks"], sm["success"]
    delta = result["protocol"]["spec"]["steps_per_task"]
    n = len(tasks)
    fig, axes = plt.subplots(n, 1, figsize=(8, 0.9 * n + 1), sharex=True, squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        ax.axvspan(i * delta, (i + 1) * delta, color="0.9")
        ax.plot(steps, [row[i] for row in success], marker=".", lw=1)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(tasks[i].split("/")[-1], rotation=0, ha="right", fontsize=7)
        ax.tick_params(labelsize=7)
    axes[-1, 0].set_xlabel("gradient steps")
    m = result["metrics"]
    fig.suptitle(
        f"{result['method']['name']} on {result['sequence']['name']} ({result['protocol']['id']}), seed {result['seed']}: P {m['P']:.2f} F {m['F']:.2f} G {m['G']:.2f}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
