"""``filterkit synth``: render synthetic sequences and write them in the on-disk format (``disk.py``)."""

from __future__ import annotations

import time
from pathlib import Path

from tqdm import tqdm

from filterkit.data.synthetic.dataset import SPLIT_SEEDS, SPLIT_SIZE
from filterkit.data.synthetic.disk import README, write_camera, write_frames
from filterkit.data.synthetic.nuisance import Nuisance
from filterkit.data.synthetic.sequence import RenderedSequence, cityscapes_intrinsics


def write_dataset(out: Path, sequences: int, frames: int, size: tuple[int, int], seed: int,
                  nuisance: Nuisance | None = None, frame_rate: float = 17.0) -> float:
    """Renders ``sequences`` sequences of ``frames`` frames and writes them under ``out``, with a README.txt.

    Sequence ``i`` is the scene of seed ``seed + i``, in folder ``out/<seed + i, seven digits>``; its split is the
    seed's range (train below 1000000, val below 2000000, test below 3000000). The camera is the Cityscapes camera
    scaled to ``size`` (:func:`cityscapes_intrinsics`).

    Args:
        out: output folder (created).
        sequences: number of sequences.
        frames: frames per sequence.
        size: ``(H, W)``.
        seed: seed of the first sequence.
        nuisance: camera nuisance (default: :class:`Nuisance`'s defaults).
        frame_rate: frames per second of the drive.

    Returns:
        The rate at which frames were rendered and written (frames/s), which is also printed.

    Raises:
        ValueError: ``sequences`` below 1, ``frames`` below 2 (no stage trains on single frames), seeds outside
            the three splits' ``[0, 3000000)``, or a sequence folder of these seeds already in ``out``.
    """
    if sequences < 1:
        raise ValueError(f"sequences: expected at least 1, got {sequences}")
    if frames < 2:
        raise ValueError(f"frames: expected at least 2 frames per sequence, got {frames}")
    if seed < 0 or seed + sequences > len(SPLIT_SEEDS) * SPLIT_SIZE:
        raise ValueError(f"seed: the seeds {seed} .. {seed + sequences - 1} must lie in [0, "
                         f"{len(SPLIT_SEEDS) * SPLIT_SIZE}), the seeds of the splits {', '.join(SPLIT_SEEDS)}")
    out = Path(out)
    written = [name for name in (f"{seed + i:07d}" for i in range(sequences)) if (out / name).exists()]
    if written:  # another length or size would leave the old scene's frames beside the new one's
        raise ValueError(f"out: {out} already holds the sequence folder(s) {', '.join(written[:3])}"
                         f"{', ...' if len(written) > 3 else ''} of these seeds: remove them, or write to another "
                         "--out or from another --seed")
    out.mkdir(parents=True, exist_ok=True)
    (out / "README.txt").write_text(README)
    K = cityscapes_intrinsics(size)
    start = time.perf_counter()
    with tqdm(total=sequences * frames, unit="frame", desc="filterkit synth") as bar:
        for i in range(sequences):
            sequence = RenderedSequence(seed + i, frames, size, K, nuisance or Nuisance(), frame_rate)
            folder = out / sequence.name
            write_camera(folder, K, sequence.scene.camera[:frames])
            for t in range(frames):
                write_frames(folder, sequence.frames([t]))
                bar.update()
    rate = sequences * frames / (time.perf_counter() - start)
    print(f"filterkit synth: wrote {sequences} sequences x {frames} frames of {size[0]}x{size[1]} to {out} "
          f"at {rate:.1f} frames/s")
    return rate
