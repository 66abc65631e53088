"""Cityscapes video snippets in the official layout (dataset plugin ``cityscapes``).

Cityscapes (Cordts et al., "The Cityscapes Dataset for Semantic Urban Scene Understanding", CVPR 2016) records
30-frame snippets at 17 Hz, 1024x2048, of which the 20th frame (index 19) is annotated. The files read are::

    leftImg8bit_sequence/{split}/{city}/{city}_{seq:06d}_{frame:06d}_leftImg8bit.png   every frame of every snippet
    gtFine/{split}/{city}/{city}_{seq:06d}_{frame:06d}_gtFine_labelTrainIds.png        annotated frames (train ids)
    gtFine/{split}/{city}/{city}_{seq:06d}_{frame:06d}_gtFine_labelIds.png             (label ids, converted)
    camera/{split}/{city}/{city}_{seq:06d}_{frame:06d}_camera.json                     annotated frames' intrinsics

The camera files' intrinsics are in pixels of 1024x2048 frames; frames stored at another size (downsampled) get them
scaled to theirs.

``frame`` is the frame's number in its recording: the snippet of the annotated frame ``a`` is frames
``a - 19 .. a + 10``. Snippets are named by their annotated frame (``aachen_000000_000019``), and the annotated frames
are those that have a camera file or a fine annotation (every annotated frame needs its camera file).

A dataset item is a :class:`~filterkit.data.sample.Clip` of the frames ``anchor + offset`` for the offsets of the
stage's ``frames`` (``(-tau, 0, tau)`` triplets for stage 1, ``(-1, 0)`` pairs for stage 2, ``(-5, ..., 0)`` clips
of six for stages 3 and 4; MCDS-VSS, "Model Training" and the appendix table of training stages). The anchors of
each snippet are chosen by ``CityscapesArgs.anchors``:

* ``annotated``: one item per snippet, anchored at the annotated frame (offset 0 is the annotated frame: the
  triplet's target, the pair's second frame, the last frame of a ``(-5..0)`` clip);
* ``containing``: every anchor whose clip contains the annotated frame and lies inside the snippet;
* ``all``: every anchor whose clip lies inside the snippet (for self-supervised stages, which need no labels).
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from pydantic import Field, PositiveInt

from filterkit.data.augment import AugmentArgs, item_generator, prepare_clip
from filterkit.data.calibration import read_camera_json
from filterkit.data.io import path_text, read_images, read_train_ids
from filterkit.data.labels import IGNORE_INDEX
from filterkit.data.recorded import RecordedClips
from filterkit.data.sample import Clip
from filterkit.errors import DataError
from filterkit.geometry import scale_intrinsics
from filterkit.registry import PluginArgs

#: ``(H, W)`` of the frames whose pixels the camera files' intrinsics are in
CAMERA_SIZE = (1024, 2048)

SNIPPET_LENGTH = 30
"""Frames per Cityscapes snippet."""

ANNOTATED_INDEX = 19
"""Index of the annotated frame in its snippet (the 20th frame)."""

_STEM = re.compile(r"^(?P<city>.+)_(?P<seq>\d{6})_(?P<frame>\d{6})_")


class CityscapesArgs(PluginArgs):
    """Arguments of the ``cityscapes`` dataset.

    Attributes:
        root: folder holding ``leftImg8bit_sequence/``, ``camera/`` and (unless ``labels="none"``) ``gtFine/``.
        size: ``(H, W)`` of the clips after the hood crop and resizing (``K`` follows), or None for the file size.
        hood_crop: bottom rows of the files as stored to drop (the ego-vehicle's hood), before resizing.
        labels: ``trainIds`` reads ``*_gtFine_labelTrainIds.png`` and converts ``*_gtFine_labelIds.png`` with the
            official table where the former is absent; ``labelIds`` always converts; ``none`` reads no labels.
        anchors: which anchors of each snippet are items (module docstring).
        augmentation: what training augmentation does (used when the dataset is built with ``augment=True``).
    """

    root: Path
    size: tuple[PositiveInt, PositiveInt] | None = None
    hood_crop: int = Field(0, ge=0)
    labels: Literal["trainIds", "labelIds", "none"] = "trainIds"
    anchors: Literal["annotated", "containing", "all"] = "annotated"
    augmentation: AugmentArgs = AugmentArgs()


@dataclass(frozen=True)
class Snippet:
    """One 30-frame snippet, named by its annotated frame.

    Attributes:
        city: city name as in the file names.
        seq: recording number.
        annotated: number of the annotated frame in the recording.
    """

    city: str
    seq: int
    annotated: int

    @property
    def name(self) -> str:
        return self.stem(self.annotated)

    @property
    def frames(self) -> range:
        """Frame numbers of the snippet."""
        first = self.annotated - ANNOTATED_INDEX
        return range(first, first + SNIPPET_LENGTH)

    def stem(self, frame: int) -> str:
        return f"{self.city}_{self.seq:06d}_{frame:06d}"


class CityscapesSequences(RecordedClips):
    """Clips of Cityscapes snippets: triplets, pairs or clips around the annotated frame.

    Every file an item needs (frames, camera file, annotation) is checked when the dataset is built, so that a
    broken download fails at once, naming the file.

    Args:
        args: the dataset arguments.
        split: ``train``, ``val`` or ``test``, the splits of ``leftImg8bit_sequence`` (Cityscapes publishes no
            sequences of ``train_extra``, whose coarse annotations cover single frames).
        offsets: frame offsets of a clip relative to its anchor, in time order, e.g. ``(-1, 0, 1)``.
        seed: seed of the augmentation (see :meth:`set_epoch`).
        augment: apply ``args.augmentation`` (training) or only the hood crop and resize (evaluation).

    Raises:
        DataError: a folder, frame, camera file or annotation is missing, or a clip does not fit in a snippet
            (the message names the path).

    Example:
        >>> data = CityscapesSequences(CityscapesArgs(root="/data/cityscapes", size=(512, 1024)),
        ...                            split="train", offsets=range(-5, 1), augment=True)  # doctest: +SKIP
        >>> data[0].images.shape  # doctest: +SKIP
        torch.Size([6, 3, 512, 1024])
    """

    Args = CityscapesArgs

    def __init__(self, args: CityscapesArgs, *, split: str, offsets: Sequence[int], seed: int = 0,
                 augment: bool = False):
        super().__init__(split=split, offsets=offsets, seed=seed, augment=augment)
        self.args = args
        self.snippets = self._find_snippets()
        self.items = [(s, anchor) for s in self.snippets for anchor in self._anchors(s)]
        self._check_files()

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> Clip:
        snippet, anchor = self.items[index]
        frames = [anchor + o for o in self.offsets]
        images = read_images([self.frame_path(snippet, f) for f in frames])
        T, _, H, W = images.shape
        labels = torch.full((T, H, W), IGNORE_INDEX, dtype=torch.int64)
        label_mask = torch.zeros(T, dtype=torch.bool)
        if self.args.labels != "none" and snippet.annotated in frames:
            i = frames.index(snippet.annotated)
            labels[i], label_mask[i] = self._read_labels(snippet, (H, W)), True
        K = read_camera_json(self.camera_path(snippet))
        if (H, W) != CAMERA_SIZE:  # frames stored downsampled: the camera files are in pixels of 1024x2048
            K = scale_intrinsics(K[None], W / CAMERA_SIZE[1], H / CAMERA_SIZE[0])[0]
        clip = Clip(images=images, K=K, labels=labels, label_mask=label_mask, frame_ids=torch.tensor(frames),
                    sequence=snippet.name)
        return prepare_clip(clip, hood_crop=self.args.hood_crop, size=self.args.size,
                            augmentation=self.args.augmentation if self.augment else None,
                            generator=item_generator(self.seed, self.epoch, index))

    def _folder(self, kind: str, city: str | None = None) -> Path:
        folder = self.args.root / kind / self.split
        return folder / city if city else folder

    def frame_path(self, snippet: Snippet, frame: int) -> Path:
        return self._folder("leftImg8bit_sequence", snippet.city) / f"{snippet.stem(frame)}_leftImg8bit.png"

    def camera_path(self, snippet: Snippet) -> Path:
        return self._folder("camera", snippet.city) / f"{snippet.name}_camera.json"

    def label_path(self, snippet: Snippet, kind: Literal["labelTrainIds", "labelIds"]) -> Path:
        return self._folder("gtFine", snippet.city) / f"{snippet.name}_gtFine_{kind}.png"

    def _read_labels(self, snippet: Snippet, size: tuple[int, int]) -> torch.Tensor:
        """The annotated frame's train ids at ``size``, the frames' stored size: labels at the camera's 1024x2048
        beside downsampled frames are downsampled by nearest neighbour, the id at each output pixel's centre (as the
        frames' intrinsics are scaled, by the pixel-area model)."""
        path, label_format = self.label_path(snippet, "labelTrainIds"), "trainIds"
        if self.args.labels != "trainIds" or not path.is_file():
            path, label_format = self.label_path(snippet, "labelIds"), "labelIds"
        stored = read_train_ids(path, None, label_format)
        if tuple(stored.shape) == tuple(size):
            return stored
        if tuple(stored.shape) != CAMERA_SIZE:
            raise DataError(f"label image of size {tuple(stored.shape)} for frames of size {tuple(size)} (or of "
                            f"{CAMERA_SIZE[0]}x{CAMERA_SIZE[1]}, the camera's): {path}")
        return torch.nn.functional.interpolate(stored[None, None].float(), size=size, mode="nearest-exact")[0, 0].long()

    def _find_snippets(self) -> list[Snippet]:
        kinds = {"camera": "*_camera.json"}
        if self.args.labels != "none":
            kinds["gtFine"] = "*_gtFine_label*Ids.png"
        snippets = set()
        for kind, pattern in kinds.items():
            for path in self._folder(kind).glob(f"*/{pattern}"):
                if path.name.startswith(".") or path.parent.name.startswith((".", "__")):
                    continue  # macOS's "._" resource forks and "__MACOSX" folders of an unzipped copy
                match = _STEM.match(path.name)
                if match and match["city"] != path.parent.name:
                    raise DataError(f"{path}: a file of the city {match['city']!r} in the folder "
                                    f"{path.parent.name!r}; Cityscapes keeps each city's files in a folder of its "
                                    f"name, in every package ({kind}/{self.split}/{match['city']}/): rename the folder")
                if match:
                    snippets.add(Snippet(match["city"], int(match["seq"]), int(match["frame"])))
        if not snippets:
            looked = " and ".join(path_text(self._folder(kind) / "*" / pattern) for kind, pattern in kinds.items())
            raise DataError(f"no Cityscapes snippets of split {self.split!r}: nothing matches {looked}"
                            f"{self._root_hint(['leftImg8bit_sequence', *kinds])}")
        return sorted(snippets, key=lambda s: (s.city, s.seq, s.annotated))

    def _root_hint(self, kinds: list[str]) -> str:
        """Why nothing was found, where the root is not the folder of the unzipped packages."""
        root = self.args.root
        if not root.is_dir():
            return f" (data.dataset.args.root: no folder at {path_text(root)})"
        missing = [kind for kind in kinds if not (root / kind).is_dir()]
        if missing:
            return (f" (data.dataset.args.root {root} holds no {', '.join(f'{k}/' for k in missing)}: the root is the "
                    "folder the packages leftImg8bit_sequence_trainvaltest, camera_trainvaltest and "
                    "gtFine_trainvaltest are unzipped into, which holds their folders side by side)")
        return ""

    def _anchors(self, snippet: Snippet) -> list[int]:
        frames = snippet.frames
        if self.args.anchors == "annotated":
            anchors = [snippet.annotated]
        else:
            anchors = list(range(frames.start - min(self.offsets), frames.stop - max(self.offsets)))
            if self.args.anchors == "containing":
                anchors = [a for a in anchors if snippet.annotated - a in self.offsets]
        anchors = [a for a in anchors if a + min(self.offsets) in frames and a + max(self.offsets) in frames]
        if not anchors:
            raise DataError(
                f"a clip with offsets {self.offsets} (anchors={self.args.anchors!r}) does not fit in snippet "
                f"{snippet.name}, whose {SNIPPET_LENGTH} frames are {frames.start}..{frames.stop - 1} with the "
                f"annotated frame at index {ANNOTATED_INDEX}: {self.frame_path(snippet, frames.start)}"
            )
        return anchors

    def _check_files(self) -> None:
        """Every file the items need, and a snippet for every frame on disk.

        Raises:
            DataError: listing every problem found (a missing frame, camera file or annotation per snippet, a
                recording whose frames no snippet holds), so that a broken download is repaired in one pass.
        """
        frames = self._folder("leftImg8bit_sequence")
        if not frames.is_dir():
            raise DataError(f"no frames of split {self.split!r}: {frames} does not exist (the package "
                            f"leftImg8bit_sequence_trainvaltest unzipped into {self.args.root})")
        on_disk: dict[str, set[str]] = {}
        needed: dict[Snippet, set[int]] = {}
        for snippet, anchor in self.items:
            needed.setdefault(snippet, set()).update(anchor + o for o in self.offsets)
        problems = []
        for snippet, frames in needed.items():
            city = self._folder("leftImg8bit_sequence", snippet.city)
            if snippet.city not in on_disk:
                on_disk[snippet.city] = set(os.listdir(city)) if city.is_dir() else set()
            present = {f for f in snippet.frames if self.frame_path(snippet, f).name in on_disk[snippet.city]}
            missing = sorted(frames - present)
            if missing:
                problems.append(
                    f"missing frame {self.frame_path(snippet, missing[0])}: snippet {snippet.name} has "
                    f"{len(present)} of its {SNIPPET_LENGTH} frames on disk, the clips with offsets {self.offsets} "
                    f"(anchors={self.args.anchors!r}) need frames {min(frames)}..{max(frames)}"
                    + ("" if city.is_dir() else f"; there is no folder {city}")
                )
            if not self.camera_path(snippet).is_file():
                problems.append(f"missing camera file of snippet {snippet.name}: {self.camera_path(snippet)}")
            problems += self._missing_labels(snippet)
        problems += self._frames_without_snippet(on_disk)
        if len(problems) == 1:
            raise DataError(problems[0])
        if problems:
            raise DataError(f"{len(problems)} problems with the files of split {self.split!r}:\n  "
                            + "\n  ".join(problems))

    def _frames_without_snippet(self, on_disk: dict[str, set[str]]) -> list[str]:
        """A snippet is found by its camera file (or its annotation): frames on disk that no snippet found holds
        are a snippet whose files are missing, which would otherwise be left out of the split without a word. One
        problem per recording (city and sequence) with such frames; ``on_disk``: the file names of the cities
        already listed."""
        covered: dict[tuple[str, int], list[range]] = {}
        for snippet in self.snippets:
            covered.setdefault((snippet.city, snippet.seq), []).append(snippet.frames)
        folder, problems, told = self._folder("leftImg8bit_sequence"), [], set()
        for city in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith((".", "__"))):
            for name in sorted(on_disk[city.name] if city.name in on_disk else os.listdir(city)):
                match = _STEM.match(name)
                if name.startswith(".") or not match or not name.endswith("_leftImg8bit.png"):
                    continue
                frame, recording = int(match["frame"]), (match["city"], int(match["seq"]))
                if recording not in told and not any(frame in frames for frames in covered.get(recording, [])):
                    told.add(recording)
                    looked = "its camera file" if self.args.labels == "none" else "its camera file or its annotation"
                    problems.append(f"frame {city / name} belongs to no snippet of split {self.split!r}: {looked} "
                                    f"is missing ({self._folder('camera', match['city'])}/"
                                    f"{match['city']}_{match['seq']}_<annotated frame>_camera.json)")
        return problems

    def _missing_labels(self, snippet: Snippet) -> list[str]:
        if self.args.labels == "none":
            return []
        kinds = ("labelIds",) if self.args.labels == "labelIds" else ("labelTrainIds", "labelIds")
        candidates = [self.label_path(snippet, kind) for kind in kinds]
        if not any(path.is_file() for path in candidates):
            return [f"missing annotation of snippet {snippet.name} (labels={self.args.labels!r}): "
                    f"{' or '.join(str(path) for path in candidates)}"]
        return []
