"""What a synthetic scene is made of: oriented boxes with a class, a material and an owner.

World frame of every synthetic scene: y points down (gravity), the ground is the plane ``y = 0``, x and z span
the ground (roads run along x and along z). A camera with rotation ``Ry(yaw)`` looks level along
``(sin yaw, 0, cos yaw)`` in OpenCV axes, so a camera-to-world pose of a level camera is ``[Ry(yaw) | c]``.
Yaw increases turning right (clockwise seen from above).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class TrainId(IntEnum):
    """Cityscapes train ids of the classes the synthetic scenes contain (``255`` is ignore)."""

    ROAD = 0
    SIDEWALK = 1
    BUILDING = 2
    WALL = 3
    FENCE = 4
    POLE = 5
    TRAFFIC_LIGHT = 6
    TRAFFIC_SIGN = 7
    VEGETATION = 8
    TERRAIN = 9
    SKY = 10
    PERSON = 11
    RIDER = 12
    CAR = 13
    TRUCK = 14
    BUS = 15
    MOTORCYCLE = 17
    BICYCLE = 18


def pick_color(rng: np.random.Generator, palette: np.ndarray, spread: float) -> np.ndarray:
    """A colour of ``palette``, each channel changed by Gaussian noise of standard deviation ``spread``."""
    return np.clip(palette[rng.integers(len(palette))] + rng.normal(0.0, spread, 3), 0.02, 0.98)


class Material(IntEnum):
    """How a box surface is textured (``textures.py`` holds one shader per material)."""

    FACADE = 0
    CONCRETE = 1
    FENCE = 2
    METAL = 3
    SIGN = 4
    LIGHT = 5
    FOLIAGE = 6
    BARK = 7
    PAINT = 8
    GLASS = 9
    CLOTH = 10
    SKIN = 11


def yaw_matrix(yaw: float) -> np.ndarray:
    """``(3, 3)`` rotation ``Ry(yaw)`` about the world's (downward) y axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_x(angle: float) -> np.ndarray:
    """``(3, 3)`` rotation about the x axis (a positive camera pitch looks up)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_z(angle: float) -> np.ndarray:
    """``(3, 3)`` rotation about the z axis (camera roll)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(4, 4)`` matrix ``[[R, t], [0, 1]]``."""
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, t
    return M


@dataclass
class Boxes:
    """``N`` boxes, each rotated by a yaw about the vertical and placed in its owner's frame.

    Attributes:
        center: ``(N, 3)`` box centres (metres).
        half: ``(N, 3)`` half extents along the box's own x, y, z axes.
        yaw: ``(N,)`` rotation about the vertical (radians).
        label: ``(N,)`` uint8 :class:`TrainId`.
        material: ``(N,)`` int8 :class:`Material`.
        color: ``(N, 3)`` float32 base albedo in ``[0, 1]``.
        style: ``(N, 4)`` float32 material parameters (window spacing, floor height, ...; see ``textures.py``).
        instance: ``(N,)`` uint16 instance id ``train_id * 1000 + k`` of thing classes, 0 otherwise.
        owner: ``(N,)`` int32: 0 for the static world, ``a + 1`` for agent ``a`` (the box is then given in
            the agent's frame: origin on the ground under its centre, forward +z).
    """

    center: np.ndarray
    half: np.ndarray
    yaw: np.ndarray
    label: np.ndarray
    material: np.ndarray
    color: np.ndarray
    style: np.ndarray
    instance: np.ndarray
    owner: np.ndarray

    def __len__(self) -> int:
        return len(self.yaw)

    @staticmethod
    def concat(parts: list[Boxes]) -> Boxes:
        """All boxes of ``parts`` in one :class:`Boxes`."""
        return Boxes(**{name: np.concatenate([getattr(p, name) for p in parts]) for name in Boxes.__dataclass_fields__})


class BoxList:
    """Collects boxes one at a time and packs them into :class:`Boxes`."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def add(self, center, half, label: TrainId, material: Material, color, *, yaw: float = 0.0,
            style=(0.0, 0.0, 0.0, 0.0), instance: int = 0, owner: int = 0) -> None:
        """Appends one box (see :class:`Boxes` for the meaning of each field)."""
        self.rows.append((center, half, yaw, int(label), int(material), color, style, instance, owner))

    def pack(self) -> Boxes:
        """The collected boxes."""
        cols = list(zip(*self.rows)) if self.rows else [()] * 9
        dtypes = (np.float64, np.float64, np.float64, np.uint8, np.int8, np.float32, np.float32, np.uint16, np.int32)
        shapes = ((-1, 3), (-1, 3), (-1,), (-1,), (-1,), (-1, 3), (-1, 4), (-1,), (-1,))
        arrays = [np.asarray(c, dtype=d).reshape(s) for c, d, s in zip(cols, dtypes, shapes)]
        return Boxes(*arrays)
