"""The lock-in check of a stage that learns depth and pose self-supervised (docs/training.md, "Lock-in check").

Depth and pose learn together from the photometric loss, and in some runs the pose head settles early on one small
forward motion for every clip: then no depth explains the parallax better than a flat one, and the depth decoder
flattens until its sigmoid saturates, past recovery (docs/results.md, "How reliably stage 1 locks in"). Whether a
run locks in is decided in its first hundreds of steps, by the order of its clips as much as by its seed. A stage
with ``lock_in`` watches the smoothness term, the edge-aware gradient of the mean-normalised inverse depth: where
its mean over the :data:`WINDOW` steps up to ``lock_in.step`` is below ``lock_in.min_smoothness``, the depth is
flat, and the stage starts again from its first weights with the next attempt's order of clips and random stream.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from filterkit.errors import FilterkitError
from filterkit.train.distributed import Distributed
from filterkit.train.progress import TermMeter

#: Steps up to ``lock_in.step`` whose smoothness term is averaged.
WINDOW = 50


def stage_data_seed(seed: int, index: int, attempt: int) -> int:
    """The seed of a stage's order of clips (its sampler adds the epoch) and of its loader's workers: ``seed +
    stage`` for the first attempt (docs/training.md), a hash of ``(seed, stage, attempt)`` after a restart."""
    if attempt == 0:
        return seed + index
    return int(np.random.SeedSequence([seed, index, attempt]).generate_state(1)[0])


class NotLockedIn(FilterkitError):
    """The stage's depth is flat at its lock-in check (raised on every rank alike).

    Attributes:
        wall_s: the stage's training wall time so far, this attempt's and the earlier ones'.
    """

    def __init__(self, message: str, wall_s: float):
        super().__init__(message)
        self.wall_s = wall_s


class LockInWatch:
    """Averages the smoothness term over the window and checks it at ``lock_in.step``.

    Args:
        spec: the stage's ``lock_in``, or None (nothing is watched).
        device: where the loss terms are.
    """

    def __init__(self, spec, device: torch.device):
        self.spec = spec
        self.meter = TermMeter(("smoothness",), device)

    def update(self, done: int, terms: dict[str, Tensor]) -> None:
        """Adds the terms of the step that brought the count to ``done``, if it lies in the window."""
        if self.spec is not None and self.spec.step - WINDOW < done <= self.spec.step:
            self.meter.update(terms)

    def check(self, done: int, ctx: Distributed, wall_s: float) -> None:
        """At ``lock_in.step`` (a collective there: every rank calls it).

        Raises:
            NotLockedIn: the mean over the window is below ``lock_in.min_smoothness`` (or every step was skipped).
        """
        if self.spec is None or done != self.spec.step:
            return
        smoothness = self.meter.mean(ctx)["smoothness"]
        if not smoothness >= self.spec.min_smoothness:
            raise NotLockedIn(f"after step {done} the inverse depth is flat (smoothness {smoothness:.3g}, the mean "
                              f"of its last {min(WINDOW, done)} steps, below lock_in.min_smoothness "
                              f"{self.spec.min_smoothness:g}): depth and pose did not lock in", wall_s)
