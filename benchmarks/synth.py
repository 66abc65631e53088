"""Render rate of the synthetic scenes on one CPU thread, with all their ground truth.

For each frame size it prints the frames per second of: ray casting a frame with every ground-truth map (RGB,
semantic and instance ids, moving mask, depth, flow, residual flow); the same plus the camera nuisance (what the
dataset serves); and that plus writing the frame in the on-disk format (what ``filterkit synth`` does). Scene
generation (once per sequence) is timed apart. Rates are per second of the process's CPU time (one thread, so per
second of one core), which other processes sharing the CPU do not inflate; the wall-clock rate of rendering and the
load average are printed beside them. Medians over sequences, after one untimed sequence (the one-time costs).
``docs/data.md`` quotes the table.

    PYTHONPATH=. python benchmarks/synth.py [--sequences N] [--frames T]
"""

from __future__ import annotations

import os

for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[variable] = "1"

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from filterkit.arguments import whole_number  # noqa: E402
from filterkit.data.synthetic import Nuisance, Renderer, cityscapes_intrinsics, make_scene  # noqa: E402
from filterkit.data.synthetic.disk import write_frames  # noqa: E402
from filterkit.data.synthetic.nuisance import apply_nuisance  # noqa: E402
from filterkit.data.synthetic.sequence import Frames  # noqa: E402

SIZES = ((96, 192), (128, 256), (256, 512))


def one_sequence(seed: int, frames: int, size: tuple[int, int], out: Path) -> np.ndarray:
    """CPU seconds for the scene and per frame for rendering, + nuisance, + writing; wall seconds per render."""
    start = time.process_time()
    scene = make_scene(seed, frames)
    made = time.process_time()
    renderer = Renderer(scene, cityscapes_intrinsics(size), size)
    render = nuisance = write = wall = 0.0
    for t in range(frames):
        w0, t0 = time.perf_counter(), time.process_time()
        f = renderer.frame(t)
        w1, t1 = time.perf_counter(), time.process_time()
        rgb = apply_nuisance(f.rgb, f.flow, Nuisance(), seed, t)
        t2 = time.process_time()
        write_frames(out, Frames(np.array([t]), rgb[None], f.semantic[None], f.instance[None], f.moving[None],
                                 f.depth[None], f.flow[None], f.residual_flow[None], scene.camera[t : t + 1]))
        t3 = time.process_time()
        render, nuisance, write, wall = render + t1 - t0, nuisance + t2 - t1, write + t3 - t2, wall + w1 - w0
    return np.array([made - start, render, nuisance, write, wall]) / np.array([1.0, frames, frames, frames, frames])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", type=whole_number(1), default=4)
    parser.add_argument("--frames", type=whole_number(1), default=30)
    args = parser.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    print(f"synthetic scenes, one thread, {args.sequences} sequences x {args.frames} frames per size, "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'size':>9} | {'render + all GT':>15} | {'+ nuisance':>10} | {'+ write':>8} | {'scene':>7} | "
          f"{'render, wall':>12}")
    print(f"{'':>9} | {'frames/s':>15} | {'frames/s':>10} | {'frames/s':>8} | {'s/seq':>7} | {'frames/s':>12}")
    with tempfile.TemporaryDirectory() as tmp:
        one_sequence(0, args.frames, SIZES[0], Path(tmp) / "warm-up")  # untimed: the one-time costs
        for H, W in SIZES:
            runs = np.array([one_sequence(seed, args.frames, (H, W), Path(tmp) / f"{H}x{W}-{seed}")
                             for seed in range(args.sequences)])
            scene, render, nuisance, write, wall = np.median(runs, axis=0)
            print(f"{f'{H}x{W}':>9} | {1 / render:15.1f} | {1 / (render + nuisance):10.1f} | "
                  f"{1 / (render + nuisance + write):8.1f} | {scene:7.2f} | {1 / wall:12.1f}")


if __name__ == "__main__":
    main()
