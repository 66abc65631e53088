"""The depth decoder of MCDS-VSS (appendix table "depth decoder"; Godard et al., 2017 and 2019).

Five blocks of two 3x3 convolutions with reflection padding and ELU (256, 128, 64, 32, 16 channels); each of the
last ``log2(stride)`` blocks upsamples by two (nearest) after its first convolution, so a stride-8 state is decoded
to full resolution by blocks 3-5. A 3x3 convolution + sigmoid after the last block at each stride predicts the
disparity ``sigma`` there (monodepth2's multi-scale outputs): strides 8, 4, 2, 1 for a stride-8 state. The filter
needs only the state's own stride, which costs blocks 1-2.

With ``skips: true`` (monodepth2's U-Net, not in the paper's table) an upsampling block concatenates the encoder's
skip of its new stride (``Features.skips``, e.g. DeepLabV3+'s stride-4 features) before its second convolution: the
depth of a frame then also reads that frame's finer features, which matters where the state grid is coarse.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from pydantic import Field
from torch import Tensor, nn

from filterkit.filter.interfaces import DepthHead, FeatureInfo
from filterkit.registry import PluginArgs


def conv_elu(in_channels: int, out_channels: int) -> nn.Sequential:
    """3x3 convolution with reflection padding, then ELU (monodepth2's ``ConvBlock``)."""
    return nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(in_channels, out_channels, 3), nn.ELU(inplace=True))


class Float32Sigmoid(nn.Module):
    """The sigmoid in float32, also under autocast: in bfloat16 (a step of 2^-8 near 1) the far depths, at
    ``disp`` near 1, would take five values beyond 5 m, without gradient near ``D_max``."""

    def forward(self, x: Tensor) -> Tensor:
        return torch.sigmoid(x.float())


class DecoderBlock(nn.Module):
    """``second(concat(first(x), skip))``, or ``second(first(x))`` without a skip."""

    def __init__(self, first: nn.Module, second: nn.Module):
        super().__init__()
        self.first, self.second = first, second

    def forward(self, x: Tensor, skip: Tensor | None = None) -> Tensor:
        x = self.first(x)
        return self.second(x if skip is None else torch.cat([x, skip], dim=1))


class DepthDecoder(DepthHead):
    """Sigmoid disparity at strides ``stride, ..., 2, 1`` from a scene state at ``stride``."""

    class Args(PluginArgs):
        """Arguments of ``mcds_vss``.

        Attributes:
            channels: output channels of the five blocks (appendix table).
            skips: concatenate the encoder's skip of a block's stride after its upsampling (U-Net).
        """

        channels: tuple[int, ...] = Field((256, 128, 64, 32, 16), min_length=1)
        skips: bool = False

    def __init__(self, args: Args, *, feature_info: FeatureInfo):
        super().__init__()
        stride, channels = feature_info.stride, args.channels
        ups = stride.bit_length() - 1
        if stride != 2**ups or ups > len(channels):
            raise ValueError(f"depth_head mcds_vss: the state's stride must be a power of two of at most "
                             f"2**{len(channels)} (one upsampling per block), got {stride}")
        skip_of = dict(zip(feature_info.skip_strides, range(len(feature_info.skip_strides)))) if args.skips else {}
        self.blocks = nn.ModuleList()
        self.block_strides: list[int] = []
        self.block_skips: list[int | None] = []  # the index in Features.skips each block concatenates, or None
        in_ch = feature_info.channels
        for i, out_ch in enumerate(channels):
            upsample = i >= len(channels) - ups
            stride //= 2 if upsample else 1
            skip = skip_of.get(stride) if upsample else None
            first = [conv_elu(in_ch, out_ch)] + ([nn.Upsample(scale_factor=2, mode="nearest")] if upsample else [])
            second = conv_elu(out_ch + (0 if skip is None else feature_info.skip_channels[skip]), out_ch)
            self.blocks.append(DecoderBlock(nn.Sequential(*first), second))
            self.block_strides.append(stride)
            self.block_skips.append(skip)
            in_ch = out_ch
        if args.skips and not any(s is not None for s in self.block_skips):
            raise ValueError(f"depth_head mcds_vss: skips: true, but the encoder has no skip at the decoder's "
                             f"strides {self.block_strides} (its skips are at {feature_info.skip_strides})")
        # the disparity of a stride is predicted from the last block at that stride
        last = {s: i for i, s in enumerate(self.block_strides)}
        self.strides = tuple(sorted(last, reverse=True))
        self.disp_convs = nn.ModuleDict({
            str(s): nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(channels[i], 1, 3), Float32Sigmoid())
            for s, i in last.items()
        })
        self._last_block = last

    def forward(self, scene: Tensor, strides: Iterable[int], skips: tuple[Tensor, ...] = ()) -> dict[int, Tensor]:
        wanted = sorted(set(strides), reverse=True)
        if not wanted or any(s not in self.strides for s in wanted):
            raise ValueError(f"depth_head mcds_vss: strides must be a non-empty subset of {self.strides}, "
                             f"got {tuple(strides)}")
        stop = self._last_block[wanted[-1]]
        disp: dict[int, Tensor] = {}
        x = scene
        for i, block in enumerate(self.blocks[: stop + 1]):
            j = self.block_skips[i]
            if j is not None and len(skips) <= j:
                raise ValueError(f"depth_head mcds_vss: skips: true needs the frame's Features.skips (skip {j}, "
                                 f"stride {self.block_strides[i]}), got {len(skips)} skip(s)")
            x = block(x, None if j is None else skips[j])
            s = self.block_strides[i]
            if s in wanted and self._last_block[s] == i:
                disp[s] = self.disp_convs[str(s)](x)
        return disp

