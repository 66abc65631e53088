"""Stage 1's view synthesis, both ways: at the true depth and pose each renders the anchor from an earlier and a later
source, and the backward one encodes the anchor alone when the pose head reads pixels; its smoothness term is of the
inverse depth; at several strides both terms are means over them.

The model is an oracle whose depth and ego-motion are the clip's ground truth, so what is tested is the rollout's
choice of depth, pose direction and warp, not a network.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from filterkit.data.sample import collate_clips
from filterkit.data.synthetic import SyntheticArgs, SyntheticDataset
from filterkit.data.synthetic.primitives import TrainId
from filterkit.filter.state import Depth, EgoMotion, Features
from filterkit.losses import edge_aware_smoothness
from filterkit.train.objectives import photometric, smoothness
from filterkit.train.rollout import Rollout


class GroundTruthGeometry(nn.Module):
    """Depth and camera motion from the clip; records which frames it was asked to encode."""

    def __init__(self, clip, reads_features: bool):
        super().__init__()
        self.clip, self.encoded = clip, []
        self.pose_head = SimpleNamespace(reads_features=reads_features)

    def frame(self, image: Tensor) -> int:
        return next(i for i in range(self.clip.images.shape[1]) if torch.equal(image, self.clip.images[:, i]))

    def encode(self, images: Tensor) -> Features:
        self.encoded.append(self.frame(images))
        return Features(h=images[:, :0], image_size=tuple(images.shape[-2:]), image=images)

    def estimate_depth(self, scene: Tensor, features: Features, strides) -> Depth:
        depth = self.clip.depth[:, self.frame(features.image)]
        return Depth({1: 1.0 / depth}, {1: depth})

    def estimate_ego_motion(self, previous: Features, current: Features, camera=None) -> EgoMotion:
        poses = self.clip.poses  # camera to world
        T = torch.linalg.inv(poses[:, self.frame(current.image)]) @ poses[:, self.frame(previous.image)]
        return EgoMotion(torch.zeros(T.shape[0], 6), T, None)


@pytest.fixture(scope="module")
def clip():
    clean = {"exposure": 0.0, "white_balance": 0.0, "noise": 0.0, "blur_probability": 0.0, "glitch_probability": 0.0}
    args = SyntheticArgs(size=(64, 128), sequences={"val": 1}, frames_per_sequence=8, nuisance=clean)
    return collate_clips([SyntheticDataset(args, split="val", offsets=[-2, 0, 2])[1]])


@pytest.mark.parametrize("view_synthesis", ["forward", "backward"])
def test_both_view_syntheses_render_the_anchor_from_either_side_at_the_true_geometry(clip, view_synthesis):
    r = Rollout(GroundTruthGeometry(clip, reads_features=False), clip, [-2, 0, 2], view_synthesis=view_synthesis)
    anchor = clip.images[:, 1]
    static = ~clip.moving[:, 1] & (clip.labels[:, 1, None] != TrainId.SKY)
    for s in r.sources:
        warped, valid = r.synthesised_anchor(s)
        keep = static & (valid > 0)
        error = (warped - anchor).abs().mean(1, keepdim=True)[keep]
        unwarped = (clip.images[:, s] - anchor).abs().mean(1, keepdim=True)[keep]
        # measured, either way, source before / after the anchor: 0.98-1.0 / 0.87 of the static pixels covered;
        # L1 per channel median 0.0048 / 0.0032 against 0.013-0.014 unwarped, mean 0.012 / 0.015 against 0.041 / 0.037
        assert keep.sum() > 0.8 * static.sum()
        assert error.median() < 0.45 * unwarped.median()
        assert error.mean() < 0.5 * unwarped.mean()


def test_backward_view_synthesis_encodes_only_the_anchor_for_a_pixel_pose_head(clip):
    for reads_features, encoded in ((False, [1]), (True, [0, 1, 2])):
        model = GroundTruthGeometry(clip, reads_features)
        r = Rollout(model, clip, [-2, 0, 2], view_synthesis="backward")
        for s in r.sources:
            r.synthesised_anchor(s)
        assert sorted(set(model.encoded)) == encoded
    model = GroundTruthGeometry(clip, reads_features=False)
    r = Rollout(model, clip, [-2, 0, 2], view_synthesis="forward")
    for s in r.sources:
        r.synthesised_anchor(s)
    assert sorted(set(model.encoded)) == [0, 2]  # the forward warp splats each source with its own depth


class ScaledGeometry(GroundTruthGeometry):
    """The ground truth times ``scale``, with the decoder's sigmoid ``sigma`` of the paper's depth equation."""

    def __init__(self, clip, scale: float):
        super().__init__(clip, reads_features=False)
        self.scale = scale

    def estimate_depth(self, scene: Tensor, features: Features, strides) -> Depth:
        depth = self.scale * self.clip.depth[:, self.frame(features.image)].clamp(1.0, 50.0)
        sigma = (1 / 0.1 - 1 / depth) / (1 / 0.1 - 1 / 100.0)  # 1/D = 1/D_min + (1/D_max - 1/D_min) sigma
        return Depth({1: sigma}, {1: depth})


def test_smoothness_is_of_the_mean_normalised_inverse_depth_and_blind_to_its_scale(clip):
    terms = []
    for scale in (1.0, 2.0):
        r = Rollout(ScaledGeometry(clip, scale), clip, [-2, 0, 2], view_synthesis="backward")
        terms.append(smoothness(r))
    inverse = 1 / clip.depth[:, 1].clamp(1.0, 50.0)
    torch.testing.assert_close(terms[0], edge_aware_smoothness(inverse, clip.images[:, 1]))
    torch.testing.assert_close(terms[1], terms[0])  # of the sigmoid it would halve


class PlaneGeometry(GroundTruthGeometry):
    """At stride 4, an inverse depth affine in the image column, sampled at the centres of the 4x4 cells."""

    def estimate_depth(self, scene: Tensor, features: Features, strides) -> Depth:
        B, _, H, W = features.image.shape
        centres = 4 * torch.arange(W // 4, dtype=torch.float32) + 1.5
        depth = (1 / (0.05 + 0.002 * centres)).expand(B, 1, H // 4, W // 4)
        return Depth({4: 1 / depth}, {4: depth})


def test_a_coarse_strides_inverse_depth_is_upsampled_bilinearly_to_the_image(clip):
    r = Rollout(PlaneGeometry(clip, reads_features=False), clip, [-2, 0, 2], view_synthesis="backward",
                synthesis_strides=(4,))
    depth = r.synthesis_depth(r.anchor, 4)
    assert depth.shape == (1, 1, 64, 128)
    columns = torch.arange(128, dtype=torch.float32)
    inside = slice(2, 126)  # beyond the outer cell centres bilinear upsampling extends the border value
    torch.testing.assert_close(1 / depth[..., inside], (0.05 + 0.002 * columns[inside]).expand(1, 1, 64, 124))


class PooledGeometry(GroundTruthGeometry):
    """The ground truth at every stride asked for: its inverse average-pooled, as a depth decoder's coarser levels."""

    def estimate_depth(self, scene: Tensor, features: Features, strides) -> Depth:
        inverse = 1 / self.clip.depth[:, self.frame(features.image)].clamp(1.0, 50.0)
        depth = {s: 1 / F.avg_pool2d(inverse, s) for s in strides}
        return Depth({s: 1 / d for s, d in depth.items()}, depth)


def test_multi_scale_terms_are_the_means_of_each_strides_depth_upsampled_to_the_image(clip):
    def term(loss, strides):
        torch.manual_seed(0)  # the same tie noise of the auto-masking
        model = PooledGeometry(clip, reads_features=False)
        return loss(Rollout(model, clip, [-2, 0, 2], view_synthesis="backward", synthesis_strides=strides))

    both, fine, rough = term(photometric, (1, 4)), term(photometric, (1,)), term(photometric, (4,))
    torch.testing.assert_close(both, (fine + rough) / 2)
    assert fine < rough  # the upsampled coarse depth renders the anchor worse
    both, fine, rough = term(smoothness, (1, 4)), term(smoothness, (1,)), term(smoothness, (4,))
    torch.testing.assert_close(both, (fine + rough) / 2)
    pooled = 1 / F.avg_pool2d(1 / clip.depth[:, 1].clamp(1.0, 50.0), 4)
    torch.testing.assert_close(rough, edge_aware_smoothness(1 / pooled, F.avg_pool2d(clip.images[:, 1], 4)) / 4)
