"""The parts of the synthetic scenes: lane paths, driving, patterns, nuisance, culling and scene content."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from filterkit.data.synthetic import Nuisance, Renderer, cityscapes_intrinsics, make_scene
from filterkit.data.synthetic.noise import band, bilinear, noise, pyramid, stripes
from filterkit.data.synthetic.nuisance import apply_nuisance, motion_blur
from filterkit.data.synthetic.paths import STEP, Grid, lane_path
from filterkit.data.synthetic.primitives import TrainId
from filterkit.data.synthetic.render import NEAR
from filterkit.data.synthetic.scene import Instances
from filterkit.data.synthetic.trajectory import Driving, Mount, camera_poses, drive
from filterkit.geometry import pose_mat_to_vec, vehicle_pose_vec

GRID = Grid((70.0, 80.0), 8.4, 3.5, 6.0)  # turns start a = 8.4 + 6 = 14.4 m before an intersection's centre


def test_a_right_turn_follows_the_curb_arc_into_the_right_lane_of_the_cross_street():
    path = lane_path(GRID, (0, 0), 0, 30.0, 1.6, [1])  # heading +z, right turn towards +x
    steps = np.linalg.norm(np.diff(path.xz, axis=0), axis=1)
    assert steps.max() <= STEP + 1e-9  # continuous
    motion = np.arctan2(*np.diff(path.xz, axis=0).T)  # yaw of the direction of travel
    assert np.abs(motion - path.yaw[:-1]).max() < 0.01
    assert path.curvature.max() == pytest.approx(1 / (14.4 - 1.6))
    assert path.xz[0].tolist() == [1.6, -30.0] and path.yaw[-1] == pytest.approx(np.pi / 2)
    assert path.xz[-1, 1] == pytest.approx(-1.6)  # the right lane of a road heading +x is at z = -offset


def test_a_left_turn_crosses_the_intersection_on_the_wider_arc():
    path = lane_path(GRID, (0, 0), 0, 30.0, 1.6, [-1])
    assert path.curvature.min() == pytest.approx(-1 / (14.4 + 1.6))
    assert path.yaw[-1] == pytest.approx(-np.pi / 2) and path.xz[-1, 1] == pytest.approx(1.6)


def test_a_lane_change_moves_the_offset_by_a_smooth_step():
    path = lane_path(GRID, (0, 0), 0, 60.0, 1.6, [0], lane_change=(5.0, 25.0, 4.8))
    xz, yaw, _ = path.at(np.array([0.0, 17.5, 40.0]))
    assert xz[:, 0] == pytest.approx([1.6, 3.2, 4.8])
    assert yaw[1] == pytest.approx(np.arctan(1.5 * 3.2 / 25.0))  # steepest in the middle of the change
    assert np.abs(np.diff(path.yaw)).max() < 2e-3  # the heading turns by at most 6 * 3.2 / 25^2 rad/m


def test_driving_slows_for_curves_stops_in_its_window_and_has_bounded_jerk():
    path = lane_path(GRID, (0, 0), 0, 60.0, 1.6, [1], min_length=200.0)
    times = np.arange(0, 15.0, 0.01)
    how = Driving(cruise=10.0, start_speed=10.0, stops=((10.0, 5.0),), lateral_accel=2.0)
    s, v, a = drive(path, times, how)
    in_curve = np.abs(path.at(s)[2]) > 0
    assert v[in_curve].max() < np.sqrt(2.0 * 12.8) + 0.05  # lateral acceleration v^2 / R below its limit
    assert v[(times > 14.0)].max() < 0.01  # stopped
    assert np.abs(np.diff(a)).max() <= how.jerk * 0.01 + 1e-9
    assert np.all(np.diff(s) >= 0)


def test_camera_poses_are_rigid_level_on_average_and_turn_at_the_path_yaw_rate():
    path = lane_path(GRID, (0, 0), 0, 20.0, 1.6, [1], min_length=100.0)
    times = np.arange(60) / 17.0
    poses = camera_poses(path, times, Driving(5.0, 5.0), Mount(height=1.4))
    R = poses[:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12)
    assert np.abs(poses[:, 1, 3] + 1.4).max() <= 0.0100001  # height 1.4 m, bounce 1 cm (y points down)
    relative = np.linalg.inv(poses[1:]) @ poses[:-1]
    angle = np.degrees(np.arccos(np.clip((np.trace(relative[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert angle.max() > 1.0  # degrees per frame in the turn (v / R = 4.4 m/s / 12.8 m = 1.2 deg per frame)


def test_the_camera_moves_as_a_car_does_along_the_chord_of_its_turns():
    """The pose heads' ``motion: vehicle`` model (``tx = tz tan(ry / 2)``) holds for the synthetic drives."""
    camera = make_scene(2, 30).camera  # a drive through a turn of up to 1.5 degrees per frame
    vec = pose_mat_to_vec(torch.from_numpy(np.linalg.inv(camera[1:]) @ camera[:-1]))
    sideways = vec[:, 0].abs()
    assert vec[:, 4].abs().max().rad2deg() > 1.0 and sideways.max() > 0.005  # metres per frame
    assert (vehicle_pose_vec(vec[:, 1:])[:, 0] - vec[:, 0]).abs().max() < 0.1 * sideways.max()


