"""The 3x3 local mean of SSIM on the CPU: ``avg_pool2d`` against a depthwise convolution, and the photometric loss.

``filterkit.losses.ssim`` takes the local means of its five moment maps (``x``, ``y``, ``x^2``, ``y^2``, ``xy`` of
every channel, reflection-padded) over a 3x3 window. Both ways give the same numbers to float rounding; this prints
their time for inference and for a training step (forward and backward pass) on the moment maps of a stage-1 batch
at each size, and the time of ``min_reprojection_loss`` over two sources (stage 1's photometric term) as it is now.

Times are the minimum over interleaved repetitions, which is robust to other processes sharing the CPU, after one
untimed repetition (the one-time costs).

    PYTHONPATH=. python benchmarks/photometric_speed.py [--threads N] [--repeats R] [--batch B]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

from filterkit.arguments import whole_number
from filterkit.losses import min_reprojection_loss

SIZES = [(64, 128), (128, 256), (256, 512)]


def avg_pool_mean(m: torch.Tensor) -> torch.Tensor:
    return F.avg_pool2d(m, 3, 1)


def depthwise_mean(m: torch.Tensor) -> torch.Tensor:
    return F.conv2d(m, m.new_full((m.shape[1], 1, 3, 3), 1 / 9), groups=m.shape[1])


def ms(fn: Callable[[], object]) -> float:
    start = time.perf_counter()
    fn()
    return 1e3 * (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=whole_number(1), default=torch.get_num_threads())
    parser.add_argument("--repeats", type=whole_number(1), default=10)
    parser.add_argument("--batch", type=whole_number(1), default=8)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"{args.threads} threads, batch {args.batch}, milliseconds (minimum of {args.repeats})\n")
    print("| size | avg_pool2d | depthwise conv | ratio | avg_pool2d, train | depthwise conv, train | ratio | "
          "max difference | min_reprojection_loss, train |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for H, W in SIZES:
        moments = torch.rand(args.batch, 15, H + 2, W + 2, requires_grad=True)
        images = [torch.rand(args.batch, 3, H, W, requires_grad=True) for _ in range(2)]
        valid = [torch.ones(args.batch, 1, H, W)] * 2
        sources, target = [torch.rand(args.batch, 3, H, W) for _ in range(2)], torch.rand(args.batch, 3, H, W)
        times: dict[str, list[float]] = {}
        for _ in range(1 + args.repeats):  # interleaved, so that a busy moment of the machine hits all alike
            for name, mean in (("pool", avg_pool_mean), ("conv", depthwise_mean)):
                with torch.no_grad():
                    times.setdefault(name, []).append(ms(lambda: mean(moments)))
                times.setdefault(name + " train", []).append(ms(lambda: mean(moments).sum().backward()))
            times.setdefault("loss", []).append(
                ms(lambda: min_reprojection_loss(images, valid, sources, target).backward()))
        t = {k: min(v[1:]) for k, v in times.items()}  # the first repetition is the untimed warm-up
        with torch.no_grad():
            diff = float((avg_pool_mean(moments) - depthwise_mean(moments)).abs().max())
        print(f"| {H}x{W} | {t['pool']:.1f} | {t['conv']:.1f} | {t['pool'] / t['conv']:.1f}x | {t['pool train']:.1f} "
              f"| {t['conv train']:.1f} | {t['pool train'] / t['conv train']:.1f}x | {diff:.1e} | {t['loss']:.1f} |")


if __name__ == "__main__":
    main()
