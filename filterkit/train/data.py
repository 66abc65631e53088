"""The clips a stage trains on: the recipe's dataset with the stage's frames, in an order that a resumed run repeats.

The order is a pure function of ``(seed, epoch, position)``: the :class:`~torch.utils.data.DistributedSampler`
permutation of each epoch, read from the position a run starts at, epochs following each other without a gap (a
batch may hold the last clips of one epoch and the first of the next). Each item is fetched as ``(epoch, index)``
so the dataset draws the augmentation of that epoch inside the DataLoader worker (``set_epoch`` of the datasets),
and one DataLoader iterator serves the whole stage.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterator

import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler

from filterkit.data.sample import Clip, check_clip, collate_clips
from filterkit.errors import DataError, FilterkitError, PluginLoadError
from filterkit.filter.frame_size import frame_size_problem
from filterkit.registry import get


def build_dataset(data_spec, split: str, frames: list[int], seed: int, augment: bool) -> Dataset:
    """The recipe's dataset plugin for one split and one stage's frame offsets.

    Args:
        data_spec: the recipe's ``data`` section.
        split: e.g. ``data.train_split``.
        frames: the stage's frame offsets around the anchor.
        seed: the augmentation seed (the recipe's ``seed``).
        augment: augment the clips (training); passed to datasets that take an ``augment`` argument.

    Raises:
        PluginLoadError: the plugin's constructor does not take ``(args, *, split, offsets, seed)``, or fails with
            an error other than a file's (a defect of the plugin, named).
        DataError: the dataset cannot be built (its own error, or a file's that the plugin raised, named).
    """
    component = data_spec.dataset
    cls = get("datasets", component.name)
    plugin = f"data.dataset: plugin {component.name!r} of group 'filterkit.datasets'"
    kwargs = {"split": split, "offsets": list(frames), "seed": seed}
    signature = inspect.signature(cls)
    if "augment" in signature.parameters:
        kwargs["augment"] = augment
    try:
        signature.bind(component.args, **kwargs)
    except TypeError as exc:
        raise PluginLoadError(f"{plugin}: its constructor must take (args, *, split, offsets, seed[, augment]) "
                              f"(docs/plugins.md): {exc}") from None
    try:
        dataset = cls(component.args, **kwargs)
    except FilterkitError:
        raise
    except OSError as exc:  # a file the plugin reads: missing, unreadable
        raise DataError(f"{plugin} cannot be built for split {split!r}: {type(exc).__name__}: {exc}") from exc
    except Exception as exc:
        raise PluginLoadError(f"{plugin} cannot be built for split {split!r}: {type(exc).__name__}: {exc}") from exc
    try:
        len(dataset)
    except TypeError as exc:  # no __len__, or one that returns no whole number: the samplers need it
        raise PluginLoadError(f"{plugin} built a {type(dataset).__name__} without a length ({exc}): a dataset is a "
                              "map-style torch Dataset with __len__ and __getitem__ (docs/plugins.md)") from None
    return dataset


def evenly_spaced(length: int, count: int) -> list[int]:
    """``min(count, length)`` indices spread evenly over ``range(length)``, first and last included.

    Example:
        >>> evenly_spaced(10, 4)
        [0, 3, 6, 9]
    """
    return torch.linspace(0, length - 1, min(count, length)).round().long().unique().tolist()


class EpochItems(Dataset):
    """A dataset indexed by ``(epoch, index)``: sets the epoch of the wrapped dataset, then fetches the item."""

    def __init__(self, dataset: Dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, item: tuple[int, int]) -> Clip:
        epoch, index = item
        if hasattr(self.dataset, "set_epoch"):
            self.dataset.set_epoch(epoch)
        try:
            return self.dataset[index]
        except DataError as exc:
            raise DataError(f"clip {index}: {exc}") from exc


class StageSampler(Sampler):
    """Endless ``(epoch, index)`` items of one rank, starting at item ``start`` of the rank's stream.

    Args:
        sampler: this rank's :class:`DistributedSampler` (``set_epoch`` reshuffles it).
        start: position in the stream (the clips the steps done took).
    """

    def __init__(self, sampler: DistributedSampler, start: int = 0):
        self.sampler, self.start = sampler, start

    def __iter__(self) -> Iterator[tuple[int, int]]:
        per_epoch = len(self.sampler)
        epoch, offset = divmod(self.start, per_epoch)
        while True:
            self.sampler.set_epoch(epoch)
            for index in list(self.sampler)[offset:]:
                yield epoch, index
            epoch, offset = epoch + 1, 0


def check_enough_clips(dataset: Dataset, sampler: DistributedSampler, batch_size: int) -> None:
    """Raises :class:`DataError` when a rank's share of ``dataset`` (its ``sampler``) holds fewer clips than one
    batch of ``batch_size``."""
    if len(sampler) < batch_size:
        raise DataError(f"the training data has {len(dataset)} clips, {len(sampler)} per process: fewer than the "
                        f"{batch_size} clips of one batch per process")


def check_frame_size(clip: Clip, stride: int) -> Clip:
    """``clip`` if it is a :class:`Clip` as documented (:func:`~filterkit.data.sample.check_clip`) whose frames'
    height and width are multiples of the filter's ``stride``.

    Raises:
        DataError: it is not (for the size, the message gives the nearest size below that is).
    """
    problem = frame_size_problem(tuple(check_clip(clip).images.shape[-2:]), stride)
    if problem:
        raise DataError(f"frames of {problem} (sequence {clip.sequence!r}): resize them (the `size` of the frames, "
                        "synthetic and Cityscapes datasets)")
    return clip


def stage_batches(dataset: Dataset, sampler: DistributedSampler, batch_size: int, start_clip: int,
                  num_workers: int, seed: int, pin_memory: bool = False) -> Iterator[Clip]:
    """Endless batches of one rank from clip ``start_clip`` of its stream on.

    Args:
        dataset: the stage's training dataset.
        sampler: this rank's sampler.
        batch_size: clips per rank and step.
        start_clip: the clips of the rank's stream the steps done took (a resumed run continues the stream there,
            :func:`~filterkit.train.run.clips_taken`).
        num_workers: DataLoader workers (the recipe's ``data.num_workers``).
        seed: seeds the workers' RNGs, so that they do not draw from the global generator.
        pin_memory: pin host memory (GPU training).

    Raises:
        DataError: the dataset has fewer clips per rank than one batch.
    """
    check_enough_clips(dataset, sampler, batch_size)
    loader = DataLoader(EpochItems(dataset), batch_size=batch_size, sampler=StageSampler(sampler, start_clip),
                        num_workers=num_workers, collate_fn=collate_clips, pin_memory=pin_memory,
                        generator=torch.Generator().manual_seed(seed), persistent_workers=False)
    return iter(loader)