def test_stripes_and_band_are_box_filters():
    x = np.linspace(0.005, 2.995, 300)  # no sample on an edge
    sharp = stripes(x, 1.0, 0.25, np.full_like(x, 1e-6))
    assert np.array_equal(sharp > 0.5, (x % 1.0) < 0.25)
    assert stripes(x, 1.0, 0.25, np.full_like(x, 1.0)) == pytest.approx(0.25, abs=1e-6)  # one period: the duty
    samples = np.linspace(-0.2, 0.2, 4001)  # numerical box filter of width 0.4 at x = 0.1
    assert stripes(np.array([0.1]), 1.0, 0.25, np.array([0.4]))[0] == pytest.approx(
        ((((0.1 + samples) % 1.0) < 0.25).mean()), abs=1e-3)
    assert band(np.array([0.0, 1.0, 2.0]), 0.5, 1.5, np.full(3, 1.0)).tolist() == [0.0, 1.0, 0.0]
    assert band(np.array([0.5]), 0.5, 1.5, np.array([1.0]))[0] == pytest.approx(0.5)


def test_bilinear_is_exact_on_affine_images_and_noise_averages_out_at_coarse_levels():
    v, u = np.mgrid[0:8, 0:8].astype(np.float32)
    image = 2.0 * u + 3.0 * v + 1.0
    x, y = np.array([1.25, 6.5]), np.array([2.75, 0.5])
    assert bilinear(image, x, y) == pytest.approx(2.0 * x + 3.0 * y + 1.0)
    values, offsets = pyramid()
    tile_mean = values[: offsets[1]].mean()
    u = np.random.default_rng(0).uniform(0, 100, 50)
    assert noise(u, u * 0.5, 0.04, np.full(50, 1e3)) == pytest.approx(tile_mean, abs=1e-4)
    fine = noise(u, u * 0.5, 0.04, np.full(50, 1e-4))
    assert 0.0 <= fine.min() and fine.max() <= 1.0 and fine.std() > 0.05


def test_nuisance_off_is_plain_quantisation_and_on_flickers_frame_to_frame():
    rng = np.random.default_rng(1)
    clean = rng.uniform(0.1, 0.9, (8, 16, 3)).astype(np.float32)
    flow = np.zeros((8, 16, 2), np.float32)
    off = Nuisance(exposure=0, white_balance=0, noise=0, blur_probability=0, glitch_probability=0)
    assert np.array_equal(apply_nuisance(clean, flow, off, 0, 0), np.rint(clean * 255).astype(np.uint8))
    assert np.allclose(motion_blur(clean, flow, 1.0), clean, atol=1e-6)
    grey = np.full((4, 4, 3), 0.4, np.float32)
    flicker = Nuisance(exposure=0.15, white_balance=0, noise=0, blur_probability=0, glitch_probability=0)
    means = np.array([apply_nuisance(grey, flow[:4, :4], flicker, 3, t).mean() for t in range(300)])
    assert np.log(means).std() == pytest.approx(0.15, abs=0.02)
    glitches = Nuisance(exposure=0, white_balance=0, noise=0, blur_probability=0, glitch_probability=1.0)
    means = np.array([apply_nuisance(grey, flow[:4, :4], glitches, 3, t).mean() for t in range(20)])
    assert np.abs(np.log(means / (0.4 * 255))) == pytest.approx(0.5, abs=0.01)  # an exposure jump up or down
    on = Nuisance()
    assert np.array_equal(apply_nuisance(clean, flow, on, 3, 7), apply_nuisance(clean, flow, on, 3, 7))
    assert not np.array_equal(apply_nuisance(clean, flow, on, 3, 7), apply_nuisance(clean, flow, on, 3, 8))


