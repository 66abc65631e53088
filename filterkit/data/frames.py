"""A user's own video: a folder of frames or a video file (dataset plugin ``frames``).

This is what ``filterkit infer`` and self-supervised fine-tuning on one's own footage read. The frames are a folder
of images (``.png``, ``.jpg``, ... in natural order: ``frame_2`` before ``frame_10``) or any video file OpenCV
decodes. The intrinsics, in pixels of the frames as stored, come from the recipe (``intrinsics: [fx, fy, cx, cy]``),
from a camera JSON file (Cityscapes' or filterkit's layout, :func:`~filterkit.data.calibration.read_camera_json`),
from a KITTI ``calib_cam_to_cam.txt`` (:func:`~filterkit.data.calibration.read_kitti_intrinsics`), or by default from a
``camera.json`` inside the frames folder or the folder above it (the layout ``filterkit synth`` writes:
``<sequence>/rgb/`` beside ``<sequence>/camera.json``), or beside a video file. Labels are optional: a folder of
8-bit PNGs named like the frames (``labels/<frame stem>.png``; for a video ``labels/<frame index:06d>.png``); frames
without one are unlabelled (all 255, ``label_mask`` False).

Every anchor from which all ``offsets`` fall inside the video is an item, every ``anchor_stride``-th of them;
``frame_ids`` are positions in the video (0 = first frame). The frames are one sequence whatever the ``split``.
"""

from __future__ import annotations

import functools
import re
import warnings
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import torch
from PIL import Image
from pydantic import Field, PositiveInt, model_validator

from filterkit.data.augment import AugmentArgs, item_generator, prepare_clip
from filterkit.data.calibration import (
    check_intrinsics,
    check_principal_point,
    intrinsics_matrix,
    read_camera_json,
    read_kitti_intrinsics,
)
from filterkit.data.io import path_text, read_images, read_train_ids
from filterkit.data.video import VideoFile
from filterkit.data.labels import IGNORE_INDEX
from filterkit.data.recorded import RecordedClips
from filterkit.data.sample import Clip
from filterkit.errors import DataError
from filterkit.registry import PluginArgs

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


class FramesArgs(PluginArgs):
    """Arguments of the ``frames`` dataset.

    Attributes:
        path: folder of frames or video file.
        intrinsics: ``(fx, fy, cx, cy)`` in pixels of the stored frames.
        camera_json: camera JSON file with the intrinsics (instead of ``intrinsics``).
        kitti_calib: KITTI ``calib_cam_to_cam.txt`` (instead of ``intrinsics``); its ``P_rect_0{kitti_camera}``.
        kitti_camera: KITTI camera index (2: left colour camera, ``image_02``).
        labels: folder of label PNGs, or None.
        label_format: ``trainIds`` (stored as train ids) or ``labelIds`` (Cityscapes label ids, converted).
        size: ``(H, W)`` of the clips after the hood crop and resizing, or None for the file size.
        hood_crop: bottom rows of the stored frames to drop (the ego-vehicle's hood), before resizing.
        anchor_stride: keep every n-th anchor (``len(offsets)`` gives non-overlapping clips).
        augmentation: what training augmentation does (used when built with ``augment=True``).
    """

    path: Path
    intrinsics: tuple[float, float, float, float] | None = None
    camera_json: Path | None = None
    kitti_calib: Path | None = None
    kitti_camera: int = Field(2, ge=0, le=3)
    labels: Path | None = None
    label_format: Literal["trainIds", "labelIds"] = "trainIds"
    size: tuple[PositiveInt, PositiveInt] | None = None
    hood_crop: int = Field(0, ge=0)
    anchor_stride: PositiveInt = 1
    augmentation: AugmentArgs = AugmentArgs()

    @model_validator(mode="after")
    def _one_source_of_intrinsics(self) -> FramesArgs:
        given = [k for k in ("intrinsics", "camera_json", "kitti_calib") if getattr(self, k) is not None]
        if len(given) > 1:
            raise ValueError(f"give the intrinsics one way, not {' and '.join(given)}")
        return self


def default_camera_jsons(path: Path) -> list[Path]:
    """Where the intrinsics of the frames at ``path`` are looked for when none are given, in order: beside a video
    file; in a frames folder, then in the folder above it."""
    return [path.parent / "camera.json"] if path.is_file() else [path / "camera.json", path.parent / "camera.json"]


def default_camera_json(path: Path) -> Path | None:
    """The first of :func:`default_camera_jsons` that exists, or None."""
    return next((p for p in default_camera_jsons(path) if p.is_file()), None)


