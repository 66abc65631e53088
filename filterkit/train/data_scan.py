"""Every clip of every split a recipe's stages read, read once (``filterkit recipe check --all-data``).

The start checks of a run read only the first training and validation clip of each stage; a file broken further in
is found when a step or the end-of-stage validation reads it. A new download is worth reading whole once: this
reads each clip of each (split, frames) the stages use, with their labels, and lists every clip that cannot be read
or is of a size the filter cannot run on, not only the first.
"""

from __future__ import annotations

from collections.abc import Callable

from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from filterkit.errors import DataError
from filterkit.train.data import build_dataset, check_frame_size


class _Problems(Dataset):
    """``dataset[i]`` read and checked, as the problem it raises (its message) or None."""

    def __init__(self, dataset: Dataset, stride: int):
        self.dataset, self.stride = dataset, stride

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> str | None:
        try:
            check_frame_size(self.dataset[index], self.stride)
        except DataError as exc:
            return exc.user_message()
        return None


def read_every_clip(recipe, stride: int, write: Callable[[str], None]) -> list[str]:
    """Reads every clip of the training and validation splits with the frames of each stage (each pair of split and
    frames once, in the recipe's ``data.num_workers`` processes) and returns the problems found, each with its
    split, frames and clip; ``write`` gets a line per pair read."""
    data, problems, seen = recipe.data, [], set()
    for spec in recipe.stages:
        for field, split in (("train_split", data.train_split), ("val_split", data.val_split)):
            if split is None or (split, tuple(spec.frames)) in seen:
                continue
            seen.add((split, tuple(spec.frames)))
            try:
                dataset = build_dataset(data, split, spec.frames, recipe.seed, augment=False)
            except DataError as exc:
                problems.append(f"data.{field} {split!r}, frames {spec.frames}: {exc.user_message()}")
                continue
            loader = DataLoader(_Problems(dataset, stride), batch_size=None, num_workers=data.num_workers)
            found = [(i, p) for i, p in enumerate(tqdm(loader, desc=f"{split} {spec.frames}", leave=False)) if p]
            problems += [f"data.{field} {split!r}, frames {spec.frames}, clip {i}: {p}" for i, p in found]
            write(f"data.{field} {split!r}, frames {spec.frames}: {len(dataset)} clips read, {len(found)} with a "
                  "problem")
    return problems
