"""The order of a stage's clips: a resumed run continues it, two processes split it as one would see it; the
validation clips at the end of a stage."""

from __future__ import annotations

import itertools

import pytest
import torch
from torch.utils.data import Dataset, DistributedSampler
from torch.utils.data._utils.pin_memory import pin_memory

from filterkit.data.sample import Clip, collate_clips
from filterkit.errors import DataError
from filterkit.train import validate as validation
from filterkit.train.data import EpochItems, StageSampler, evenly_spaced, stage_batches


class Numbered(Dataset):
    """Clip ``i`` holds the number ``i`` (and the epoch it was fetched for) in its frame ids."""

    def __init__(self, n: int):
        self.n, self.epoch = n, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> Clip:
        return Clip(images=torch.zeros(1, 3, 2, 2), K=torch.eye(3), labels=torch.zeros(1, 2, 2, dtype=torch.long),
                    label_mask=torch.ones(1, dtype=torch.bool), frame_ids=torch.tensor([i * 100 + self.epoch]))


def items(n: int, world: int, rank: int, start: int, count: int) -> list[tuple[int, int]]:
    sampler = DistributedSampler(range(n), num_replicas=world, rank=rank, shuffle=True, seed=7, drop_last=True)
    return list(itertools.islice(StageSampler(sampler, start), count))


def test_stream_crosses_epochs_and_resumes_where_it_stopped():
    stream = items(6, 1, 0, 0, 15)
    assert [e for e, _ in stream] == [0] * 6 + [1] * 6 + [2] * 3
    assert sorted(i for e, i in stream if e == 1) == list(range(6))
    assert [i for _, i in stream[:6]] != [i for _, i in stream[6:12]]  # reshuffled per epoch
    assert items(6, 1, 0, 8, 7) == stream[8:]


def test_two_ranks_split_each_global_batch():
    n, batch = 8, 4  # global batch 4 = 2 per rank
    single = items(n, 1, 0, 0, 3 * batch)
    r0, r1 = items(n, 2, 0, 0, 3 * batch // 2), items(n, 2, 1, 0, 3 * batch // 2)
    for step in range(3):
        ranks = r0[2 * step:2 * step + 2] + r1[2 * step:2 * step + 2]
        assert sorted(ranks) == sorted(single[batch * step:batch * (step + 1)])


def test_batches_carry_the_epoch_to_the_dataset():
    data = Numbered(3)
    sampler = DistributedSampler(data, num_replicas=1, rank=0, shuffle=False, drop_last=True)
    batches = stage_batches(data, sampler, batch_size=2, start_clip=2, num_workers=0, seed=0)
    ids = [next(batches).frame_ids[:, 0].tolist() for _ in range(2)]
    assert ids == [[200, 1], [101, 201]]  # item 2 of epoch 0, then items 0, 1, 2 of epoch 1
    assert EpochItems(data)[(5, 1)].frame_ids.item() == 105


def test_a_pinning_loader_pins_every_tensor_of_a_batch(monkeypatch):
    """A DataLoader with ``pin_memory`` pins what has a ``pin_memory`` method; without one a Clip stayed pageable."""
    pinned = []
    monkeypatch.setattr(torch.Tensor, "pin_memory", lambda t, *args: pinned.append(t) or t.clone())
    batch = collate_clips([Numbered(2)[0], Numbered(2)[1]])
    out = pin_memory(batch)
    assert isinstance(out, Clip) and len(pinned) == 5  # images, K, labels, label_mask, frame_ids
    assert torch.equal(out.frame_ids, batch.frame_ids) and out.frame_ids is not batch.frame_ids


def test_too_few_clips_for_a_batch():
    data = Numbered(3)
    sampler = DistributedSampler(data, num_replicas=1, rank=0, drop_last=True)
    with pytest.raises(DataError, match="the training data has 3 clips, 3 per process: fewer than the 4 clips"):
        stage_batches(data, sampler, batch_size=4, start_clip=0, num_workers=0, seed=0)


def test_consecutive_stages_with_equal_frames_share_a_dataset(tiny_recipe, make_run):
    from filterkit.recipe.load import load_recipe

    run = make_run(load_recipe(tiny_recipe()))
    clip = run.dataset("train", [-5, -4, -3, -2, -1, 0], augment=True)
    val = run.dataset("val", [-5, -4, -3, -2, -1, 0], augment=False)
    assert run.dataset("train", [-5, -4, -3, -2, -1, 0], augment=True) is clip and val is not clip
    unaugmented = run.dataset("train", [-5, -4, -3, -2, -1, 0], augment=False)  # validation on the training split
    assert unaugmented is not clip and clip.augment and not unaugmented.augment
    pair = run.dataset("train", [-1, 0], augment=True)
    assert list(run.datasets) == [("train", (-1, 0), True)]  # the clips of other frames are let go
    assert run.dataset("train", [-1, 0], augment=True) is pair


@pytest.mark.parametrize(("length", "count", "expected"), [
    (10, 4, [0, 3, 6, 9]), (7, 7, list(range(7))), (3, 8, [0, 1, 2]), (200, 2, [0, 199]), (1, 5, [0]),
])
def test_evenly_spaced_indices_span_the_range(length, count, expected):
    assert evenly_spaced(length, count) == expected


def test_stage_validation_reads_clips_from_the_whole_split(monkeypatch):
    """Clips of a split come sequence by sequence: the first batches would all be of its first sequence."""
    seen = []
    monkeypatch.setattr(validation, "validate", lambda objective, batches, device: seen.extend(
        int(i) for b in batches for i in b.frame_ids[:, 0]) or {})
    validation.validate_stage(None, Numbered(200), batch_size=4, device=torch.device("cpu"))
    assert len(seen) == validation.VALIDATION_BATCHES * 4
    assert seen[0] == 0 and seen[-1] == 199 * 100
    assert seen == sorted(seen) and max(b - a for a, b in itertools.pairwise(seen)) <= 14 * 100
