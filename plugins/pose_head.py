"""The ego-motion filter of MCDS-VSS: motion encoder, motion update and ego-motion decoder (paper eq. 6, appendix).

``c_t = ConvGRU(E_mot(h_{t-1}, h_t), c_{t-1})``, ``T_{t-1 -> t} = D_ego(c_t)``.

* Motion encoder: ``concat(h_{t-1}, h_t)``, batch-normalised, then three convolutions + BN + ReLU
  (3x3 to 512, 3x3 to 512, 1x1 to 128: 4.8M parameters over 2 x 256 channels, 4.9M over 2 x 270; paper 4.8M / 5.0M).
  Normalising the input matters: the features' scale is arbitrary and, unnormalised, self-supervised pose
  learning did not start. On frames so small that the state grid is coarse, the ``pixels`` pose head
  (:mod:`pixel_pose_head`) reads the frames instead.
* Motion update: torchvision's ConvGRU (3x3) with a 256-channel camera state over 128-channel motion features
  (2.65M; paper 2.8M).
* Ego-motion decoder (appendix table "ego-motion decoder"): Conv + BN + ReLU to 256, 256, 128; Conv + Pool + ReLU
  to 128 at half the grid; a 1x1 convolution to 6 and global average pooling (1.6M). As in monodepth2 the output is
  scaled by 0.01, so training starts near the identity motion.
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


class MotionEncoder(nn.Module):
    """``m_t = E_mot(h_{t-1}, h_t)``: the ``h`` of two ``Features``, ``(B, C, h, w)`` each ->
    ``(B, channels[-1], h, w)``."""

    def __init__(self, in_channels: int, channels: tuple[int, ...], kernels: tuple[int, ...]):
        super().__init__()
        self.input_norm = nn.BatchNorm2d(2 * in_channels)
        layers, c = [], 2 * in_channels
        for out, k in zip(channels, kernels):
            layers.append(Conv2dNormActivation(c, out, k))
            c = out
        self.convs = nn.Sequential(*layers)

    def forward(self, previous: Features, current: Features) -> Tensor:
        return self.convs(self.input_norm(torch.cat([previous.h, current.h], dim=1)))


class EgoMotionDecoder(nn.Module):
    """``T = D_ego(c_t)``: ``(B, C_c, h, w)`` -> ``(B, 6)`` ``[tx, ty, tz, rx, ry, rz]``, completed by the motion
    model from what it predicts (:class:`~filterkit.filter.interfaces.MotionModel`)."""

    def __init__(self, in_channels: int, channels: tuple[int, ...], output_scale: float,
                 motion: MotionName = "free"):
        super().__init__()
        self.motion = MotionModel(motion)
        *blocks, last = channels
        layers, c = [], in_channels
        for out in blocks:
            layers.append(Conv2dNormActivation(c, out, 3))
            c = out
        layers += [nn.Conv2d(c, last, 3, padding=1), nn.MaxPool2d(2, ceil_mode=True), nn.ReLU(inplace=True),
                   nn.Conv2d(last, self.motion.outputs, 1)]
        self.layers = nn.Sequential(*layers)
        self.output_scale = output_scale

    def forward(self, camera: Tensor) -> Tensor:
        return self.motion(self.output_scale * self.layers(camera).mean(dim=(2, 3)))


class MCDSPoseHead(PoseHead):
    """Motion encoder + ConvGRU motion update + ego-motion decoder."""

    class Args(PluginArgs):
        """Arguments of ``mcds_vss``.

        Attributes:
            motion_channels: output channels of the motion encoder's three convolutions.
            motion_kernels: their kernel sizes.
            camera_channels: channels of the camera state ``c``.
            decoder_channels: channels of the ego-motion decoder's four blocks (appendix table).
            output_scale: factor on the decoder's output (small, so that the initial motion is near identity).
            motion: ``free`` (the paper's six degrees of freedom) or ``vehicle`` (a camera on a car that does not
                skid: the translation runs along the chord of the turn; ``MotionModel``).
        """

        motion_channels: tuple[int, ...] = Field((512, 512, 128), min_length=1)
        motion_kernels: tuple[int, ...] = Field((3, 3, 1), min_length=1)
        camera_channels: int = Field(256, gt=0)
        decoder_channels: tuple[int, ...] = Field((256, 256, 128, 128), min_length=2)
        output_scale: float = Field(0.01, gt=0)
        motion: MotionName = "free"

    def __init__(self, args: Args, *, feature_info: FeatureInfo):
        super().__init__()
        if len(args.motion_kernels) != len(args.motion_channels):
            raise ValueError(f"pose_head mcds_vss: motion_kernels {args.motion_kernels} must give one kernel per "
                             f"motion_channels entry {args.motion_channels}")
        self.motion_encoder = MotionEncoder(feature_info.channels, args.motion_channels, args.motion_kernels)
        self.motion_update = ConvGRU(input_size=args.motion_channels[-1], hidden_size=args.camera_channels,
                                     kernel_size=3, padding=1)
        self.ego_motion_decoder = EgoMotionDecoder(args.camera_channels, args.decoder_channels, args.output_scale,
                                                   args.motion)
        self.camera_channels = args.camera_channels