def test_motion_blur_smears_along_the_flow():
    image = np.zeros((4, 32, 3), np.float32)
    image[:, 16:] = 1.0
    flow = np.zeros((4, 32, 2), np.float32)
    flow[..., 0] = 6.0
    row = motion_blur(image, flow, 1.0)[0, :, 0]
    assert row[:12].max() == 0.0 and row[21:].min() == 1.0  # taps at -3 .. 3 pixels
    assert np.all(np.diff(row) >= 0) and 0.4 < row[16] < 0.6


def test_drives_that_brake_stand_still_before_the_sequence_ends():
    stopping = 0
    for seed in range(60):
        ground = make_scene(seed, 30).camera[:, [0, 2], 3]  # the camera's track on the road (no bounce)
        speed = np.linalg.norm(np.diff(ground, axis=0), axis=1) * 17.0
        stopping += bool(speed[0] > 1.0 and speed[-3:].max() == 0.0)
    assert stopping >= 4  # 12 % of the drives brake to a stop (measured 9 of 60); none did within 30 frames before


def test_instance_ids_count_the_road_users_of_each_class_from_1():
    scene, classes = make_scene(5, 4), 0
    for label in np.unique(scene.boxes.label[scene.boxes.instance > 0]).tolist():
        ids = np.unique(scene.boxes.instance[scene.boxes.label == label])
        assert ids.tolist() == list(range(label * 1000 + 1, label * 1000 + len(ids) + 1)), TrainId(label).name
        classes += 1
    assert classes >= 3
    ids = Instances()
    assert [ids(TrainId.CAR) for _ in range(999)][-1] == 13999
    with pytest.raises(ValueError, match="more than 999 instances of car in one scene"):
        ids(TrainId.CAR)
    with pytest.raises(ValueError, match="t: expected 0 <= t < 4"):
        Renderer(scene, cityscapes_intrinsics((8, 16)), (8, 16)).frame(4)


def test_culling_never_changes_what_a_ray_hits():
    scene = make_scene(4, 2)
    size = (12, 24)
    renderer = Renderer(scene, cityscapes_intrinsics(size), size)
    P = scene.camera[0]
    d = (P[:3, :3] @ renderer.rays.astype(np.float64))
    depth, _ = renderer.cast_boxes(0, P, d.astype(np.float32))
    centre, yaw = scene.world_boxes(0)
    best = np.full(d.shape[1], np.inf)
    for k in range(len(yaw)):  # every ray against every box, no culling
        c, s = np.cos(yaw[k]), np.sin(yaw[k])
        R = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
        o, dl = R @ (P[:3, 3] - centre[k]), R @ d
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-scene.boxes.half[k][:, None] - o[:, None]) / dl, (scene.boxes.half[k][:, None] - o[:, None]) / dl
        enter, leave = np.minimum(t1, t2).max(0), np.maximum(t1, t2).min(0)
        best = np.where((enter <= leave) & (enter > NEAR), np.minimum(best, enter), best)
    assert np.isfinite(best).mean() > 0.4
    assert np.allclose(depth, best, rtol=1e-4, equal_nan=False)


def test_scenes_hold_every_class_and_drives_that_turn_stop_and_cruise():
    labels, turning, slowest, mean = set(), [], [], []
    for seed in range(12):
        scene = make_scene(seed, 30)
        labels |= set(np.unique(scene.boxes.label).tolist())
        relative = np.linalg.inv(scene.camera[1:]) @ scene.camera[:-1]
        trace = np.trace(relative[:, :3, :3], axis1=1, axis2=2)
        turning.append(np.degrees(np.arccos(np.clip((trace - 1) / 2, -1, 1))).max())
        speed = np.linalg.norm(relative[:, :3, 3], axis=1) * 17.0
        slowest.append(speed.min())
        mean.append(speed.mean())
        if seed < 4:
            frame = Renderer(scene, cityscapes_intrinsics((32, 64)), (32, 64)).frame(0)
            labels |= set(np.unique(frame.semantic).tolist())
    assert labels == {int(c) for c in TrainId}  # every class but train (16)
    assert max(turning) > 2.0  # degrees per frame at a corner (measured 2.5)
    assert min(slowest) < 0.1  # m/s: some drives stand still
    assert sum(m > 4.0 for m in mean) >= 4  # the drives that cruise (5 of these 12; 7 brake or start up)
