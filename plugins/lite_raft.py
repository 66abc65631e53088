"""The residual flow decoder of MCDS-VSS: a lightweight RAFT over feature maps (appendix "Residual Flow Decoder").

torchvision's ``raft_small`` with its feature and context encoders replaced by one 3x3 convolution over
``concat(h_t, s_ego)``, whose output is split into the two correlation feature maps, the initial hidden state
and the context. The correlation pyramid (4 levels, radius 3), the update block (motion encoder, ConvGRU, flow
head) and the 12 refinement iterations are torchvision's: ``F^{k+1} = F^k + Delta F^k`` (Teed & Deng, 2020).

torchvision's ``RAFT.forward`` takes images and works on their stride-8 grid (it checks ``H/8``, ``W/8`` and
upsamples the flow x8); :meth:`LiteRAFT.forward` works on the feature maps' own grid instead, optionally pooled to
``flow_stride`` (the HRNet variant's stride-4 state is matched at stride 8, as an all-pairs correlation volume at
stride 4 would not fit in memory). Parameters: 2.8M over 2 x 256 channels, 2.9M over 2 x 270 (paper 2.7M / 2.9M).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import Tensor, nn
from torchvision.models.optical_flow._utils import make_coords_grid
from torchvision.models.optical_flow.raft import (
    RAFT,
    CorrBlock,
    FlowHead,
    MotionEncoder,
    RecurrentBlock,
    UpdateBlock,
)

from filterkit.errors import FrameSizeError
from filterkit.filter.interfaces import FeatureInfo
from filterkit.filter.interfaces import FlowHead as FlowHeadInterface
from filterkit.geometry import resize_flow
from filterkit.registry import PluginArgs


class RAFTArgs(PluginArgs):
    """The arguments of a RAFT-small refinement (defaults: torchvision's ``raft_small``).

    Attributes:
        feature_channels: channels of each correlation feature map.
        hidden_channels: channels of the update block's ConvGRU state.
        context_channels: channels of the context.
        corr_levels: levels of the correlation pyramid; the coarsest must keep >= 2 pixels per side.
        corr_radius: lookup radius per level.
        iterations: refinement iterations (12 in the paper).
    """

    feature_channels: int = Field(128, gt=0)
    hidden_channels: int = Field(96, gt=0)
    context_channels: int = Field(64, gt=0)
    corr_levels: int = Field(4, ge=1)
    corr_radius: int = Field(3, ge=1)
    iterations: int = Field(12, ge=1)


class LiteRAFT(RAFT, FlowHeadInterface):
    """RAFT-small refinement on the state grid; ``backward_warp(source, flow) ~ target``."""

    class Args(RAFTArgs):
        """Arguments of ``lite_raft`` (defaults: torchvision's ``raft_small``).

        Attributes:
            flow_stride: stride (w.r.t. the frame) at which the flow is estimated; the inputs are average-pooled
                to it and the flow upsampled back. None: the state's own stride.
        """

        flow_stride: int | None = Field(None, gt=0)

    def __init__(self, args: Args, *, feature_info: FeatureInfo):
        flow_stride = args.flow_stride or feature_info.stride
        if flow_stride % feature_info.stride:
            raise ValueError(f"flow_head lite_raft: flow_stride {flow_stride} must be a multiple of the state's "
                             f"stride {feature_info.stride}")
        corr_block = CorrBlock(num_levels=args.corr_levels, radius=args.corr_radius)
        updates = update_block(corr_block, args.hidden_channels, args.context_channels)
        inputs = 2 * feature_info.channels  # the "single convolutional block" over concat(h_t, s_ego)
        super().__init__(
            feature_encoder=nn.Conv2d(inputs, 2 * args.feature_channels, 3, padding=1),
            context_encoder=nn.Conv2d(inputs, args.hidden_channels + args.context_channels, 3, padding=1),
            corr_block=corr_block,
            update_block=updates,
        )
        self.iterations = args.iterations
        self.pool = flow_stride // feature_info.stride

    def forward(self, source: Tensor, target: Tensor) -> Tensor:  # type: ignore[override]
        """Flow ``(B, 2, h, w)`` at ``target``'s pixels pointing into ``source``, in pixels of their grid."""
        x = torch.cat([target, source], dim=1)  # RAFT's image1 is the frame the flow is defined at
        if self.pool > 1:
            x = F.avg_pool2d(x, self.pool)
        fmap1, fmap2 = self.feature_encoder(x).chunk(2, dim=1)
        flow = refine(self, fmap1, fmap2, self.context_encoder(x), self.iterations, "lite_raft")
        if self.pool > 1:
            flow = resize_flow(flow, tuple(target.shape[-2:]))  # the state grid, also when it is odd
        return flow


def update_block(corr_block: CorrBlock, hidden_channels: int, context_channels: int) -> UpdateBlock:
    """RAFT-small's update block (motion encoder, ConvGRU, flow head) for a correlation block and state sizes."""
    motion_encoder = MotionEncoder(in_channels_corr=corr_block.out_channels, corr_layers=(96,), flow_layers=(64, 32),
                                   out_channels=82)
    return UpdateBlock(
        motion_encoder=motion_encoder,
        recurrent_block=RecurrentBlock(input_size=motion_encoder.out_channels + context_channels,
                                       hidden_size=hidden_channels, kernel_size=(3,), padding=(1,)),
        flow_head=FlowHead(in_channels=hidden_channels, hidden_size=128),
    )


def refine(raft: RAFT, fmap1: Tensor, fmap2: Tensor, context: Tensor, iterations: int, name: str,
           start: Tensor | None = None) -> Tensor:
    """RAFT's iterative refinement ``F^{k+1} = F^k + Delta F^k`` from ``F^0`` on the grid of ``fmap1``.

    Args:
        raft: the RAFT whose correlation and update blocks to use.
        fmap1: ``(B, C, h, w)`` correlation features of the frame the flow is defined at (RAFT's image 1).
        fmap2: ``(B, C, h, w)`` those of the frame it points into.
        context: ``(B, hidden + context, h, w)`` the context encoder's output, split into the initial hidden
            state (tanh) and the context (ReLU).
        iterations: refinement iterations.
        name: the flow head's registered name, for the error.
        start: ``(B, 2, h, w)`` ``F^0`` in pixels of the grid (RAFT's warm start, no gradient); None: zero.

    Returns:
        ``(B, 2, h, w)`` flow in pixels of the grid.

    Raises:
        FrameSizeError: the grid is too small for the correlation pyramid.
    """
    B, _, h, w = fmap1.shape
    side = 2 * 2 ** (raft.corr_block.num_levels - 1)
    if min(h, w) < side:
        levels = raft.corr_block.num_levels
        raise FrameSizeError(f"flow_head {name}: a {h}x{w} grid is too small for corr_levels={levels} (each level "
                             f"halves it and the coarsest needs >= 2 px per side, so >= {side} px); use fewer "
                             "corr_levels or larger frames")
    # a block of this call's own (it holds no weights): the pyramid kept on the shared block would be another
    # thread's, and held on after the call (GiBs at Cityscapes size)
    corr_block = CorrBlock(num_levels=raft.corr_block.num_levels, radius=raft.corr_block.radius)
    corr_block.build_pyramid(fmap1, fmap2)
    hidden_size = raft.update_block.hidden_state_size
    hidden, context = context.split([hidden_size, context.shape[1] - hidden_size], dim=1)
    hidden, context = torch.tanh(hidden), F.relu(context)
    coords0 = make_coords_grid(B, h, w, device=fmap1.device)  # float32: pixel positions, also under autocast
    coords1 = coords0 if start is None else coords0 + start.detach().float()
    for _ in range(iterations):
        coords1 = coords1.detach()  # as RAFT: no gradient through the lookup coordinates
        corr = corr_block.index_pyramid(centroids_coords=coords1)
        hidden, delta = raft.update_block(hidden, context, corr, coords1 - coords0)
        coords1 = coords1 + delta.float()  # F^{k+1} = F^k + Delta F^k
    return coords1 - coords0
