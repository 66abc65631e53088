"""Loss curves of training runs, read from their ``metrics.jsonl``."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from filterkit.outputs import write_atomic  # noqa: E402

NON_TERMS = {"stage", "stage_index", "step", "lr", "samples_per_s", "skipped", "time"}


def read_metrics(path: Path) -> dict[str, dict[str, list[tuple[int, float]]]]:
    """Stage name -> loss term (``loss`` is the weighted total) -> ``(step, value)`` points.

    Lines cut short by a kill are passed over.
    """
    curves: dict[str, dict[str, list[tuple[int, float]]]] = defaultdict(lambda: defaultdict(list))
    for line in Path(path).read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        for term, value in record.items():
            if term not in NON_TERMS and isinstance(value, int | float):
                curves[record["stage"]][term].append((record["step"], float(value)))
    return curves


def plot_loss_curves(runs: dict[str, Path], out: Path) -> Path:
    """One row of plots per run, one plot per stage, every loss term on a log axis; saved as a PNG, atomically."""
    curves = {name: read_metrics(path) for name, path in runs.items() if Path(path).exists()}
    columns = max((len(stages) for stages in curves.values()), default=1)
    fig, axes = plt.subplots(max(len(curves), 1), columns, figsize=(4 * columns, 3 * max(len(curves), 1)),
                             squeeze=False)
    for row, (name, stages) in enumerate(curves.items()):
        for col, (stage, terms) in enumerate(stages.items()):
            ax = axes[row][col]
            for term, points in terms.items():
                steps, values = zip(*points)
                ax.plot(steps, [max(v, 1e-8) for v in values], label=term, linewidth=2 if term == "loss" else 1)
            ax.set_yscale("log")
            ax.set_title(f"{name}: {stage}", fontsize=9)
            ax.set_xlabel("step")
            ax.legend(fontsize=6)
        for col in range(len(stages), columns):
            axes[row][col].axis("off")
    fig.tight_layout()
    write_atomic(out, lambda f: fig.savefig(f, format="png", dpi=100))
    plt.close(fig)
    return out
