"""Command-line arguments of ``filterkit eval``, ``infer`` and ``bench``.

Kept free of heavy imports (no torch) so that ``filterkit.cli`` stays quick to import; each command's work, and its
``main(args)``, lives in :mod:`filterkit.eval.run`, :mod:`filterkit.infer` and :mod:`filterkit.bench.run`.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

#: what a recipe's ``device`` and the commands' ``--device`` may say (``filterkit.load`` also takes a torch device)
DEVICES = ("auto", "cpu", "cuda")


class ArgumentValueError(argparse.ArgumentTypeError, ValueError):
    """A command-line value that does not parse: argparse prints its message (it hides a plain ValueError's)."""


def whole_number(minimum: int):
    """The argparse type of a whole number of at least ``minimum``; anything else is an :class:`ArgumentValueError`."""

    def parse(text: str) -> int:
        if not text.strip().isdigit() or int(text) < minimum:
            raise ArgumentValueError(f"expected a whole number of at least {minimum}, got {text!r}")
        return int(text)

    return parse


def positive_float(text: str) -> float:
    """A finite number above 0.

    Raises:
        ArgumentValueError: anything else.
    """
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0):
        raise ArgumentValueError(f"expected a number above 0, got {text!r}")
    return value


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """``"fx,fy,cx,cy"`` as four floats (pixels of the stored frames).

    Raises:
        ArgumentValueError: not four comma-separated numbers.
    """
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or not all(map(math.isfinite, values)):
        raise ArgumentValueError(f"expected fx,fy,cx,cy (four numbers), got {text!r}")
    return values  # type: ignore[return-value]


def parse_size(text: str) -> tuple[int, int]:
    """``"HxW"`` as ``(H, W)``.

    Raises:
        ArgumentValueError: not two positive integers joined by ``x``.
    """
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise ArgumentValueError(f"expected HxW (e.g. 256x512), got {text!r}")
    return int(parts[0]), int(parts[1])


def add_eval_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``filterkit eval``."""
    parser.add_argument("recipe", help="recipe whose data and eval sections to use")
    parser.add_argument("--checkpoint", required=True, type=Path, help="checkpoint to evaluate")
    parser.add_argument("--compare", nargs="+", type=Path, default=[], metavar="CKPT",
                        help="more checkpoints (of any recipe) for the same table")
    parser.add_argument("--names", nargs="+", help="a name per checkpoint for the table")
    parser.add_argument("--model-recipes", nargs="+", metavar="RECIPE",
                        help="per checkpoint, a recipe whose filter to build and give the modules the checkpoint has "
                             "trained (e.g. one without a predict step); '-' rebuilds the checkpoint's own")
    parser.add_argument("--split", help="split to evaluate (default: the recipe's eval.split)")
    parser.add_argument("--out", type=Path, help="output folder (default: <output.dir>/eval)")
    parser.add_argument("--device", choices=DEVICES, help="default: the recipe's device")
    parser.add_argument("--max-sequences", type=whole_number(1), help="evaluate at most this many sequences")


def add_infer_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``filterkit infer``."""
    parser.add_argument("input", type=Path, help="video file or folder of frames")
    parser.add_argument("--checkpoint", required=True, type=Path, help="checkpoint written by filterkit train")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--intrinsics", type=parse_intrinsics, metavar="fx,fy,cx,cy",
                        help="pixels of the stored frames (default: camera.json in the frames folder or the one "
                             "above it / beside the video)")
    parser.add_argument("--point-cloud", action="store_true", help="also write RGB and semantic PLY point clouds")
    parser.add_argument("--size", type=parse_size, metavar="HxW",
                        help="resize the frames (default: their size floored to the filter's stride)")
    parser.add_argument("--device", choices=DEVICES, default="auto")
    parser.add_argument("--fps", type=positive_float, default=10.0, help="frame rate of panels.mp4")
    parser.add_argument("--recipe", type=Path, help="build this recipe's filter from the modules the checkpoint "
                        "trained, e.g. recipes/synthetic/per_frame.yaml for a stage-1 checkpoint (default: its own)")


def add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``filterkit bench``."""
    parser.add_argument("recipe", help="recipe whose model to measure (randomly initialised)")
    parser.add_argument("--device", choices=DEVICES, default="cpu")
    parser.add_argument("--size", type=parse_size, default=(256, 512), metavar="HxW", help="frame size (256x512)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")
    parser.add_argument("--compile", action="store_true", help="measure with torch.compile")
    parser.add_argument("--repeats", type=whole_number(1), default=5,
                        help="timed clips per figure; the median is reported")
    parser.add_argument("--warmup", type=whole_number(0), default=2, help="untimed clips first")
    parser.add_argument("--threads", type=whole_number(1), help="CPU threads (default: torch's)")
    parser.add_argument("--train-batch", type=whole_number(1), help="clips per training step (default: each stage's)")
    parser.add_argument("--no-training", action="store_true", help="skip the training step of each stage (its memory "
                        "and time)")