def camera_json_places(path: Path) -> str:
    """:func:`default_camera_jsons` for an error message: ``"A or B"``."""
    return " or ".join(map(str, default_camera_jsons(path)))


def _natural_key(path: Path) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def _stamp(path: Path) -> tuple[str, int, int]:
    try:
        stat = path.stat()
    except OSError:
        return str(path), -1, -1
    return str(path), stat.st_mtime_ns, stat.st_size


def _one_size(paths: list[Path]) -> tuple[int, int] | None:
    """``(H, W)`` the frames ``paths`` share, None when no file of them is an image (it fails when read).

    Reads the headers only, once per process for frames unchanged since (a run builds the dataset once per stage
    and split).

    Raises:
        DataError: naming the first frame whose stored size differs from the first's: the frames of one video share
            one camera, whose intrinsics are in pixels of that size.
    """
    return _shared_size(tuple(_stamp(path) for path in paths))


@functools.lru_cache(maxsize=8)
def _shared_size(stamps: tuple[tuple[str, int, int], ...]) -> tuple[int, int] | None:
    """:func:`_one_size` of the frames ``(path, mtime_ns, bytes)``: a passed check is remembered for them."""
    first = None
    for path in (Path(stamp[0]) for stamp in stamps):
        try:
            with Image.open(path) as image:
                size = image.size
        except (OSError, ValueError):
            continue
        if first is None:
            first = path, size
        elif size != first[1]:
            raise DataError(f"frames of one video must share one size (their intrinsics are in its pixels): {path} is "
                            f"{size[1]}x{size[0]}, {first[0]} is {first[1][1]}x{first[1][0]}")
    return None if first is None else (first[1][1], first[1][0])


def numbering_gap(frames: list[Path]) -> str | None:
    """Where the numbers that end the frames' names, in order, skip a multiple of their usual step (frames dropped
    from a recording), as a sentence; None when they do not, when not every name ends in a number, or when no step
    occurs twice.

    The usual step is the most common difference between neighbours (``frame_000010`` to ``frame_000020``: 10), so
    names numbered by time stamps, whose differences vary, are not taken for gaps.
    """
    numbers = [re.search(r"(\d+)$", frame.stem) for frame in frames]
    if len(frames) < 3 or not all(numbers):
        return None
    values = [int(n.group(1)) for n in numbers]
    steps = [b - a for a, b in zip(values, values[1:])]
    counts = Counter(steps)
    usual = max(sorted(counts), key=counts.__getitem__)
    if usual <= 0 or counts[usual] < 2:
        return None
    gaps = [i for i, d in enumerate(steps) if d > usual and d % usual == 0]
    if not gaps:
        return None
    first = gaps[0]
    return (f"{len(gaps)} gap(s) in the numbers of the frames' names, the first from {frames[first].name} to "
            f"{frames[first + 1].name} (they step by {usual} elsewhere)")


