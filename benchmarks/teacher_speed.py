"""What a classical flow teacher costs per frame pair: ``opencv_dis`` at each preset and finest scale and frame size.

The synthetic recipe's residual flow decoder starts from DIS between ``x^_t`` and ``x_t`` (``initial_flow`` of the
``pixels`` flow head), so its cost is paid at every step of stages 2-4 and of inference. Frames are smooth random
textures shifted by two pixels, in batches of each of ``--batches`` pairs, which the teacher spreads over torch's
``--threads`` threads; OpenCV on ``--threads`` threads too; the median of ``--repeats`` calls after one warm-up call,
per frame pair. ``--teacher ARGS`` (repeatable, JSON arguments of ``opencv_dis``) times those settings instead of
the presets. docs/results.md quotes the tables.

    PYTHONPATH=. python benchmarks/teacher_speed.py [--sizes 64x128 1024x2048] [--batches 1 8] [--threads 2]
        [--teacher '{"finest_scale": 0, "patch_size": 12}']
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import time

import cv2
import torch
import torch.nn.functional as F

from filterkit.arguments import parse_size, whole_number
from filterkit.registry import build


SETTINGS = ({"preset": "medium"}, {"preset": "medium", "finest_scale": 0}, {"preset": "fast", "finest_scale": 0})


def frames(H: int, W: int, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(source, target)``: smooth textures and the same shifted by two pixels, ``(batch, 3, H, W)``."""
    noise = torch.rand(batch, 3, max(H // 8, 2), max(W // 8, 2), generator=torch.Generator().manual_seed(0))
    target = F.interpolate(noise, size=(H, W), mode="bicubic", align_corners=False).clamp(0, 1)
    return torch.roll(target, shifts=2, dims=-1), target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=parse_size, nargs="+", default=[(64, 128), (256, 512), (1024, 2048)],
                        metavar="HxW")
    parser.add_argument("--batches", type=whole_number(1), nargs="+", default=[1, 8])
    parser.add_argument("--threads", type=whole_number(1), default=2)
    parser.add_argument("--repeats", type=whole_number(1), default=20)
    parser.add_argument("--teacher", action="append", type=json.loads, metavar="ARGS",
                        help="JSON arguments of opencv_dis to time instead of the presets")
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    torch.set_num_threads(args.threads)
    print(f"OpenCV and torch threads: {args.threads}; median of {args.repeats} calls\n")
    print("| frames | pairs per call | teacher | ms per frame pair |\n|---|---:|---|---:|")
    for (H, W), batch, setting in itertools.product(args.sizes, args.batches, args.teacher or SETTINGS):
        source, target = frames(H, W, batch)
        teacher = build("flow_teachers", "opencv_dis", setting)
        teacher(source, target)
        seconds = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            teacher(source, target)
            seconds.append(time.perf_counter() - start)
        print(f"| {H}x{W} | {batch} | opencv_dis {setting} | {1000 * statistics.median(seconds) / batch:.1f} |")


if __name__ == "__main__":
    main()
