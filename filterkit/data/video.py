"""Frames of a video file, read through OpenCV, with errors that name the file."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from filterkit.errors import DataError, VideoEnded


#: Captures a forked process inherited, kept referenced for its lifetime so that no destructor releases them.
_INHERITED_CAPTURES: list[cv2.VideoCapture] = []

#: OpenCV's FFmpeg log level (an ``av_log`` level, read at a process's first capture). FFmpeg's own lines about a
#: damaged stream ("[mjpeg @ 0x...] overread 8") name no file; the errors of :class:`VideoFile` do, so it is quiet
#: (-8) unless the environment sets it (24 shows FFmpeg's warnings).
FFMPEG_LOG_LEVEL = "OPENCV_FFMPEG_LOGLEVEL"


class VideoFile:
    """Access to the frames of a video file through OpenCV (FFmpeg backend), fastest in order.

    The capture stays open between reads: a read that starts at the frame after the last one read decodes on without
    seeking (online inference reads every frame once, in order, and gets each exactly), any other start opens the
    file again and seeks. A copy in another process (a DataLoader worker, forked or spawned) opens its own capture:
    one inherited through a fork is set aside unreleased, as releasing the parent's FFmpeg state in the child hangs.

    Args:
        path: the video file (any container/codec OpenCV's FFmpeg backend decodes: mp4, avi, mkv, mov...).

    Raises:
        DataError: the file is missing or OpenCV cannot open it or report its frame count.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise DataError(f"missing video file: {self.path}")
        capture = self._open()
        self.num_frames = self.reported_frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        self.size = (int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)), int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)))
        capture.release()
        if self.num_frames <= 0:
            raise DataError(f"cannot tell the number of frames of video file (unsupported container?): {self.path}")
        self._capture: cv2.VideoCapture | None = None
        self._owner = os.getpid()  # the process that opened the capture
        self._next = 0  # the frame the open capture decodes next

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_capture": None}  # a capture cannot be pickled; each process opens its own

    def _forget_inherited(self) -> None:
        """Sets aside a capture this process inherited through a fork, without releasing it: its destructor would
        release the parent's FFmpeg state in the child, which can hang."""
        if self._owner != os.getpid():
            if self._capture is not None:
                _INHERITED_CAPTURES.append(self._capture)
            self._capture, self._owner = None, os.getpid()

    def _open(self) -> cv2.VideoCapture:
        os.environ.setdefault(FFMPEG_LOG_LEVEL, "-8")
        capture = cv2.VideoCapture(str(self.path))
        if not capture.isOpened():
            raise DataError(f"cannot open video file (corrupt or unsupported codec): {self.path}")
        return capture

    def close(self) -> None:
        """Releases the open capture, if any (the next read opens it again)."""
        self._forget_inherited()
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def __len__(self) -> int:
        return self.num_frames

    def count_decodable(self) -> int:
        """The frames the stream holds, which may be fewer than the container reports (:attr:`reported_frames`; a
        truncated file, a variable frame rate): checks the last one and, if it does not decode, counts them by
        decoding all; :attr:`num_frames` becomes that count.

        Raises:
            DataError: not even the first frame decodes.
        """
        try:
            self.read([self.num_frames - 1])
            return self.num_frames
        except DataError:  # the stream ends before it (VideoEnded), or a seek there fails
            pass
        finally:
            self.close()  # no capture left open in the process that builds the dataset
        capture, count = self._open(), 0
        while capture.grab():
            count += 1
        capture.release()
        if not count:
            raise DataError(f"cannot decode frame 0 of video file: {self.path}")
        self.num_frames = count
        return count

    def read(self, indices: list[int]) -> Tensor:
        """Decodes frames ``indices`` (sorted or not), reading forward from the first.

        Returns:
            ``(len(indices), 3, H, W)`` float32 RGB in ``[0, 1]``.

        Raises:
            VideoEnded: a frame after the first read cannot be decoded: the stream ends before the count its
                container reports (or is corrupt there; OpenCV does not tell the two apart).
            DataError: the first frame read cannot be decoded (the message names the file and the frame index).
        """
        first, last = min(indices), max(indices)
        self._forget_inherited()
        if self._capture is None or self._next != first:
            self.close()
            self._capture = self._open()
            if first and not self._capture.set(cv2.CAP_PROP_POS_FRAMES, first):
                self.close()
                raise DataError(f"cannot seek to frame {first} of video file: {self.path}")
        decoded = {}
        for index in range(first, last + 1):
            ok, bgr = self._capture.read()
            if not ok:
                self.close()
                error = VideoEnded if index > 0 else DataError
                raise error(f"cannot decode frame {index} of video file, whose container reports {self.num_frames} "
                            f"frames: {self.path}")
            decoded[index] = bgr
        self._next = last + 1
        frames = np.stack([decoded[i][..., ::-1] for i in indices])
        return torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
