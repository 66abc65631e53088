"""A residual flow decoder that reads pixels: RAFT-small between the ego-warped frame and the current one.

Not the paper's decoder (that one, :mod:`lite_raft`, compares the ego-warped state ``s_ego`` with ``h_t``); for frames
so small that the state grid is coarse (8x16 at 64x128), where the misalignment the ego warp leaves on moving objects
is a fifth of a state cell and the features hardly show it (docs/results.md, "A residual flow decoder that reads
pixels"). It compares what eq. 5's teacher compares, ``x^_t`` (``x_{t-1}`` moved by the filter's ego warp) and
``x_t``, and its flow moves the state as the paper's does (``FlowHead.reads_pixels``).

torchvision's RAFT-small (Teed & Deng, 2020): its feature encoder (bottleneck blocks, instance norm) and context
encoder from the frames in ``[-1, 1]`` to RAFT's stride-8 grid (or a finer stride-4 one), the correlation pyramid,
and the update block of :mod:`lite_raft`; ``F^{k+1} = F^k + Delta F^k`` on that grid, which the predict step resizes
to the state's. ``F^0`` is zero (RAFT's) or, with ``initial_flow``, a classical flow between the same two frames
average-pooled to the grid (RAFT's warm start): the refinement then learns what that flow gets wrong, and its flow head
starts at ``Delta F = 0``, so that the untrained decoder returns the classical flow (not in the paper; docs/results.md,
"A classical flow as the decoder's start").
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import PositiveInt, model_validator
from torch import Tensor, nn
from torchvision.models.optical_flow.raft import RAFT, BottleneckBlock, CorrBlock, FeatureEncoder

from filterkit.filter.interfaces import FeatureInfo
from filterkit.filter.interfaces import FlowHead as FlowHeadInterface
from filterkit.geometry import resize_flow
from filterkit.registry import build, nested_component

from .lite_raft import RAFTArgs, refine, update_block


STRIDES = {8: (2, 1, 2, 2), 4: (2, 1, 2, 1)}  # of the encoders' stem and stages; 8: RAFT-small's
InitialFlow = nested_component("flow_teachers")  # e.g. opencv_dis: a teacher that needs nothing but the two frames


class PixelRAFT(RAFT, FlowHeadInterface):
    """RAFT-small over ``(x^_t, x_t)`` at ``stride``; ``backward_warp(x^_t, flow) ~ x_t`` on that grid."""

    reads_pixels = True

    class Args(RAFTArgs):
        """Arguments of ``pixels`` (defaults: torchvision's ``raft_small``).

        Attributes:
            stride: of the grid the flow is estimated on: 8 (RAFT's) or 4.
            encoder_channels: channels of the stem and the three stages of the feature and context encoders, whose
                strides are ``(2, 1, 2, 2)`` (``(2, 1, 2, 1)`` for stride 4); a stage of stride 1 keeps the channels
                of the one before it.
            initial_flow: the flow teacher whose flow between the two frames is ``F^0``; None: ``F^0 = 0``.
        """

        stride: Literal[4, 8] = 8
        encoder_channels: tuple[PositiveInt, PositiveInt, PositiveInt, PositiveInt] = (32, 32, 64, 96)
        initial_flow: InitialFlow | None = None

        @model_validator(mode="after")
        def _stride_one_stages_keep_their_channels(self) -> PixelRAFT.Args:
            strides, c = STRIDES[self.stride], self.encoder_channels
            for i in range(1, 4):
                if strides[i] == 1 and c[i] != c[i - 1]:
                    raise ValueError(f"encoder_channels: stage {i} has stride 1 at stride {self.stride} and must keep "
                                     f"the {c[i - 1]} channels before it, got {c[i]}")
            return self

    def __init__(self, args: Args, *, feature_info: FeatureInfo):  # the frames, not the features, are its input
        strides = STRIDES[args.stride]
        corr_block = CorrBlock(num_levels=args.corr_levels, radius=args.corr_radius)
        super().__init__(
            feature_encoder=FeatureEncoder(block=BottleneckBlock, layers=(*args.encoder_channels, args.feature_channels),
                                           strides=strides, norm_layer=nn.InstanceNorm2d),
            context_encoder=FeatureEncoder(block=BottleneckBlock, strides=strides, norm_layer=None,
                                           layers=(*args.encoder_channels,
                                                   args.hidden_channels + args.context_channels)),
            corr_block=corr_block,
            update_block=update_block(corr_block, args.hidden_channels, args.context_channels),
        )
        self.iterations, self.stride = args.iterations, args.stride
        self.initial_flow = None
        if args.initial_flow is not None:
            self.initial_flow = build("flow_teachers", args.initial_flow.name, args.initial_flow.args)
            if self.initial_flow.needs_clip:
                raise ValueError(f"flow_head pixels: initial_flow {args.initial_flow.name!r} reads the clip's ground "
                                 "truth, which the filter does not have at inference; use one that needs only the "
                                 "frames (opencv_dis)")
            nn.init.zeros_(self.update_block.flow_head.conv2.weight)
            nn.init.zeros_(self.update_block.flow_head.conv2.bias)

    def forward(self, source: Tensor, target: Tensor) -> Tensor:  # type: ignore[override]
        """Flow ``(B, 2, H/s, W/s)`` at ``target``'s pixels pointing into ``source`` (frames ``(B, 3, H, W)`` in
        ``[0, 1]``), in pixels of the stride-``s`` grid."""
        if source.shape[1] != 3 or target.shape != source.shape:
            raise ValueError(f"flow_head pixels: expected two frames (B, 3, H, W) of one shape, got source "
                             f"{tuple(source.shape)} and target {tuple(target.shape)}")
        start = None
        if self.initial_flow is not None:
            start = F.avg_pool2d(self.initial_flow(source, target).float(), self.stride) / self.stride
        target, source = 2 * target - 1, 2 * source - 1  # RAFT's input range
        fmap1, fmap2 = self.feature_encoder(torch.cat([target, source])).chunk(2, dim=0)
        if start is not None:  # the encoder's grid rounds up where the frame is no multiple of the stride
            start = resize_flow(start, tuple(fmap1.shape[-2:]))
        return refine(self, fmap1, fmap2, self.context_encoder(target), self.iterations, "pixels", start)
