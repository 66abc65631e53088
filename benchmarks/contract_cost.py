"""What the checks of the filter parts' outputs (``filterkit.filter.contracts``) cost a filter step: the trained
filter's step over random frames with the checks, and with each replaced by the identity, in alternating rounds.
Prints the median milliseconds per step of each.

    PYTHONPATH=. python benchmarks/contract_cost.py CHECKPOINT [--batch 4] [--size 64x128] [--steps 40] [--rounds 5]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

import filterkit.filter.contracts as contracts
import filterkit.filter.predict as predict
import filterkit.filter.structured as structured
from filterkit.api import load_model
from filterkit.arguments import parse_size, whole_number

#: Each check of a filter step, and which of its arguments it returns when the output passes (None: nothing).
CHECKS = {"check_features": 1, "check_pose": 1, "check_flow": 1, "check_logits": 1, "check_disparity": 1,
          "check_state": 2, "check_returned": None, "check_intermediates": None}
#: The modules that call them.
CALLERS = (structured, predict)


def identity(name: str):
    """The check ``name`` replaced by what it returns when its output passes."""
    passed = CHECKS[name]
    return lambda *args: None if passed is None else args[passed]


def use_checks(on: bool, real: dict) -> None:
    for module in CALLERS:
        for name in CHECKS:
            if hasattr(module, name):
                setattr(module, name, real[name] if on else identity(name))


@torch.no_grad()
def ms_per_step(model, frames: torch.Tensor, K: torch.Tensor, steps: int) -> float:
    _, state = model.init(frames, K)
    began = time.perf_counter()
    for _ in range(steps):
        _, state = model.step(frames, K, state)
    return (time.perf_counter() - began) / steps * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--batch", type=whole_number(1), default=4)
    parser.add_argument("--size", type=parse_size, default=(64, 128))
    parser.add_argument("--steps", type=whole_number(1), default=40)
    parser.add_argument("--rounds", type=whole_number(1), default=5)
    args = parser.parse_args()
    model, _, _ = load_model(args.checkpoint, "cpu")
    (H, W), B = args.size, args.batch
    frames = torch.rand(B, 3, H, W, generator=torch.Generator().manual_seed(0))
    K = torch.tensor([[W, 0.0, (W - 1) / 2], [0.0, W, (H - 1) / 2], [0.0, 0.0, 1.0]]).expand(B, 3, 3)
    real = {name: getattr(contracts, name) for name in CHECKS}
    ms_per_step(model, frames, K, 5)  # warm-up
    times = {True: [], False: []}
    for round in range(args.rounds):
        for on in (True, False) if round % 2 else (False, True):  # each first in every other round
            use_checks(on, real)
            times[on].append(ms_per_step(model, frames, K, args.steps))
    use_checks(True, real)
    print(f"| checks | ms per step (batch {B}, {H}x{W}), median of {args.rounds} |")
    print("|---|---:|")
    for on in (True, False):
        print(f"| {'on' if on else 'off'} | {statistics.median(times[on]):.2f} |")


if __name__ == "__main__":
    main()
