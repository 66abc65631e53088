"""The cityscapes dataset on a tiny fake tree in the official layout."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from filterkit.data.augment import AugmentArgs
from filterkit.data.cityscapes import CityscapesArgs, CityscapesSequences
from filterkit.data.calibration import intrinsics_matrix
from filterkit.data.labels import CLASS_NAMES, LABEL_ID_TO_TRAIN_ID, PALETTE, label_ids_to_train_ids
from filterkit.data.sample import collate_clips
from filterkit.errors import DataError

H, W = 32, 64  # the files downsampled 32 times: the camera files hold the intrinsics of 1024x2048 pixels
FX, FY, U0, V0 = 60.0, 62.0, 30.0, 14.0  # in pixels of the 32x64 frames
SCALE = 32
LABEL_IDS = (7, 26, 0, 33, 24, 4, 11, 29)  # road, car, unlabeled, bicycle, person, static, building, caravan
TRAIN_IDS = (0, 13, 255, 18, 11, 255, 2, 255)
SNIPPETS = (("aachen", 0, 19), ("aachen", 1, 19), ("frankfurt", 0, 294))


def write_png(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), array)


def frame_image(frame: int) -> np.ndarray:
    """BGR image whose red channel is the frame number (mod 256) and green channel the column."""
    image = np.zeros((H, W, 3), np.uint8)
    image[..., 2] = frame % 256
    image[..., 1] = np.arange(W, dtype=np.uint8)[None] * 4
    return image


def label_id_image() -> np.ndarray:
    return np.repeat(np.array(LABEL_IDS, np.uint8), W // len(LABEL_IDS))[None].repeat(H, 0)


def make_tree(root: Path, split: str = "train", labels: str = "trainIds", frames: range | None = None,
              snippets=SNIPPETS) -> Path:
    """Writes snippets in the official layout; ``labels``: ``trainIds`` (both files), ``labelIds`` or ``none``."""
    for city, seq, annotated in snippets:
        for frame in frames if frames is not None else range(annotated - 19, annotated + 11):
            write_png(root / "leftImg8bit_sequence" / split / city / f"{city}_{seq:06d}_{frame:06d}_leftImg8bit.png",
                      frame_image(frame))
        stem = f"{city}_{seq:06d}_{annotated:06d}"
        camera = root / "camera" / split / city / f"{stem}_camera.json"
        camera.parent.mkdir(parents=True, exist_ok=True)
        camera.write_text(json.dumps({
            "extrinsic": {"baseline": 0.209313, "pitch": 0.038, "roll": 0.0, "x": 1.7, "y": 0.1, "yaw": -0.0195,
                          "z": 1.22},
            "intrinsic": {"fx": FX * SCALE, "fy": FY * SCALE, "u0": (U0 + 0.5) * SCALE - 0.5,
                          "v0": (V0 + 0.5) * SCALE - 0.5},
        }))
        gt = root / "gtFine" / split / city
        if labels in ("trainIds", "labelIds"):
            write_png(gt / f"{stem}_gtFine_labelIds.png", label_id_image())
        if labels == "trainIds":  # a constant, to tell which file was read
            write_png(gt / f"{stem}_gtFine_labelTrainIds.png", np.full((H, W), 5, np.uint8))
    return root


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    return make_tree(tmp_path_factory.mktemp("cityscapes"))


def dataset(root: Path, offsets, split: str = "train", augment: bool = False, seed: int = 0, **args):
    return CityscapesSequences(CityscapesArgs(root=root, **args), split=split, offsets=offsets, seed=seed,
                               augment=augment)


def test_label_table_is_the_official_one():
    assert len(CLASS_NAMES) == len(PALETTE) == 19
    assert sorted(LABEL_ID_TO_TRAIN_ID.values()) == list(range(19))
    converted = label_ids_to_train_ids(torch.arange(256))
    assert converted.tolist()[:34] == [
        255, 255, 255, 255, 255, 255, 255, 0, 1, 255, 255, 2, 3, 4, 255, 255, 255,
        5, 255, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 255, 255, 16, 17, 18,
    ]
    assert (converted[34:] == 255).all()
    assert CLASS_NAMES[13] == "car" and PALETTE[13] == (0, 0, 142) and PALETTE[0] == (128, 64, 128)


def test_triplets_around_the_annotated_frame(tree):
    data = dataset(tree, (-2, 0, 2), labels="labelIds")
    assert len(data) == 3
    clip = data[2]
    assert clip.sequence == "frankfurt_000000_000294"
    assert clip.frame_ids.tolist() == [292, 294, 296]
    torch.testing.assert_close(clip.images[:, 0, 0, 0] * 255, torch.tensor([292.0, 294, 296]) % 256)
    torch.testing.assert_close(clip.K, intrinsics_matrix(FX, FY, U0, V0))
    assert clip.label_mask.tolist() == [False, True, False]
    assert (clip.labels[[0, 2]] == 255).all()
    assert clip.labels[1, 0, :: W // len(LABEL_IDS)].tolist() == list(TRAIN_IDS)
    assert clip.images.shape == (3, 3, H, W) and clip.labels.dtype == torch.int64


@pytest.mark.parametrize(("offsets", "anchors", "per_snippet", "first_frames"), [
    ((-5, -4, -3, -2, -1, 0), "annotated", 1, [14]),
    ((-5, -4, -3, -2, -1, 0), "containing", 6, [14, 15, 16, 17, 18, 19]),
    ((0, 1), "containing", 2, [18, 19]),
    ((0, 1), "all", 29, list(range(29))),
    ((-1, 0, 1), "all", 28, list(range(28))),
])
def test_anchor_modes(tree, offsets, anchors, per_snippet, first_frames):
    data = dataset(tree, offsets, anchors=anchors)
    assert len(data) == per_snippet * len(SNIPPETS)
    assert [data[i].frame_ids[0].item() for i in range(per_snippet)] == first_frames
    for i in range(per_snippet):
        clip = data[i]
        assert clip.label_mask.tolist() == [f == 19 for f in clip.frame_ids.tolist()]


def test_train_ids_are_preferred_and_label_ids_are_the_fallback(tmp_path, tree):
    assert (dataset(tree, (0,))[0].labels == 5).all()
    assert dataset(tree, (0,), labels="labelIds")[0].labels[0, 0, :: W // 8].tolist() == list(TRAIN_IDS)
    only_ids = make_tree(tmp_path, labels="labelIds", snippets=SNIPPETS[:1])
    assert dataset(only_ids, (0,))[0].labels[0, 0, :: W // 8].tolist() == list(TRAIN_IDS)


def test_full_size_labels_beside_downsampled_frames_are_downsampled_at_pixel_centres(tmp_path):
    root = make_tree(tmp_path, snippets=SNIPPETS[:1])
    label = root / "gtFine/train/aachen/aachen_000000_000019_gtFine_labelTrainIds.png"
    full = np.full((H * SCALE, W * SCALE), 255, np.uint8)  # the official gtFine at 1024x2048
    full[SCALE // 2 :: SCALE, SCALE // 2 :: SCALE] = 7  # the centre pixel of each 32x32 block is a sign
    write_png(label, full)
    labels = dataset(root, (0,))[0].labels[0]
    assert labels.shape == (H, W) and (labels == 7).all()
    write_png(label, np.zeros((H * 2, W * 2), np.uint8))  # neither the frames' size nor the camera's
    with pytest.raises(DataError, match=rf"label image of size \({2 * H}, {2 * W}\) for frames of size \({H}, {W}\)"):
        dataset(root, (0,))[0]


def test_macos_copies_of_files_are_no_snippets(tmp_path):
    root = make_tree(tmp_path, snippets=SNIPPETS[:1])
    camera = root / "camera/train/aachen"
    (camera / "._aachen_000000_000019_camera.json").write_bytes(b"\x00\x05\x16\x07")  # an AppleDouble fork
    (root / "camera/train/__MACOSX").mkdir()
    (root / "camera/train/__MACOSX/aachen_000001_000019_camera.json").write_text("{}")
    assert len(dataset(root, (0,))) == 1


def test_labels_none_needs_no_gtfine(tmp_path):
    root = make_tree(tmp_path, labels="none", snippets=SNIPPETS[:1])
    clip = dataset(root, (0, 1), labels="none")[0]
    assert not clip.label_mask.any() and (clip.labels == 255).all()
    with pytest.raises(DataError, match="missing annotation .*labelTrainIds.png.*labelIds.png"):
        dataset(root, (0, 1))


def test_hood_crop_resize_and_flip_give_the_right_intrinsics(tree):
    plain = dataset(tree, (0, 1), hood_crop=4, size=(14, 32))[0]
    assert plain.images.shape == (2, 3, 14, 32)
    # 28 rows after the hood crop -> 14 and 64 columns -> 32: fx' = fx / 2, cx' = (cx + 0.5) / 2 - 0.5
    torch.testing.assert_close(plain.K, intrinsics_matrix(30.0, 31.0, 14.75, 6.75))
    flip_only = AugmentArgs(hflip=True, color_jitter=None)
    seen = set()
    for seed in range(6):
        clip = dataset(tree, (0, 1), hood_crop=4, size=(14, 32), augment=True, seed=seed,
                       augmentation=flip_only)[0]
        flipped = bool(clip.images[0, 1, 0, 0] > clip.images[0, 1, 0, -1])  # green grows with the column
        expected = intrinsics_matrix(30.0, 31.0, 32 - 1 - 14.75 if flipped else 14.75, 6.75)
        torch.testing.assert_close(clip.K, expected)
        seen.add(flipped)
    assert seen == {False, True}


def test_augmentation_is_deterministic_per_seed_epoch_and_index(tree):
    args = {"size": (16, 32), "augmentation": AugmentArgs(crop_scale=(0.5, 1.0))}
    a, b = dataset(tree, (0, 1), augment=True, **args), dataset(tree, (0, 1), augment=True, **args)
    torch.testing.assert_close(a[1].images, b[1].images)
    torch.testing.assert_close(a[1].K, b[1].K)
    b.set_epoch(1)
    assert not torch.equal(a[1].K, b[1].K) or not torch.equal(a[1].images, b[1].images)


def test_dataloader_collates_clips_identically_with_workers(tree):
    data = dataset(tree, (-1, 0, 1), augment=True, size=(16, 32), augmentation=AugmentArgs(crop_scale=(0.5, 1.0)))

    def batches(workers):
        loader = torch.utils.data.DataLoader(data, batch_size=2, collate_fn=collate_clips, num_workers=workers)
        return list(loader)

    serial, parallel = batches(0), batches(2)
    assert serial[0].images.shape == (2, 3, 3, 16, 32) and serial[0].K.shape == (2, 3, 3)
    assert serial[0].sequence == ["aachen_000000_000019", "aachen_000001_000019"]
    for x, y in zip(serial, parallel):
        torch.testing.assert_close(x.images, y.images)
        torch.testing.assert_close(x.K, y.K)


def test_missing_camera_file_names_the_path(tmp_path):
    root = make_tree(tmp_path, snippets=SNIPPETS[:1])
    camera = root / "camera/train/aachen/aachen_000000_000019_camera.json"
    camera.unlink()
    with pytest.raises(DataError, match=f"missing camera file .*{re.escape(str(camera))}"):
        dataset(root, (0, 1))


@pytest.mark.parametrize("labels", ["none", "trainIds"])
def test_frames_of_a_snippet_whose_camera_file_is_missing_are_not_left_out_silently(tmp_path, labels):
    root = make_tree(tmp_path, labels=labels, snippets=SNIPPETS[:2])
    city, seq, annotated = SNIPPETS[1]
    (root / f"camera/train/{city}/{city}_{seq:06d}_{annotated:06d}_camera.json").unlink()
    if labels != "none":  # with its annotation, the snippet is found and its camera file named
        for label in (root / f"gtFine/train/{city}").glob(f"{city}_{seq:06d}_{annotated:06d}_*"):
            label.unlink()
    first = root / f"leftImg8bit_sequence/train/{city}/{city}_{seq:06d}_{annotated - 19:06d}_leftImg8bit.png"
    looked = "its camera file" if labels == "none" else "its camera file or its annotation"
    with pytest.raises(DataError, match=rf"^frame {re.escape(str(first))} belongs to no snippet of split 'train': "
                                        rf"{looked} is missing \(.*/camera/train/{city}/{city}_{seq:06d}_"
                                        r"<annotated frame>_camera.json\)$"):
        dataset(root, (0,), labels=labels)


def test_missing_frame_names_the_path(tmp_path):
    root = make_tree(tmp_path, snippets=SNIPPETS[:1])
    frame = root / "leftImg8bit_sequence/train/aachen/aachen_000000_000018_leftImg8bit.png"
    frame.unlink()
    assert len(dataset(root, (0, 1))) == 1  # frames 19 and 20 are there
    with pytest.raises(DataError, match=f"missing frame {re.escape(str(frame))}"):
        dataset(root, (-1, 0))


def test_every_missing_file_of_a_split_is_listed_at_once(tmp_path):
    root = make_tree(tmp_path)
    frame = root / "leftImg8bit_sequence/train/aachen/aachen_000000_000018_leftImg8bit.png"
    camera = root / "camera/train/aachen/aachen_000001_000019_camera.json"
    label = root / "gtFine/train/frankfurt/frankfurt_000000_000294_gtFine_labelTrainIds.png"
    for path in (frame, camera, label, label.with_name(label.name.replace("TrainIds", "Ids"))):
        path.unlink()
    with pytest.raises(DataError, match=rf"^3 problems with the files of split 'train':\n  missing frame "
                                        rf"{re.escape(str(frame))}: .*\n  missing camera file of snippet "
                                        rf"aachen_000001_000019: {re.escape(str(camera))}\n  missing annotation of "
                                        rf"snippet frankfurt_000000_000294 .*{re.escape(str(label))} or .*$"):
        dataset(root, (-1, 0))


def test_a_split_without_its_frames_package_says_so_once(tmp_path):
    root = make_tree(tmp_path, snippets=SNIPPETS[:1])
    shutil.rmtree(root / "leftImg8bit_sequence")
    with pytest.raises(DataError, match=rf"^no frames of split 'train': {re.escape(str(root))}/leftImg8bit_sequence/"
                                        r"train does not exist \(the package leftImg8bit_sequence_trainvaltest "):
        dataset(root, (0,))


@pytest.mark.parametrize("package", ["camera", "gtFine"])
def test_a_city_folder_named_otherwise_than_its_files_says_so(tmp_path, package):
    root = make_tree(tmp_path, snippets=SNIPPETS[:1])
    (root / package / "train" / "aachen").rename(root / package / "train" / "Aachen")
    with pytest.raises(DataError, match=rf"{package}/train/Aachen/aachen_000000_000019_\w+.(json|png): a file of "
                                        rf"the city 'aachen' in the folder 'Aachen'; .*\({package}/train/aachen/\): "
                                        r"rename the folder"):
        dataset(root, (0,))
    (root / package / "train" / "Aachen").rename(root / package / "train" / "aachen")
    frames = root / "leftImg8bit_sequence" / "train"
    (frames / "aachen").rename(frames / "Aachen")
    with pytest.raises(DataError, match=rf"has 0 of its 30 frames on disk, .*; there is no folder "
                                        rf"{re.escape(str(frames / 'aachen'))}$"):
        dataset(root, (0,))


def test_snippet_shorter_than_the_clip_names_the_path(tmp_path):
    root = make_tree(tmp_path, frames=range(16, 24), snippets=SNIPPETS[:1])
    first_missing = root / "leftImg8bit_sequence/train/aachen/aachen_000000_000014_leftImg8bit.png"
    message = f"missing frame {re.escape(str(first_missing))}: .* has 8 of its 30 frames on disk"
    with pytest.raises(DataError, match=message):
        dataset(root, range(-5, 1))


def test_clip_longer_than_a_snippet_names_the_path(tree):
    first_frame = "aachen_000000_000000_leftImg8bit.png"
    with pytest.raises(DataError, match=f"does not fit in snippet aachen_000000_000019, .*: .*{first_frame}"):
        dataset(tree, range(12))


def test_corrupt_png_names_the_path(tmp_path):
    root = make_tree(tmp_path, snippets=SNIPPETS[:1])
    frame = root / "leftImg8bit_sequence/train/aachen/aachen_000000_000020_leftImg8bit.png"
    frame.write_bytes(frame.read_bytes()[:40])
    data = dataset(root, (0, 1))
    with pytest.raises(DataError, match=f"cannot decode image .*{re.escape(str(frame))}"):
        data[0]


def test_empty_split_names_what_was_looked_for(tree):
    with pytest.raises(DataError, match="no Cityscapes snippets of split 'val'.*camera/val"):
        dataset(tree, (0,), split="val")


def test_a_root_that_is_not_the_unzipped_packages_folder_says_so(tree, tmp_path):
    with pytest.raises(DataError, match=r"camera/val/\*/\*_camera.json and .*\*_gtFine_label\*Ids.png$"):
        dataset(tree, (0,), split="val")  # the right root, a split not there: nothing more to say
    with pytest.raises(DataError, match=rf"\(data.dataset.args.root: no folder at {tmp_path / 'nowhere'}\)$"):
        dataset(tmp_path / "nowhere", (0,))
    with pytest.raises(DataError, match=rf"\(data.dataset.args.root {tree / 'leftImg8bit_sequence'} holds no "
                                        r"leftImg8bit_sequence/, camera/, gtFine/: the root is the folder the "
                                        "packages leftImg8bit_sequence_trainvaltest"):
        dataset(tree / "leftImg8bit_sequence", (0,))  # a level too deep
