"""The synthetic ground truth is self-consistent: flow, residual flow, depth, poses and images agree.

Measured on noise-free renders of scene 5 at 128 x 256 (the camera drives at 5.6 m/s, 9 % of the pixels belong to
moving road users), frames 0 to 3.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from filterkit.data.synthetic import Renderer, SyntheticArgs, SyntheticDataset, cityscapes_intrinsics, make_scene
from filterkit.data.synthetic.primitives import TrainId
from filterkit.geometry import backward_warp, rigid_flow
from filterkit.losses import photometric_error

SIZE = (128, 256)
FRAMES = 4


@pytest.fixture(scope="module")
def rendered():
    scene = make_scene(5, FRAMES)
    K = cityscapes_intrinsics(SIZE)
    frames = [Renderer(scene, K, SIZE).frame(t) for t in range(FRAMES)]
    return scene, K, frames


def tensor(a: np.ndarray) -> torch.Tensor:
    """``(H, W)`` -> ``(1, 1, H, W)``, ``(H, W, C)`` -> ``(1, C, H, W)``."""
    t = torch.from_numpy(np.ascontiguousarray(a)).float()
    return t[None, None] if t.dim() == 2 else t.permute(2, 0, 1)[None]


def relative_pose(scene, t: int) -> torch.Tensor:
    """``T_t_to_{t+1} = inv(P_{t+1}) P_t`` of camera-to-world poses."""
    return torch.from_numpy(np.linalg.inv(scene.camera[t + 1]) @ scene.camera[t]).float()[None]


def visible_next(frame, next_frame) -> np.ndarray:
    """Pixels whose point lands inside the next frame unoccluded: its disparity there is the next frame's.

    Disparity is compared rather than depth because it is affine in the pixel coordinates on a plane, so its
    bilinear samples are exact away from depth edges.
    """
    there, valid = backward_warp(tensor(1.0 / next_frame.depth), tensor(frame.flow))
    there, valid = there[0, 0].numpy(), valid[0, 0].numpy() > 0
    return valid & (np.abs(1.0 / frame.next_depth - there) < 0.01 * there)


def test_rigid_flow_equals_gt_flow_on_static_pixels_and_differs_by_the_residual_on_moving_ones(rendered):
    scene, K, frames = rendered
    Kt = torch.from_numpy(K).float()[None]
    for t in range(FRAMES - 1):
        f = frames[t]
        rigid = rigid_flow(tensor(f.depth), relative_pose(scene, t), Kt)[0].permute(1, 2, 0).numpy()
        static, moving = ~f.moving, f.moving
        assert moving.mean() > 0.05  # measured 9 %
        assert np.abs(f.flow - rigid)[static].max() < 1e-3  # pixels; measured 6e-5
        assert np.abs(f.residual_flow[static]).max() == 0.0
        assert np.abs(f.flow - rigid - f.residual_flow)[moving].max() < 1e-3  # measured 6e-5
        residual = np.linalg.norm(f.residual_flow[moving], axis=-1)
        assert residual.mean() > 1.0  # the agents really move (measured 6-7 px per frame)
        assert set(np.unique(f.instance[moving] // 1000)) <= {int(c) for c in TrainId if c >= TrainId.PERSON}


def test_warping_the_next_frame_back_by_the_gt_flow_reproduces_the_frame(rendered):
    _, _, frames = rendered
    for t in range(FRAMES - 1):
        f, g = frames[t], frames[t + 1]
        warped, valid = backward_warp(tensor(g.rgb), tensor(f.flow))
        mask = visible_next(f, g) & (valid[0, 0].numpy() > 0)
        error = np.abs(warped[0].permute(1, 2, 0).numpy() - f.rgb).mean(-1)[mask]
        unwarped = np.abs(g.rgb - f.rgb).mean(-1)[mask]
        # measured for t = 0, 1, 2: visible 0.90; mean L1 (per channel, on [0, 1]) 0.0035-0.0044 against
        # 0.024-0.032 unwarped (ratio 0.11-0.18); median 0.0008-0.0014 against 0.011-0.013 (ratio 0.06-0.13)
        assert mask.mean() > 0.85
        assert error.mean() < 0.006
        assert error.mean() < 0.25 * unwarped.mean()
        assert np.median(error) < 0.25 * np.median(unwarped)


def test_road_points_lifted_with_depth_and_pose_lie_on_the_ground_plane(rendered):
    scene, K, frames = rendered
    H, W = SIZE
    v, u = np.mgrid[0:H, 0:W]
    rays = np.linalg.inv(K) @ np.stack((u.ravel(), v.ravel(), np.ones(H * W)))
    for t, f in enumerate(frames):
        road = (f.semantic == TrainId.ROAD).ravel()
        points = scene.camera[t][:3, :3] @ (rays * f.depth.ravel()) + scene.camera[t][:3, 3:]
        assert road.mean() > 0.2
        assert np.abs(points[1, road]).max() < 1e-4  # metres off the plane y = 0; measured 4e-7


def test_depth_moved_by_the_pose_is_the_next_frames_depth(rendered):
    scene, K, frames = rendered
    H, W = SIZE
    v, u = np.mgrid[0:H, 0:W]
    rays = np.linalg.inv(K) @ np.stack((u.ravel(), v.ravel(), np.ones(H * W)))
    for t in range(FRAMES - 1):
        f, g = frames[t], frames[t + 1]
        static = ~f.moving & (f.semantic != TrainId.SKY)
        T = np.linalg.inv(scene.camera[t + 1]) @ scene.camera[t]
        z_next = (T[2, :3] @ (rays * f.depth.ravel()) + T[2, 3]).reshape(H, W)  # z of each point in camera t + 1
        moved = rigid_flow(tensor(f.depth), relative_pose(scene, t), torch.from_numpy(K).float()[None])
        there, valid = backward_warp(tensor(1.0 / g.depth), moved)  # the next frame's disparity where it lands
        relative = np.abs(there[0, 0].numpy() * z_next - 1.0)[static & (valid[0, 0].numpy() > 0)]
        assert np.median(relative) < 1e-5  # measured 1e-7 (float32)
        assert np.mean(relative < 0.01) > 0.9  # measured 0.95; the rest: occluded in the next frame or at depth edges


def test_the_photometric_objective_of_self_supervision_is_lowest_at_the_true_geometry():
    """With the default camera nuisance, warping by the true depth and pose beats a depth 20 % off, on average and
    on most frame pairs, and far beats not warping: what stage 1 learns from is in the data."""
    args = SyntheticArgs(size=(96, 192), sequences={"val": 4}, frames_per_sequence=6)
    dataset = SyntheticDataset(args, split="val", offsets=[0, 1])
    errors = []
    for i in range(0, len(dataset), 2):
        clip = dataset[i]
        T = (torch.linalg.inv(clip.poses[1]) @ clip.poses[0])[None]
        target, source = clip.images[:1], clip.images[1:]
        static = ~clip.moving[:1] & (clip.labels[:1, None] != TrainId.SKY)
        row = []
        for scale in (1.0, 0.8, 1.25):
            warped, valid = backward_warp(source, rigid_flow(clip.depth[:1] * scale, T, clip.K[None]))
            row.append(photometric_error(warped, target)[static & (valid > 0)].mean().item())
        row.append(photometric_error(source, target)[static].mean().item())
        errors.append(row)
    true, smaller, larger, unwarped = np.array(errors).T
    # measured over the 10 pairs: 0.079 (true) against 0.086 (0.8x depth), 0.085 (1.25x) and 0.156 (no warp);
    # the true geometry wins on all 10
    assert true.mean() < smaller.mean() and true.mean() < larger.mean()
    assert np.mean((true < smaller) & (true < larger)) > 0.8
    assert true.mean() < 0.7 * unwarped.mean()


def test_the_flow_into_the_exactly_ego_warped_frame_is_the_object_motion(rendered):
    """With the true depth and camera motion the ego warp leaves only the agents' own motion: the ``ground_truth``
    teacher's flow into the warped frame (``source_warp``) equals its ``residual_flow``, and a wrong depth leaves a
    misalignment on the static scene as well."""
    from filterkit.data.sample import Clip
    from filterkit.registry import build

    scene, K, frames = rendered
    f, g = frames[1], frames[2]
    Kt = torch.from_numpy(K).float()[None]
    two = lambda a, b: torch.cat([tensor(a), tensor(b)])[None]  # noqa: E731  (1, 2, C, H, W)
    clip = Clip(images=two(f.rgb, g.rgb), K=Kt, labels=torch.zeros(1, 2, *SIZE, dtype=torch.long),
                label_mask=torch.zeros(1, 2, dtype=torch.bool), frame_ids=torch.tensor([[1, 2]]),
                flow=two(f.flow, g.flow), residual_flow=two(f.residual_flow, g.residual_flow))
    flow, residual = (build("flow_teachers", "ground_truth", {"kind": kind}) for kind in ("flow", "residual_flow"))
    images = clip.images[:, 0], clip.images[:, 1]
    object_motion = residual(*images, clip=clip, pair=(0, 1))
    whole = flow(*images, clip=clip, pair=(0, 1))
    ego = rigid_flow(tensor(f.depth), relative_pose(scene, 1), Kt)
    left = flow(*images, clip=clip, pair=(0, 1), source_warp=ego)
    moving_next = backward_warp(tensor(f.moving.astype(np.float32)), whole, mode="nearest")[0][0, 0] > 0.5
    error = (left - object_motion).norm(dim=1)[0]
    # measured: median 5e-6 / 95th percentile 2e-5 px (up to 9 px at occlusion edges); agents move 6.5 px per frame
    assert error.quantile(0.95) < 0.01
    assert object_motion.norm(dim=1)[0][moving_next].median() > 3.0
    assert residual(*images, clip=clip, pair=(0, 1), source_warp=ego).equal(object_motion)  # the residual of the truth
    off = flow(*images, clip=clip, pair=(0, 1),
               source_warp=rigid_flow(1.25 * tensor(f.depth), relative_pose(scene, 1), Kt))
    assert (off - object_motion).norm(dim=1)[0][~moving_next].median() > 0.1  # measured 0.21 px
