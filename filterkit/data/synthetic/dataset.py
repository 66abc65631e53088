"""The ``synthetic`` dataset: clips of procedural driving scenes with full ground truth.

Every anchor frame of every sequence of a split is one item: the frames at ``anchor + offset`` for each of the
stage's offsets (``[-1, 0, 1]`` a triplet, ``[0, 1]`` a pair, ``[0, ..., 5]`` a clip). Sequences are rendered on
the fly from their seeds or read back from a folder that ``filterkit synth`` wrote (``root``). With ``cache`` a
sequence is rendered (or read) once per process and kept in memory, shared by every dataset of that process (the
stages of one training run render their data once); each DataLoader worker process keeps its own copy.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pydantic
import torch

from filterkit.data.augment import AugmentArgs, augment_clip, item_generator
from filterkit.data.io import path_text
from filterkit.data.sample import Clip
from filterkit.data.synthetic.disk import read_camera, read_frames
from filterkit.data.synthetic.nuisance import Nuisance
from filterkit.data.synthetic.sequence import Frames, RenderedSequence, cityscapes_intrinsics
from filterkit.errors import DataError

SPLIT_SIZE = 1_000_000
SPLIT_SEEDS = {"train": 0, "val": SPLIT_SIZE, "test": 2 * SPLIT_SIZE}  # first scene seed of each split
CACHE: dict[tuple, Frames] = {}  # every frame of each sequence read or rendered with `cache` on, by its key


class SplitSizes(pydantic.BaseModel, extra="forbid"):
    """Number of sequences rendered for each split."""

    train: int = pydantic.Field(48, ge=0)
    val: int = pydantic.Field(8, ge=0)
    test: int = pydantic.Field(8, ge=0)


class SyntheticArgs(pydantic.BaseModel, extra="forbid"):
    """Arguments of the ``synthetic`` dataset.

    Attributes:
        root: folder written by ``filterkit synth`` to read (all its sequences of the split: scene seeds in the
            split's range), or None to render on the fly.
        size: ``(H, W)`` of the frames (with ``root``: the size they were written at).
        sequences: sequences per split when rendering on the fly.
        frames_per_sequence: frames of each rendered sequence.
        frame_rate: frames per second of the drive (Cityscapes: 17).
        seed: offset of the scene seeds inside each split's range: sequence ``i`` of split ``s`` is the scene
            of seed ``SPLIT_SEEDS[s] + seed + i``.
        nuisance: camera nuisance of rendered images.
        fx: focal length in pixels (None: the Cityscapes camera scaled to ``size``: ``2262.52 W / 2048``).
        fy: vertical focal length (None: ``2265.30 H / 1024``).
        cx: principal point column (None: ``(1096.98 + 0.5) W / 2048 - 0.5``).
        cy: principal point row (None: ``(513.137 + 0.5) H / 1024 - 0.5``).
        cache: keep every sequence in memory once rendered or read, for the life of the process (a 30-frame
            sequence with its ground truth takes about 15 MB at 96 x 192, 26 MB at 128 x 256).
        augmentation: what training augmentation does (used when the dataset is built with ``augment=True``), or
            None for none. The scenes drive on the right and turn either way, but 48 sequences hold few sharp turns
            of each sign; mirroring (``hflip``) gives every turn its mirror image.
    """

    root: Path | None = None
    size: tuple[pydantic.PositiveInt, pydantic.PositiveInt] = (128, 256)
    sequences: SplitSizes = SplitSizes()
    frames_per_sequence: int = pydantic.Field(30, ge=2)
    frame_rate: float = pydantic.Field(17.0, gt=0.0)
    seed: int = pydantic.Field(0, ge=0, lt=SPLIT_SIZE)
    nuisance: Nuisance = Nuisance()
    fx: float | None = pydantic.Field(None, gt=0.0)
    fy: float | None = pydantic.Field(None, gt=0.0)
    cx: float | None = None
    cy: float | None = None
    cache: bool = True
    augmentation: AugmentArgs | None = None

    @pydantic.model_validator(mode="after")
    def _seeds_inside_splits(self) -> SyntheticArgs:
        largest = max(self.sequences.train, self.sequences.val, self.sequences.test)
        if self.seed + largest > SPLIT_SIZE:
            raise ValueError(f"seed + sequences must stay below {SPLIT_SIZE} (the size of a split's seed range), "
                             f"got seed {self.seed} and {largest} sequences")
        return self

    def intrinsics(self) -> np.ndarray:
        """``(3, 3)`` intrinsics of rendered frames."""
        K = cityscapes_intrinsics(self.size)
        for (i, j), value in zip(((0, 0), (1, 1), (0, 2), (1, 2)), (self.fx, self.fy, self.cx, self.cy)):
            if value is not None:
                K[i, j] = value
        return K


class DiskSequence:
    """A sequence folder written by ``filterkit synth``."""

    def __init__(self, folder: Path, size: tuple[int, int]):
        self.folder, self.size = folder, size
        self.K, self.poses = read_camera(folder)
        self.length = len(self.poses)

    @property
    def name(self) -> str:
        """The folder's name."""
        return self.folder.name

    @property
    def key(self) -> tuple:
        """What identifies the sequence's frames in :data:`CACHE`."""
        return "disk", str(self.folder.resolve()), self.size

    def frames(self, ids: Sequence[int]) -> Frames:
        """Reads frames ``ids``."""
        return read_frames(self.folder, ids, self.poses, self.size)


class SyntheticDataset(torch.utils.data.Dataset):
    """Clips of synthetic driving scenes with depth, poses, flow, residual flow and moving masks.

    Args:
        args: dataset arguments.
        split: ``"train"``, ``"val"`` or ``"test"`` (disjoint scene seed ranges).
        offsets: frame offsets relative to the anchor frame, e.g. ``[-1, 0, 1]``.
        seed: the run's seed: the seed of the augmentation (the frames depend only on ``args`` and ``split``).
        augment: apply ``args.augmentation`` (training); item ``i`` of epoch ``e`` depends on ``(seed, e, i)`` only.

    Raises:
        ValueError: no offsets, or sequences shorter than the offsets span.
        DataError: an unknown split, ``root`` holds no sequence of the split, or a sequence's files are unreadable.
    """

    Args = SyntheticArgs

    def __init__(self, args: SyntheticArgs, *, split: str, offsets: Sequence[int], seed: int = 0,
                 augment: bool = False):
        if split not in SPLIT_SEEDS:
            raise DataError(f"split: the synthetic scenes have the splits {sorted(SPLIT_SEEDS)}, not {split!r}")
        if len(offsets) == 0:
            raise DataError("offsets: expected at least one frame offset, got none")
        self.args, self.split, self.offsets = args, split, np.asarray(offsets, dtype=np.int64)
        self.seed, self.augment, self.epoch = seed, augment, 0
        self.sequences = self._sequences()
        self.items = [(s, anchor) for s, sequence in enumerate(self.sequences)
                      for anchor in range(-self.offsets.min(), sequence.length - self.offsets.max())]
        if self.sequences and not self.items:
            raise DataError(f"offsets {list(offsets)} span more frames than the {split} sequences have "
                            f"({min(s.length for s in self.sequences)})")

    def _sequences(self) -> list[RenderedSequence | DiskSequence]:
        args, first = self.args, SPLIT_SEEDS[self.split]
        if args.root is None:
            K = args.intrinsics()
            return [RenderedSequence(first + args.seed + i, args.frames_per_sequence, args.size, K, args.nuisance,
                                     args.frame_rate) for i in range(getattr(args.sequences, self.split))]
        if not args.root.is_dir():
            raise DataError(f"data.dataset.args.root: no folder at {path_text(args.root)}")
        folders = [f for f in sorted(args.root.iterdir())
                   if f.is_dir() and f.name.isdigit() and first <= int(f.name) < first + SPLIT_SIZE]
        if not folders:
            raise DataError(f"{args.root}: no sequence of the {self.split} split (folders named by a scene seed in "
                            f"[{first}, {first + SPLIT_SIZE}), as `filterkit synth --seed {first}` writes them)")
        return [DiskSequence(f, args.size) for f in folders]

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        """Draws other augmentations in each epoch."""
        self.epoch = epoch

    def frames(self, index: int, ids: Sequence[int]) -> Frames:
        """Frames ``ids`` of sequence ``index`` (from the cache when it is on)."""
        sequence = self.sequences[index]
        if not self.args.cache:
            return sequence.frames(ids)
        if sequence.key not in CACHE:
            CACHE[sequence.key] = sequence.frames(range(sequence.length))
        return CACHE[sequence.key].take(ids)

    def __getitem__(self, i: int) -> Clip:
        index, anchor = self.items[i]
        sequence = self.sequences[index]
        f = self.frames(index, anchor + self.offsets)
        channels_first = lambda a: torch.from_numpy(a).permute(0, 3, 1, 2).contiguous()  # noqa: E731
        clip = Clip(
            images=channels_first(f.rgb).float() / 255.0,
            K=torch.from_numpy(np.asarray(sequence.K, np.float32)),
            labels=torch.from_numpy(f.semantic.astype(np.int64)),
            label_mask=torch.ones(len(f.frame_ids), dtype=torch.bool),
            frame_ids=torch.from_numpy(f.frame_ids),
            depth=torch.from_numpy(f.depth)[:, None],
            poses=torch.from_numpy(f.poses),
            flow=channels_first(f.flow),
            residual_flow=channels_first(f.residual_flow),
            moving=torch.from_numpy(f.moving)[:, None],
            sequence=sequence.name,
        )
        if self.augment and self.args.augmentation is not None:
            return augment_clip(clip, self.args.augmentation, None, item_generator(self.seed, self.epoch, i))
        return clip
