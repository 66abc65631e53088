"""The interfaces a component plugin implements (docs/plugins.md).

A plugin is an ``nn.Module`` subclass of one of these classes with a pydantic ``Args`` model (a
:class:`filterkit.registry.PluginArgs`). :func:`filterkit.filter.build.build_filter` builds it as
``cls(args, **context)``; the context is given per interface below. The image encoder *declares* its output
(:class:`FeatureInfo`, like timm's ``feature_info``) and every head sizes itself from that declaration, so any
encoder fits any head.

Paper modules (appendix tables): image encoder ``E``, segmentation decoder ``D_seg``, depth decoder ``D_depth``,
pose head = motion encoder ``E_mot`` + motion update (ConvGRU) + ego-motion decoder ``D_ego``, residual flow
decoder ``D_flow``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from torch import Tensor, nn

from filterkit.filter.state import Features
from filterkit.geometry import vehicle_pose_vec


@dataclass(frozen=True)
class FeatureInfo:
    """What an image encoder outputs, declared before anything runs.

    Attributes:
        channels: ``C`` of ``h`` (and of the scene state).
        stride: stride of ``h`` w.r.t. the input frame.
        skip_channels: channels of each ``Features.skips`` entry.
        skip_strides: stride of each ``Features.skips`` entry.
    """

    channels: int
    stride: int
    skip_channels: tuple[int, ...] = ()
    skip_strides: tuple[int, ...] = ()


class ImageEncoder(nn.Module, ABC):
    """``h_t = E(x_t)``. Built as ``cls(args)``.

    Attributes:
        feature_info: the declared shape of the output; the contract test over the registry checks it.
    """

    feature_info: FeatureInfo

    @abstractmethod
    def forward(self, images: Tensor) -> Features:
        """Encodes frames.

        Args:
            images: ``(B, 3, H, W)`` RGB in ``[0, 1]``; ``H`` and ``W`` divisible by ``feature_info.stride``.

        Returns:
            ``Features`` with ``h`` ``(B, C, H/stride, W/stride)`` and the declared skips.
        """


class SegmentationHead(nn.Module, ABC):
    """``y = D_seg(s, skips)``. Built as ``cls(args, feature_info=..., num_classes=...)``."""

    @abstractmethod
    def forward(self, scene: Tensor, skips: tuple[Tensor, ...]) -> Tensor:
        """Decodes a scene state.

        Args:
            scene: ``(B, C, h, w)`` scene state (or features).
            skips: the current frame's ``Features.skips``.

        Returns:
            ``(B, K, H/r, W/r)`` logits at the head's own output stride ``r``; the filter resizes them.
        """


class DepthHead(nn.Module, ABC):
    """Sigmoid disparity of a scene state at several strides. Built as ``cls(args, feature_info=...)``.

    Attributes:
        strides: the strides it can output, e.g. ``(8, 4, 2, 1)``.
    """

    strides: tuple[int, ...]

    @abstractmethod
    def forward(self, scene: Tensor, strides: Iterable[int], skips: tuple[Tensor, ...] = ()) -> dict[int, Tensor]:
        """Disparity at the requested strides, computing no finer level than the finest one asked for.

        Args:
            scene: ``(B, C, h, w)``.
            strides: a subset of :attr:`strides`.
            skips: ``Features.skips`` of the frame the scene belongs to, for decoders that read them.

        Returns:
            stride -> ``(B, 1, H/stride, W/stride)`` disparity in ``[0, 1]``.
        """


class PoseHead(nn.Module, ABC):
    """The ego-motion filter: ``c_t = U(E_mot(h_{t-1}, h_t), c_{t-1})``, ``T_{t-1 -> t} = D_ego(c_t)`` (eq. 6).

    Built as ``cls(args, feature_info=...)``. Its three parts are the paper modules of the same names.

    Attributes:
        motion_encoder: ``E_mot``.
        motion_update: the ConvGRU over the camera state.
        ego_motion_decoder: ``D_ego``.
        camera_channels: channels ``C_c`` of the camera state.
        reads_features: False for a head that reads only the frames (``Features.image``), never ``h`` or the
            skips; a training stage then need not encode frames for their pose alone.
    """

    motion_encoder: nn.Module
    motion_update: nn.Module
    ego_motion_decoder: nn.Module
    camera_channels: int
    reads_features: bool = True

    def forward(self, previous: Features, current: Features, camera: Tensor | None) -> tuple[Tensor, Tensor]:
        """One step of the ego-motion filter, eq. 6 with its three parts (a head may do it otherwise).

        Args:
            previous: features of frame ``t-1``: ``h`` ``(B, C, h, w)``, its skips, and the frame itself
                (``Features.image``, ``(B, 3, H, W)``), for heads that read pixels.
            current: features of frame ``t``, alike.
            camera: ``(B, C_c, h, w)`` camera state ``c_{t-1}``, or None for zeros (``c_1 = 0``, appendix "MCDS-VSS
                Filter").

        Returns:
            ``(B, 6)`` pose vector of ``T_{t-1 -> t}`` and the camera state ``c_t``.
        """
        motion = self.motion_encoder(previous, current)  # m_t = E_mot(h_{t-1}, h_t)
        if camera is None:
            camera = motion.new_zeros(motion.shape[0], self.camera_channels, *motion.shape[-2:])
        camera = self.motion_update(camera, motion)  # c_t = ConvGRU(m_t, c_{t-1})
        return self.ego_motion_decoder(camera), camera


MotionName = Literal["free", "vehicle"]


class MotionModel(nn.Module):
    """What an ego-motion decoder predicts of the pose vector ``[tx, ty, tz, rx, ry, rz]`` of ``T_{t-1 -> t}``.

    * ``free``: all six numbers (the paper's and monodepth2's decoders);
    * ``vehicle``: a camera on a car that does not skid, ``[ty, tz, rx, ry, rz]``; ``tx`` follows from the turn
      (:func:`filterkit.geometry.vehicle_pose_vec`), so that a sideways translation cannot stand in for part of
      the yaw.

    A decoder predicts :attr:`outputs` numbers and passes them through the module.
    """

    OUTPUTS = {"free": 6, "vehicle": 5}

    def __init__(self, name: MotionName = "free"):
        super().__init__()
        self.name, self.outputs = name, self.OUTPUTS[name]

    def forward(self, predicted: Tensor) -> Tensor:
        """``(B, outputs)`` -> ``(B, 6)`` pose vector."""
        return vehicle_pose_vec(predicted) if self.name == "vehicle" else predicted

    def extra_repr(self) -> str:
        return self.name


class FlowHead(nn.Module, ABC):
    """The residual flow decoder ``D_flow``. Built as ``cls(args, feature_info=...)``.

    Attributes:
        reads_pixels: False (the paper's) for a head that compares feature maps, the state as the predict steps
            before it left it (``s_ego``) with ``h_t``; True for one that compares frames, ``x_{t-1}`` moved as those
            steps moved the state (the ego-warped frame ``x^_t``) with ``x_t``, as the flow teacher does.
    """

    reads_pixels: bool = False

    @abstractmethod
    def forward(self, source: Tensor, target: Tensor) -> Tensor:
        """Flow that aligns ``source`` to ``target``: ``backward_warp(source, flow) ~ target``.

        Args:
            source: ``(B, C, h, w)`` the state to be moved (``s_ego``, or ``h_{t-1}`` for flow-only); with
                :attr:`reads_pixels`, ``(B, 3, H, W)`` the moved frame (``x^_t``, or ``x_{t-1}`` for flow-only).
            target: ``(B, C, h, w)`` the current features ``h_t``; with :attr:`reads_pixels` the frame ``x_t``.

        Returns:
            ``(B, 2, h', w')`` flow at the pixels of ``target``, in pixels of its own grid (the input grid, or for
            a head that reads pixels the grid it estimates on); the predict step resizes it to the grid of each
            map it moves (the state, the decoder's skip).
        """


class FlowTeacher(nn.Module, ABC):
    """A flow the residual flow decoder is distilled from (``F_{t-1 -> t}`` of eq. 5). Built as ``cls(args)``.

    Attributes:
        needs_clip: True when the teacher reads ground truth from the clip and is called as
            ``teacher(source, target, clip=clip, pair=(i, j), source_warp=W)`` with ``i``, ``j`` the frame indices
            of ``source`` and ``target`` in the clip and ``W`` None, or, where ``source`` is frame ``i`` moved by a
            forward warp (the filter's ego warp), ``(B, 2, H, W)`` the warp's displacement of each of its pixels.
    """

    needs_clip: bool = False

    def missing_ground_truth(self, clip: Any) -> str | None:
        """What the teacher needs of a clip that ``clip`` lacks (checked on a dataset's first clip before training
        or evaluating with it), or None; a teacher that reads only the images needs nothing."""
        return None

    @abstractmethod
    def forward(self, source: Tensor, target: Tensor, **clip_info) -> Tensor:
        """Flow at the target's pixels pointing into the source: ``backward_warp(source, flow) ~ target``.

        Args:
            source: ``(B, 3, H, W)`` image in ``[0, 1]``.
            target: ``(B, 3, H, W)`` image in ``[0, 1]``.

        Returns:
            ``(B, 2, H, W)`` flow in pixels, no gradient.
        """


def missing_ground_truth(teacher: nn.Module, clip: Any) -> str | None:
    """:meth:`FlowTeacher.missing_ground_truth` of a teacher (a plugin's teacher that does not derive from
    :class:`FlowTeacher` needs nothing of the clip)."""
    check = getattr(teacher, "missing_ground_truth", None)
    return None if check is None else check(clip)
