"""A pose head that reads pixels only: monodepth2's pose network with the ego-motion filter's recurrent camera state.

Not the paper's pose head (that one reads ``h_{t-1}, h_t``, :mod:`pose_head`); for frames so small that the state
grid is coarse (8x16 at 64x128), where a turn moves the image by a fraction of a state cell and the rotation
predicted from ``h`` stayed near zero (docs/results.md).

* Motion encoder: the two frames (``Features.image``) concatenated and batch-normalised ("normalised inputs"),
  then stride-2 Conv + BN + ReLU layers (kernels 7, 5, 3, ...), to a coarse grid.
* Motion update: torchvision's ConvGRU (3x3) over the camera state ``c_t`` on that grid, ``c_1 = 0``.
* Ego-motion decoder: a 1x1 convolution to 6 and global average pooling, scaled by ``output_scale`` (monodepth2's
  0.01) so that training starts near the identity motion. With ``motion: vehicle`` it predicts all but ``tx``,
  which follows from the turn (:class:`filterkit.filter.interfaces.MotionModel`).
"""

from __future__ import annotations

import torch
from pydantic import Field
from torch import Tensor, nn
from torchvision.models.optical_flow.raft import ConvGRU
from torchvision.ops import Conv2dNormActivation

from filterkit.filter.interfaces import FeatureInfo, MotionModel, MotionName, PoseHead
from filterkit.filter.state import Features
from filterkit.registry import PluginArgs


class PixelMotionEncoder(nn.Module):
    """``m_t = E_mot(x_{t-1}, x_t)``: ``(B, 3, H, W)`` x 2 -> ``(B, channels[-1], H / 2^n, W / 2^n)``."""

    def __init__(self, channels: tuple[int, ...]):
        super().__init__()
        layers, c = [nn.BatchNorm2d(6)], 6
        for i, out in enumerate(channels):
            layers.append(Conv2dNormActivation(c, out, max(3, 7 - 2 * i), stride=2))
            c = out
        self.layers = nn.Sequential(*layers)

    def forward(self, previous: Features, current: Features) -> Tensor:
        if previous.image is None or current.image is None:
            raise ValueError("pose_head pixels needs the frames (Features.image, set by StructuredFilter.encode)")
        return self.layers(torch.cat([previous.image, current.image], dim=1))


class PoseVectorDecoder(nn.Module):
    """``T = D_ego(c_t)``: a 1x1 convolution to what ``motion`` predicts of ``[tx, ty, tz, rx, ry, rz]``, averaged
    over the grid, scaled, and completed by the motion model (:class:`~filterkit.filter.interfaces.MotionModel`)."""

    def __init__(self, in_channels: int, output_scale: float, motion: MotionName = "free"):
        super().__init__()
        self.motion = MotionModel(motion)
        self.conv = nn.Conv2d(in_channels, self.motion.outputs, 1)
        self.output_scale = output_scale

    def forward(self, camera: Tensor) -> Tensor:
        return self.motion(self.output_scale * self.conv(camera).mean(dim=(2, 3)))


class PixelPoseHead(PoseHead):
    """Pixel motion encoder + ConvGRU motion update + 1x1 ego-motion decoder."""

    reads_features = False

    class Args(PluginArgs):
        """Arguments of ``pixels``.

        Attributes:
            channels: output channels of the motion encoder's stride-2 layers (one halving each).
            camera_channels: channels of the camera state ``c``.
            output_scale: factor on the decoder's output.
            motion: ``free`` (monodepth2's six degrees of freedom) or ``vehicle`` (a camera on a car that does not
                skid: the translation runs along the chord of the turn; ``MotionModel``).
        """

        channels: tuple[int, ...] = Field((32, 64, 64, 128, 128), min_length=1)
        camera_channels: int = Field(128, gt=0)
        output_scale: float = Field(0.01, gt=0)
        motion: MotionName = "free"

    def __init__(self, args: Args, *, feature_info: FeatureInfo):
        super().__init__()
        self.motion_encoder = PixelMotionEncoder(args.channels)
        self.motion_update = ConvGRU(input_size=args.channels[-1], hidden_size=args.camera_channels, kernel_size=3,
                                     padding=1)
        self.ego_motion_decoder = PoseVectorDecoder(args.camera_channels, args.output_scale, args.motion)
        self.camera_channels = args.camera_channels