class FramesDataset(RecordedClips):
    """Clips of one video given as a folder of frames or a video file.

    Args:
        args: the dataset arguments.
        split: accepted for the dataset contract; every split sees the same frames.
        offsets: frame offsets of a clip relative to its anchor, e.g. ``(0,)`` or ``(-1, 0, 1)``.
        seed: seed of the augmentation (see :meth:`set_epoch`).
        augment: apply ``args.augmentation`` (training) or only the hood crop and resize.
        intrinsics_from: where ``args.intrinsics`` came from, for messages (``filterkit infer``: its flag).

    Raises:
        DataError: the frames, the intrinsics or the labels folder cannot be found or read, or the video is
            shorter than a clip (the message names the path).

    Warns:
        UserWarning: fewer frames of a video file decode than its container reports.
    """

    Args = FramesArgs

    def __init__(self, args: FramesArgs, *, split: str, offsets: Sequence[int], seed: int = 0,
                 augment: bool = False, intrinsics_from: str = "the frames dataset's `intrinsics` "
                                                               "(data.dataset.args.intrinsics)"):
        super().__init__(split=split, offsets=offsets, seed=seed, augment=augment)
        self.args, self.intrinsics_from = args, intrinsics_from
        self.video = VideoFile(args.path) if args.path.is_file() else None
        self.frame_paths = [] if self.video else self._find_frames()
        self.stored_size = self.video.size if self.video else _one_size(self.frame_paths)  # (H, W) or None
        self.num_frames = self.video.count_decodable() if self.video else len(self.frame_paths)
        if self.video and self.num_frames < self.video.reported_frames:
            warnings.warn(f"{args.path} holds {self.num_frames} frames that decode, its container reports "
                          f"{self.video.reported_frames} (a cut file, or a count the container estimates): the "
                          f"dataset reads the {self.num_frames}", stacklevel=2)
        self.K = self._read_intrinsics()
        self.label_paths = self._find_labels()
        lo, hi = min(self.offsets), max(self.offsets)
        self.anchors = list(range(-lo, self.num_frames - hi, args.anchor_stride))
        if not self.anchors:
            raise DataError(f"a clip with offsets {self.offsets} spans {hi - lo + 1} frames, more than the "
                            f"{self.num_frames} frames of {args.path}")

    def __len__(self) -> int:
        return len(self.anchors)

    def __getitem__(self, index: int) -> Clip:
        frames = [self.anchors[index] + o for o in self.offsets]
        images = self.video.read(frames) if self.video else read_images([self.frame_paths[f] for f in frames])
        T, _, H, W = images.shape
        labels = torch.full((T, H, W), IGNORE_INDEX, dtype=torch.int64)
        label_mask = torch.zeros(T, dtype=torch.bool)
        for i, frame in enumerate(frames):
            if frame in self.label_paths:
                labels[i] = read_train_ids(self.label_paths[frame], (H, W), self.args.label_format)
                label_mask[i] = True
        clip = Clip(images=images, K=self.K.clone(), labels=labels, label_mask=label_mask,
                    frame_ids=torch.tensor(frames), sequence=self.args.path.stem)
        return prepare_clip(clip, hood_crop=self.args.hood_crop, size=self.args.size,
                            augmentation=self.args.augmentation if self.augment else None,
                            generator=item_generator(self.seed, self.epoch, index))

    def _find_frames(self) -> list[Path]:
        folder = self.args.path
        if not folder.is_dir():
            raise DataError(f"data.dataset.args.path: no folder or video file at {path_text(folder)}")
        # hidden files (macOS's "._frame_1.png" resource forks) are no frames
        frames = sorted((p for p in folder.iterdir()
                         if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")), key=_natural_key)
        if not frames:
            raise DataError(f"no image files ({', '.join(IMAGE_SUFFIXES)}) in the frames folder {folder}")
        stems: dict[str, list[str]] = {}
        for frame in frames:
            stems.setdefault(frame.stem, []).append(frame.name)
        twice = [names for names in stems.values() if len(names) > 1]
        if twice:  # one frame in two formats would be filtered twice, and its label and outputs are named by stem
            raise DataError(f"the frames folder {folder} holds {len(twice)} frame name(s) in more than one file, e.g. "
                            f"{' and '.join(twice[0])}: keep one file per frame")
        gap = numbering_gap(frames)
        if gap:
            warnings.warn(f"the frames folder {folder}: {gap}; the filter takes the frames as consecutive, so it sees "
                          "the camera and the objects move farther at a gap", stacklevel=3)
        return frames

    def frame_stem(self, frame: int) -> str:
        """The name of frame ``frame``: its file's stem, or its 6-digit index in a video."""
        return f"{frame:06d}" if self.video else self.frame_paths[frame].stem

    def _find_labels(self) -> dict[int, Path]:
        folder = self.args.labels
        if folder is None:
            return {}
        if not folder.is_dir():
            raise DataError(f"missing labels folder: {folder}")
        names = {p.name for p in folder.iterdir()}
        found = {f: folder / f"{self.frame_stem(f)}.png" for f in range(self.num_frames)
                 if f"{self.frame_stem(f)}.png" in names}
        if not found:
            raise DataError(f"labels folder {folder} holds no label of any of the {self.num_frames} frames of "
                            f"{self.args.path}: expected <frame name>.png, e.g. {self.frame_stem(0)}.png")
        return found

    def _read_intrinsics(self) -> torch.Tensor:
        """The intrinsics of the stored frames, their principal point checked against the frames' size."""
        args = self.args
        if args.intrinsics is not None:
            source = self.intrinsics_from
            K = check_intrinsics(intrinsics_matrix(*args.intrinsics), source)
        elif args.kitti_calib is not None:
            source, K = args.kitti_calib, read_kitti_intrinsics(args.kitti_calib, args.kitti_camera)
        else:
            source = args.camera_json or default_camera_json(args.path)
            if source is None:
                raise DataError(f"no intrinsics for {args.path}: give `intrinsics: [fx, fy, cx, cy]`, `camera_json` "
                                f"or `kitti_calib` in the recipe, or put a camera.json at "
                                f"{camera_json_places(args.path)}")
            K = read_camera_json(source)
        return K if self.stored_size is None else check_principal_point(K, self.stored_size, source)
