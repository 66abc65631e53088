"""What a classical flow teacher costs per frame pair: ``opencv_dis`` at each preset and finest scale and frame size.

The synthetic recipe's residual flow decoder starts from DIS between ``x^_t`` and ``x_t`` (``initial_flow`` of the
``pixels`` flow head), so its cost is paid at every step of stages 2-4 and of inference. Frames are smooth random
textures shifted by two pixels; the median of ``--repeats`` calls after one warm-up call, OpenCV on ``--threads``
threads. docs/results.md quotes the table.

    PYTHONPATH=. python benchmarks/teacher_speed.py [--sizes 64x128 1024x2048] [--threads 1] [--repeats 20]
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import torch
import torch.nn.functional as F

from filterkit.registry import build


SETTINGS = ({"preset": "medium"}, {"preset": "medium", "finest_scale": 0}, {"preset": "fast", "finest_scale": 0})


def frames(H: int, W: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(source, target)``: a smooth texture and the same shifted by two pixels, ``(1, 3, H, W)``."""
    noise = torch.rand(1, 3, max(H // 8, 2), max(W // 8, 2), generator=torch.Generator().manual_seed(0))
    target = F.interpolate(noise, size=(H, W), mode="bicubic", align_corners=False).clamp(0, 1)
    return torch.roll(target, shifts=2, dims=-1), target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["64x128", "256x512", "1024x2048"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    print(f"OpenCV threads: {args.threads}; median of {args.repeats} calls\n")
    print("| frames | teacher | ms per frame pair |\n|---|---|---:|")
    for size in args.sizes:
        source, target = frames(*map(int, size.split("x")))
        for setting in SETTINGS:
            teacher = build("flow_teachers", "opencv_dis", setting)
            teacher(source, target)
            seconds = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                teacher(source, target)
                seconds.append(time.perf_counter() - start)
            print(f"| {size} | opencv_dis {setting} | {1000 * statistics.median(seconds):.1f} |")


if __name__ == "__main__":
    main()
