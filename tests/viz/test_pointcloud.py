"""Point clouds: back-projection of a known plane and the PLY file written."""

import numpy as np
import pytest
import torch

from filterkit.viz import point_cloud, write_ply

K = torch.tensor([[10.0, 0.0, 1.5], [0.0, 10.0, 1.0], [0.0, 0.0, 1.0]])


def read_ply(path):
    data = path.read_bytes()
    header, body = data.split(b"end_header\n", 1)
    count = int(next(line for line in header.decode().splitlines() if line.startswith("element vertex")).split()[2])
    vertex = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    return header.decode(), np.frombuffer(body, dtype=vertex, count=count)


def test_a_fronto_parallel_plane_back_projects_to_z_equal_depth():
    depth = torch.full((1, 3, 4), 2.0)
    colors = np.arange(36, dtype=np.uint8).reshape(3, 4, 3)
    points, cols = point_cloud(depth, K, colors)
    assert points.shape == (12, 3) and (points[:, 2] == 2.0).all()
    # pixel (u=3, v=0): x = (3 - 1.5) / 10 * 2, y = (0 - 1) / 10 * 2
    assert points[3].tolist() == pytest.approx([0.3, -0.2, 2.0])
    assert (cols == colors.reshape(-1, 3)).all()


def test_left_out_pixels_are_dropped_and_stride_subsamples():
    depth = torch.tensor([[[1.0, 50.0], [2.0, 3.0]]])
    colors = np.arange(12, dtype=np.uint8).reshape(2, 2, 3)
    sky = np.array([[False, True], [False, False]])
    points, cols = point_cloud(depth, K, colors, keep=~sky)
    assert points[:, 2].tolist() == [1.0, 2.0, 3.0] and cols.tolist() == [[0, 1, 2], [6, 7, 8], [9, 10, 11]]
    points, _ = point_cloud(depth, K, colors, stride=2)
    assert points[:, 2].tolist() == [1.0]
    assert point_cloud(depth, K, colors, keep=~sky, stride=2)[0][:, 2].tolist() == [1.0]
    depth[0, 0, 1] = float("inf")  # nothing left out: only what is infinitely far is not written
    assert sorted(point_cloud(depth, K, colors)[0][:, 2].tolist()) == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match=r"keep: expected shape \(2, 2\), got \(2, 3\)"):
        point_cloud(depth, K, colors, keep=np.ones((2, 3), bool))


def test_write_ply_round_trip(tmp_path):
    points = np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.5]], dtype=np.float32)
    colors = np.array([[255, 0, 0], [0, 128, 255]], dtype=np.uint8)
    write_ply(tmp_path / "cloud.ply", points, colors)
    header, vertices = read_ply(tmp_path / "cloud.ply")
    assert "format binary_little_endian 1.0" in header and "element vertex 2" in header
    assert np.stack([vertices[a] for a in "xyz"], 1).tolist() == points.tolist()
    assert np.stack([vertices[c] for c in ("red", "green", "blue")], 1).tolist() == colors.tolist()


def test_bad_shapes_are_reported():
    with pytest.raises(ValueError, match="colors: expected shape"):
        point_cloud(torch.ones(1, 2, 2), K, np.zeros((3, 2, 3), np.uint8))
