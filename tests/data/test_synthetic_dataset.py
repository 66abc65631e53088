"""The ``synthetic`` dataset: items, determinism, splits, caching, the on-disk format and its errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pydantic
import pytest
import torch

from filterkit.data.sample import collate_clips
from filterkit.data.synthetic import SPLIT_SEEDS, SyntheticArgs, SyntheticDataset, cityscapes_intrinsics, write_dataset
from filterkit.data.synthetic.dataset import CACHE
from filterkit.data.synthetic.disk import README
from filterkit.errors import DataError
from filterkit.geometry import rigid_flow, scale_intrinsics
from filterkit.metrics import relative_poses

TINY = dict(size=(32, 64), sequences={"train": 2, "val": 1, "test": 1}, frames_per_sequence=5)
FIELDS = ("images", "K", "labels", "label_mask", "frame_ids", "depth", "poses", "flow", "residual_flow", "moving")


def same_clip(a, b) -> bool:
    return a.sequence == b.sequence and all(torch.equal(getattr(a, f), getattr(b, f)) for f in FIELDS)


def test_every_valid_anchor_is_an_item_with_all_ground_truth():
    dataset = SyntheticDataset(SyntheticArgs(**TINY), split="train", offsets=[-1, 0, 1])
    assert len(dataset) == 2 * (5 - 2)
    clip = dataset[0]
    assert clip.frame_ids.tolist() == [0, 1, 2] and clip.sequence == "0000000"
    assert dataset[len(dataset) - 1].frame_ids.tolist() == [2, 3, 4]
    assert clip.images.shape == (3, 3, 32, 64) and clip.images.dtype == torch.float32
    assert 0.0 <= clip.images.min() and clip.images.max() <= 1.0
    assert clip.labels.shape == (3, 32, 64) and clip.labels.dtype == torch.int64
    assert set(clip.labels.unique().tolist()) <= set(range(19))
    assert clip.label_mask.all() and clip.label_mask.shape == (3,)
    assert clip.depth.shape == (3, 1, 32, 64) and (clip.depth > 0).all()
    assert clip.poses.shape == (3, 4, 4)
    assert torch.allclose(clip.poses[:, :3, :3] @ clip.poses[:, :3, :3].transpose(1, 2), torch.eye(3), atol=1e-5)
    assert clip.flow.shape == clip.residual_flow.shape == (3, 2, 32, 64)
    assert clip.moving.shape == (3, 1, 32, 64) and clip.moving.dtype == torch.bool
    assert (clip.residual_flow.abs().sum(1, keepdim=True)[~clip.moving] == 0).all()
    batch = collate_clips([dataset[0], dataset[1]])
    assert batch.images.shape == (2, 3, 3, 32, 64) and batch.flow.shape == (2, 3, 2, 32, 64)


def test_default_camera_is_the_scaled_cityscapes_camera():
    full = torch.tensor([[[2262.52, 0.0, 1096.98], [0.0, 2265.30, 513.137], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    assert np.allclose(cityscapes_intrinsics((1024, 2048)), full[0].numpy())
    scaled = scale_intrinsics(full, 1 / 8, 1 / 8)[0].numpy()
    assert np.allclose(SyntheticArgs(size=(128, 256)).intrinsics(), scaled)
    assert np.allclose(scaled[:2].ravel()[[0, 2, 4, 5]], [282.815, 136.685, 283.1625, 63.7046], atol=1e-3)
    K = SyntheticArgs(size=(128, 256), fx=200.0, cy=60.0).intrinsics()
    assert K[0, 0] == 200.0 and K[1, 2] == 60.0 and K[1, 1] == pytest.approx(283.1625)


def test_a_seed_always_gives_the_same_clips_and_cache_changes_nothing():
    offsets = [0, 1]
    cached = SyntheticDataset(SyntheticArgs(**TINY), split="train", offsets=offsets)
    again = SyntheticDataset(SyntheticArgs(**TINY), split="train", offsets=offsets, seed=5)
    uncached = SyntheticDataset(SyntheticArgs(**TINY, cache=False), split="train", offsets=offsets)
    for i in (0, 5):
        assert same_clip(cached[i], again[i]) and same_clip(cached[i], uncached[i])
    assert cached.sequences[0].key in CACHE  # rendered once, shared by every dataset of the process
    entries = len(CACHE)
    SyntheticDataset(SyntheticArgs(**TINY), split="train", offsets=[-1, 0, 1])[3]
    assert len(CACHE) == entries
    other = SyntheticDataset(SyntheticArgs(**{**TINY, "seed": 1}), split="train", offsets=offsets)
    assert other[0].sequence == "0000001" and not torch.equal(other[0].images, cached[0].images)
    assert same_clip(other[0], cached[4])  # sequence 1 of seed 0 is sequence 0 of seed 1


def test_mirrored_training_clips_keep_the_geometry_and_turn_the_other_way():
    args = SyntheticArgs(**TINY, augmentation={"hflip": True, "color_jitter": None})
    plain = SyntheticDataset(args, split="train", offsets=[0, 1])
    augmented = SyntheticDataset(args, split="train", offsets=[0, 1], seed=3, augment=True)
    mirrored = 0
    for epoch in range(4):
        augmented.set_epoch(epoch)
        clip, reference = augmented[2], plain[2]
        assert same_clip(clip, augmented[2])  # a function of (seed, epoch, item)
        if same_clip(clip, reference):
            continue
        mirrored += 1
        assert torch.equal(clip.images, reference.images.flip(-1))
        assert float(clip.K[0, 2]) == pytest.approx(64 - 1 - float(reference.K[0, 2]))
        T, T_ref = relative_poses(clip.poses[None])[0, 0], relative_poses(reference.poses[None])[0, 0]
        mirror = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))
        assert torch.allclose(T, mirror @ T_ref @ mirror, atol=1e-6)  # yaw, roll and sideways motion change sign
        rigid = rigid_flow(clip.depth[:1], T[None], clip.K[None])[0]
        static = ~clip.moving[0, 0]
        assert (rigid - clip.flow[0]).abs()[:, static].max() < 1e-3  # pixels: mirrored flow is the mirrored rigid flow
    assert 0 < mirrored < 4  # measured 2 of 4 epochs
    assert same_clip(SyntheticDataset(args, split="train", offsets=[0, 1], augment=False)[2], plain[2])


def test_splits_draw_from_disjoint_seed_ranges():
    names = {split: {SyntheticDataset(SyntheticArgs(**TINY), split=split, offsets=[0]).sequences[i].name
                     for i in range(TINY["sequences"][split])} for split in SPLIT_SEEDS}
    assert names == {"train": {"0000000", "0000001"}, "val": {"1000000"}, "test": {"2000000"}}
    with pytest.raises(pydantic.ValidationError, match="seed \\+ sequences"):
        SyntheticArgs(seed=999_999, sequences={"train": 2})


def test_written_dataset_reads_back_equal_to_the_rendered_one(tmp_path):
    rate = write_dataset(tmp_path, sequences=1, frames=3, size=(32, 64), seed=SPLIT_SEEDS["val"])
    assert rate > 0
    assert (tmp_path / "README.txt").read_text() == README
    folder = tmp_path / "1000000"
    for kind, ext in (("rgb", "png"), ("semantic", "png"), ("instance", "png"), ("moving", "png"), ("depth", "npy"),
                      ("flow", "npy"), ("residual_flow", "npy")):
        assert sorted(p.name for p in (folder / kind).iterdir()) == [f"00000{t}.{ext}" for t in range(3)]
    assert cv2.imread(str(folder / "instance" / "000000.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16
    assert np.load(folder / "flow" / "000002.npy").shape == (32, 64, 2)
    camera = json.loads((folder / "camera.json").read_text())
    assert np.array(camera["K"]).shape == (3, 3) and np.array(camera["poses"]).shape == (3, 4, 4)
    args = dict(size=(32, 64), sequences={"val": 1}, frames_per_sequence=3)
    on_disk = SyntheticDataset(SyntheticArgs(root=tmp_path, **args), split="val", offsets=[0, 1])
    rendered = SyntheticDataset(SyntheticArgs(**args), split="val", offsets=[0, 1])
    assert len(on_disk) == len(rendered) == 2
    for i in range(2):
        a, b = on_disk[i], rendered[i]
        assert torch.allclose(a.poses, b.poses) and torch.allclose(a.K, b.K)
        a.poses, a.K = b.poses, b.K
        assert same_clip(a, b)
    with pytest.raises(DataError, match="no sequence of the train split"):
        SyntheticDataset(SyntheticArgs(root=tmp_path, **args), split="train", offsets=[0])


def test_unreadable_files_are_errors_that_name_them(tmp_path):
    write_dataset(tmp_path, sequences=1, frames=2, size=(32, 64), seed=0)
    args = SyntheticArgs(root=tmp_path, size=(32, 64), cache=False)
    dataset = SyntheticDataset(args, split="train", offsets=[0])
    corrupt = tmp_path / "0000000" / "rgb" / "000001.png"
    corrupt.write_bytes(b"not a png")
    dataset[0]
    with pytest.raises(DataError, match=f"cannot decode rgb image .*: {corrupt}"):
        dataset[1]
    (tmp_path / "0000000" / "depth" / "000000.npy").write_bytes(b"")  # what a full disk leaves
    with pytest.raises(DataError, match="depth/000000.npy: missing or not a readable .npy file"):
        dataset[0]
    (tmp_path / "0000000" / "depth" / "000000.npy").unlink()
    with pytest.raises(DataError, match="depth/000000.npy"):
        dataset[0]
    with pytest.raises(DataError, match="expected uint8 of shape \\(16, 64, 3\\)"):
        SyntheticDataset(SyntheticArgs(root=tmp_path, size=(16, 64)), split="train", offsets=[0])[0]
    camera = tmp_path / "0000000" / "camera.json"
    K, poses = json.loads(camera.read_text())["K"], json.loads(camera.read_text())["poses"]
    camera.write_text(json.dumps({"K": [[-K[0][0], 0, K[0][2]], K[1], K[2]], "poses": poses}))
    with pytest.raises(DataError, match="fx, fy > 0 .*camera.json"):
        SyntheticDataset(args, split="train", offsets=[0])
    camera.write_text("{")
    with pytest.raises(DataError, match="camera file is not valid JSON .*camera.json"):
        SyntheticDataset(args, split="train", offsets=[0])
    camera.write_text("{}")
    with pytest.raises(DataError, match="camera.json: cannot read the camera"):
        SyntheticDataset(args, split="train", offsets=[0])


def test_synth_refuses_what_no_split_or_stage_can_use(tmp_path):
    for bad, match in (({"sequences": 0}, "sequences: expected at least 1, got 0"),
                       ({"frames": 1}, "frames: expected at least 2 frames per sequence, got 1"),
                       ({"seed": -5}, r"seed: the seeds -5 \.\. -4 must lie in \[0, 3000000\)"),
                       ({"seed": 2_999_999}, r"seed: the seeds 2999999 \.\. 3000000 must lie")):
        with pytest.raises(ValueError, match=match):
            write_dataset(tmp_path, **{"sequences": 2, "frames": 2, "size": (32, 64), "seed": 0, **bad})
    assert not any(tmp_path.iterdir())  # refused before anything is written
    write_dataset(tmp_path, sequences=2, frames=3, size=(32, 64), seed=0)
    with pytest.raises(ValueError, match=r"out: .* already holds the sequence folder\(s\) 0000001 of these seeds: "
                                         r"remove them, or write to another --out or from another --seed"):
        write_dataset(tmp_path, sequences=1, frames=2, size=(32, 64), seed=1)
    assert len(list((tmp_path / "0000001" / "rgb").iterdir())) == 3  # the earlier scene as it was
    write_dataset(tmp_path, sequences=1, frames=2, size=(32, 64), seed=2)  # other seeds beside them


def test_bad_arguments_say_what_was_expected():
    with pytest.raises(DataError, match="split: the synthetic scenes have the splits"):
        SyntheticDataset(SyntheticArgs(**TINY), split="training", offsets=[0])
    with pytest.raises(DataError, match="span more frames than the train sequences have"):
        SyntheticDataset(SyntheticArgs(**TINY), split="train", offsets=list(range(6)))
    with pytest.raises(pydantic.ValidationError, match="extra"):
        SyntheticArgs(frames=4)
    with pytest.raises(DataError, match=r"data.dataset.args.root: no folder at /nonexistent/synthetic$"):
        SyntheticDataset(SyntheticArgs(root="/nonexistent/synthetic"), split="train", offsets=[0])
