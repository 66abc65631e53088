"""What a training run reports: ``OUTPUT/metrics.jsonl``, a tqdm bar per stage, TensorBoard when installed.

``metrics.jsonl`` gets one JSON object per logged step::

    {"stage": "geometry", "stage_index": 1, "step": 50, "loss": 0.41, "segmentation": 0.33,
     "photometric": 0.04, "smoothness": 0.01, "lr": 0.0002, "samples_per_s": 25.3, "skipped": 0, "time": ...}

where the loss terms are unweighted means over the steps since the previous line (and over the processes), and
``loss`` is their weighted sum. A resumed stage first drops the lines it is about to write again.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from torch import Tensor
from tqdm import tqdm

from filterkit.outputs import write_text_atomic
from filterkit.train.distributed import Distributed, mean_over_ranks


def _records(path: Path) -> Iterator[tuple[str, dict[str, Any]]]:
    """The lines of a metrics file that parse, with their records (a line cut short by a kill does not)."""
    for line in path.read_text().splitlines() if path.exists() else ():
        try:
            yield line, json.loads(line)
        except json.JSONDecodeError:
            continue


def trim_metrics(path: Path, stage_index: int, step: int) -> None:
    """Drops the lines of stage ``stage_index`` (1-based) after ``step`` and of every later stage."""
    if not path.exists():
        return
    kept = [line for line, record in _records(path)
            if record["stage_index"] < stage_index or (record["stage_index"] == stage_index and record["step"] <= step)]
    write_text_atomic(path, "".join(f"{line}\n" for line in kept))  # a kill now loses no line kept


def last_logged(path: Path, stage_index: int) -> dict[str, Any]:
    """The last record logged for stage ``stage_index`` (1-based), without its stage, step and time; empty if none."""
    found = [r for _, r in _records(path) if r["stage_index"] == stage_index]
    return {k: v for k, v in found[-1].items() if k not in ("stage", "stage_index", "step", "time")} if found else {}


class TermMeter:
    """Running sums of the loss terms between two log lines, kept on the device (no per-step synchronisation)."""

    def __init__(self, terms: tuple[str, ...], device: torch.device):
        self.terms = terms
        self.sums = torch.zeros(len(terms), device=device, dtype=torch.float64)
        self.count = 0

    def update(self, values: dict[str, Tensor]) -> None:
        self.sums += torch.stack([values[t].detach().double() for t in self.terms])
        self.count += 1

    def state(self) -> dict[str, Any]:
        """The sums so far, for a checkpoint: a run resumed mid-window logs the window's mean as if never stopped."""
        return {"terms": list(self.terms), "sums": self.sums.tolist(), "count": self.count}

    def load_state(self, state: dict[str, Any] | None) -> None:
        """Continues from :meth:`state` (of the same terms; anything else leaves the meter empty)."""
        if state and state["terms"] == list(self.terms):
            self.sums.copy_(torch.tensor(state["sums"], dtype=torch.float64))
            self.count = int(state["count"])

    def mean(self, ctx: Distributed) -> dict[str, float]:
        """Means since the last call, over the steps and the processes (a collective: every rank calls it); NaN
        when every step since was skipped (the ranks skip together)."""
        means = mean_over_ranks(self.sums / self.count if self.count else torch.full_like(self.sums, float("nan")),
                                ctx).tolist()
        self.sums.zero_()
        self.count = 0
        return dict(zip(self.terms, means))


class StageProgress:
    """The bar, the JSON lines and the TensorBoard scalars of one stage; silent except on rank 0.

    Args:
        output: the run's output folder.
        stage_index: 1-based index of the stage.
        num_stages: number of stages in the recipe.
        name: the stage name.
        steps: the stage's total steps.
        start: the step it starts from (non-zero when resumed).
        ctx: this process.
        tensorboard: also write TensorBoard scalars (if ``tensorboard`` is installed).
    """

    def __init__(self, output: Path, stage_index: int, num_stages: int, name: str, steps: int, start: int,
                 ctx: Distributed, tensorboard: bool = False):
        self.path, self.stage_index, self.name, self.main = output / "metrics.jsonl", stage_index, name, ctx.is_main
        self.bar = tqdm(total=steps, initial=start, desc=f"stage {stage_index}/{num_stages} {name}",
                        disable=not self.main, dynamic_ncols=True, leave=True)
        self.writer = _tensorboard(output / "tensorboard", self.write) if tensorboard and self.main else None
        if self.main:
            trim_metrics(self.path, stage_index, start)

    def write(self, message: str) -> None:
        """Prints a line above the bar (rank 0 only)."""
        if self.main:
            tqdm.write(message)

    def advance(self) -> None:
        self.bar.update(1)

    def log(self, step: int, record: dict[str, Any]) -> None:
        """Appends a line to ``metrics.jsonl``, shows the terms on the bar and writes TensorBoard scalars."""
        if not self.main:
            return
        line = {"stage": self.name, "stage_index": self.stage_index, "step": step, **record, "time": time.time()}
        with self.path.open("a") as f:
            f.write(json.dumps(line, allow_nan=True) + "\n")
        self.bar.set_postfix({k: _short(v) for k, v in record.items() if k not in ("skipped", "lr")}, refresh=False)
        if self.writer is not None:
            for key, value in record.items():
                self.writer.add_scalar(f"{self.name}/{key}", value, step)

    def close(self) -> None:
        self.bar.close()
        if self.writer is not None:
            self.writer.close()


def _short(value: float) -> str:
    return f"{value:.4g}" if math.isfinite(value) else str(value)


def _tensorboard(folder: Path, write):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        write("output.tensorboard is on but the tensorboard package is not installed; logging to metrics.jsonl only")
        return None
    return SummaryWriter(str(folder))
