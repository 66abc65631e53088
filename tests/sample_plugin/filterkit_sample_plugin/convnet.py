"""``sample_convnet``: a plain stride-8 convolutional image encoder with one stride-4 skip."""

from __future__ import annotations

from pydantic import Field
from torch import Tensor, nn

from filterkit.filter.interfaces import FeatureInfo, ImageEncoder
from filterkit.filter.state import Features
from filterkit.registry import PluginArgs


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU())


class SampleConvNet(ImageEncoder):
    """Three stride-2 convolution blocks: ``h`` at stride 8, the stride-4 activations as the skip."""

    class Args(PluginArgs):
        """Arguments of ``sample_convnet``.

        Attributes:
            width: channels of the first block; the next blocks double it.
        """

        width: int = Field(8, gt=0)

    def __init__(self, args: Args):
        super().__init__()
        w = args.width
        self.stem, self.down4, self.down8 = _block(3, w), _block(w, 2 * w), _block(2 * w, 4 * w)
        self.feature_info = FeatureInfo(channels=4 * w, stride=8, skip_channels=(2 * w,), skip_strides=(4,))

    def forward(self, images: Tensor) -> Features:
        skip = self.down4(self.stem(images))
        return Features(h=self.down8(skip), skips=(skip,), image_size=tuple(images.shape[-2:]))
