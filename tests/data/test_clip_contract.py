"""What a dataset plugin returns and how it is built are checked, and the errors name the plugin or the field."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import pytest
import torch

from filterkit.data.labels import check_class_ids
from filterkit.data.sample import check_clip, collate_clips
from filterkit.data.synthetic.dataset import SyntheticArgs, SyntheticDataset
from filterkit.errors import DataError, PluginLoadError
from filterkit.train import data as train_data


@pytest.fixture(scope="module")
def clip():
    args = SyntheticArgs(size=(32, 64), frames_per_sequence=6, sequences={"train": 0, "val": 1, "test": 0})
    return SyntheticDataset(args, split="val", offsets=[-1, 0, 1])[0]


def test_a_clip_as_documented_passes_and_each_broken_field_is_named(clip):
    assert check_clip(clip) is clip
    assert check_clip(replace(clip, depth=None, flow=None)) is not None  # optional ground truth may be missing
    cases = [
        (replace(clip, labels=clip.labels.float()),
         r"Clip.labels of sequence '1000000' is a torch.float32 tensor of shape \(3, 32, 64\), expected a "
         r"torch.int64 tensor of shape \(T, H, W\) = \(3, 32, 64\)"),
        (replace(clip, label_mask=clip.label_mask[:2]), r"Clip.label_mask .* of shape \(2,\), expected .* \(3,\)"),
        (replace(clip, images=clip.images.permute(0, 2, 3, 1)),
         r"Clip.images .* of shape \(3, 32, 64, 3\), expected a torch.float32 tensor of shape \(T, 3, H, W\)"),
        (replace(clip, images=(clip.images * 255).byte()), r"Clip.images .* is a torch.uint8 tensor"),
        (replace(clip, K=clip.K[:2]), r"Clip.K .* of shape \(2, 3\), expected .* \(3, 3\)"),
        (replace(clip, moving=clip.moving.float()), r"Clip.moving .* torch.float32 .* expected a torch.bool"),
        (replace(clip, poses=clip.poses.tolist()), r"Clip.poses of sequence '1000000' is a list, expected"),
        (replace(clip, images=clip.images * 255), r"Clip.images of sequence '1000000' hold values in \[\d+(\.\d+)?, "
                                                  r"2\d\d(\.\d+)?\], expected finite values in \[0, 1\] \(images "
                                                  r"in \[0, 255\] are divided by 255\)"),
        (replace(clip, images=clip.images.clone().index_fill_(2, torch.tensor([3]), float("nan"))),
         r"Clip.images .* hold values in \[nan, nan\], expected finite values"),
        (replace(clip, images=clip.images.clone().index_fill_(3, torch.tensor([0]), -0.002)),
         r"Clip.images .* hold values in \[-0.002"),
    ]
    for broken, match in cases:
        with pytest.raises(DataError, match=match):
            check_clip(broken)
        with pytest.raises(DataError, match=match):  # what a DataLoader batches
            collate_clips([clip, broken])
    assert check_clip(replace(clip, images=(clip.images + 9e-4).clamp(max=1.0009)))  # a resize's overshoot
    with pytest.raises(DataError, match=r"a dataset item is a tuple, expected a filterkit.data.sample.Clip"):
        collate_clips([(clip.images, clip.K)])


def test_a_dataset_plugin_that_cannot_be_built_is_named(monkeypatch):
    class NoSeed:
        def __init__(self, args, *, split, offsets):
            pass

    class Missing:
        def __init__(self, args, *, split, offsets, seed=0):
            raise FileNotFoundError("/data/acme/index.json")

    spec = SimpleNamespace(dataset=SimpleNamespace(name="acme", args=None))
    monkeypatch.setattr(train_data, "get", lambda group, name: NoSeed)
    with pytest.raises(PluginLoadError, match=r"data.dataset: plugin 'acme' of group 'filterkit.datasets': its "
                                              r"constructor must take \(args, \*, split, offsets, seed\[, augment\]\) "
                                              r"\(docs/plugins.md\): got an unexpected keyword argument 'seed'"):
        train_data.build_dataset(spec, "train", [0], 0, augment=True)
    class Endless(torch.utils.data.IterableDataset):  # a stream: no length to sample from
        def __init__(self, args, *, split, offsets, seed=0):
            super().__init__()

        def __iter__(self):
            yield from ()

    monkeypatch.setattr(train_data, "get", lambda group, name: Endless)
    with pytest.raises(PluginLoadError, match=r"data.dataset: plugin 'acme' of group 'filterkit.datasets' built an? "
                                              r"Endless without a length \(.*\): a dataset is a map-style torch "
                                              r"Dataset with __len__ and __getitem__"):
        train_data.build_dataset(spec, "train", [0], 0, augment=True)
    monkeypatch.setattr(train_data, "get", lambda group, name: Missing)
    with pytest.raises(DataError, match=r"data.dataset: plugin 'acme' of group 'filterkit.datasets' cannot be built "
                                        r"for split 'val': FileNotFoundError: /data/acme/index.json"):
        train_data.build_dataset(spec, "val", [0], 0, augment=False)


def test_class_ids_outside_the_models_classes_are_named():
    labels = torch.tensor([[[0, 4, 255], [5, 6, 6]]])
    assert check_class_ids(labels, 7, "seq") is labels
    with pytest.raises(DataError, match=r"the labels of \['a', 'b'\] hold class ids \[5, 6\], outside the \[0, 5\) "
                                        r"of model.num_classes \(255 is ignored\)"):
        check_class_ids(labels, 5, ["a", "b"])
    with pytest.raises(DataError, match=r"class ids \[-1\]"):
        check_class_ids(torch.tensor([-1, 0]), 5, "seq")


def test_a_clip_that_cannot_be_read_is_named_by_its_index():
    class Broken(torch.utils.data.Dataset):
        def __len__(self):
            return 4

        def __getitem__(self, index):
            raise DataError(f"cannot decode image /data/acme/{index}.png")

    with pytest.raises(DataError, match=r"^clip 3: cannot decode image /data/acme/3.png$"):
        train_data.EpochItems(Broken())[(0, 3)]
