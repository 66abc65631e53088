"""What the datasets read from recordings (Cityscapes, your own video) share: frames around an anchor, epochs."""

from __future__ import annotations

from collections.abc import Sequence

import torch


class RecordedClips(torch.utils.data.Dataset):
    """Base of the datasets whose items are clips of recorded frames around an anchor frame.

    Args:
        split: the split the dataset reads.
        offsets: distinct frame offsets relative to the anchor, e.g. ``[-1, 0, 1]`` (a stage's ``frames``).
        seed: seed of the augmentation; item ``i`` of epoch ``e`` depends on ``(seed, e, i)`` only.
        augment: apply the dataset's augmentation (training) or only its deterministic resizing.

    Raises:
        ValueError: ``offsets`` is empty or repeats an offset.
    """

    def __init__(self, *, split: str, offsets: Sequence[int], seed: int, augment: bool):
        self.split, self.seed, self.augment = split, seed, augment
        self.offsets = tuple(int(o) for o in offsets)
        if not self.offsets or len(set(self.offsets)) != len(self.offsets):
            raise ValueError(f"offsets must be distinct frame offsets, got {self.offsets}")
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Draws other augmentations in each epoch; item ``i`` of epoch ``e`` depends on ``(seed, e, i)`` only."""
        self.epoch = epoch
