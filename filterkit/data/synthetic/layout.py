"""The static city: building rows with gaps, walls, fences and hedges, street furniture and parked cars.

Every block of the street grid (``paths.Grid``) is a lot bordered by sidewalks. Along each of its four sides a row
of buildings (facades with windows) alternates with gaps that hold a wall, a fence, a hedge or nothing; a lower
backdrop building fills the middle of the lot so that gaps show depth. The sidewalk carries street lamps, trees,
traffic signs and, near intersections, traffic lights; the parking strip along the curb holds parked cars.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from filterkit.data.synthetic.paths import Grid
from filterkit.data.synthetic.primitives import BoxList, Material, TrainId, pick_color

FACADE_COLORS = np.array([[0.72, 0.66, 0.55], [0.62, 0.62, 0.60], [0.60, 0.36, 0.28], [0.78, 0.70, 0.48],
                          [0.84, 0.82, 0.78], [0.50, 0.56, 0.62], [0.55, 0.48, 0.40]])
WALL_COLORS = np.array([[0.64, 0.63, 0.60], [0.70, 0.64, 0.54], [0.56, 0.38, 0.30], [0.48, 0.48, 0.47]])


#: How much the colours of buildings and walls vary around their palettes.
SPREAD = 0.06


class Side:
    """One side of a lot: ``origin`` corner, unit ``along`` the side, unit ``inward`` normal, ``length``.

    A point ``(c, n, y)`` of the side frame is ``origin + c * along + n * inward`` at height ``y`` (negative is up).
    The sidewalk is ``n`` in ``[-sidewalk, 0]``, the road beyond it.
    """

    def __init__(self, origin: np.ndarray, along: np.ndarray, inward: np.ndarray, length: float):
        self.origin, self.along, self.inward, self.length = origin, along, inward, length
        self.yaw = float(np.arctan2(-along[1], along[0]))  # boxes' local x runs along the side
        self.heading = float(np.arctan2(along[0], along[1]))  # a vehicle's local z runs along the side

    def point(self, c: float, n: float, y: float) -> np.ndarray:
        """``(3,)`` world point of side coordinates ``(c, n, y)``."""
        xz = self.origin + c * self.along + n * self.inward
        return np.array([xz[0], y, xz[1]])


def lot_sides(grid: Grid, i: int, j: int) -> list[Side]:
    """The four sides of block ``(i, j)``'s lot (the block inside its sidewalks), counter-clockwise."""
    inset = grid.half_width + grid.sidewalk
    x0, z0 = i * grid.spacing[0] + inset, j * grid.spacing[1] + inset
    x1, z1 = (i + 1) * grid.spacing[0] - inset, (j + 1) * grid.spacing[1] - inset
    corners = [np.array(c) for c in ((x0, z0), (x1, z0), (x1, z1), (x0, z1))]
    sides = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        along = (b - a) / np.linalg.norm(b - a)
        sides.append(Side(a, along, np.array([-along[1], along[0]]), float(np.linalg.norm(b - a))))
    return sides


def building_row(boxes: BoxList, side: Side, rng: np.random.Generator, height_scale: float) -> None:
    """Buildings along ``side`` with gaps that hold a wall, a fence, a hedge or nothing.

    The row keeps 0.5 m clear of both ends, so that no facade is coplanar with the front of the perpendicular row.
    """
    c = rng.uniform(0.5, 5.0)
    while c < side.length - 4.0:
        if rng.random() < 0.75:
            width = min(rng.uniform(8.0, 24.0), side.length - 0.5 - c)
            depth, height = rng.uniform(8.0, 16.0), height_scale * rng.uniform(6.0, 22.0)
            setback = 0.0 if rng.random() < 0.6 else rng.uniform(1.0, 4.0)
            style = (rng.uniform(2.0, 3.5), rng.uniform(2.8, 3.6), rng.uniform(0.35, 0.65), rng.integers(3))
            boxes.add(side.point(c + width / 2, setback + depth / 2, -height / 2), (width / 2, height / 2, depth / 2),
                      TrainId.BUILDING, Material.FACADE, pick_color(rng, FACADE_COLORS, SPREAD), yaw=side.yaw,
                      style=style)
            if setback > 0 and rng.random() < 0.5:
                boundary(boxes, side, rng, c, width)
            c += width + (rng.uniform(0.0, 2.0) if rng.random() < 0.6 else 0.0)
        else:
            width = min(rng.uniform(2.0, 9.0), side.length - 0.5 - c)
            boundary(boxes, side, rng, c, width)
            c += width


def boundary(boxes: BoxList, side: Side, rng: np.random.Generator, c: float, width: float) -> None:
    """A wall, a fence or a hedge (or nothing) along the lot edge from ``c`` to ``c + width``."""
    kind = rng.choice(4, p=(0.35, 0.3, 0.25, 0.1))
    if kind == 3:
        return
    height = (rng.uniform(1.2, 3.0), rng.uniform(1.0, 2.0), rng.uniform(0.8, 1.8))[kind]
    thick = (0.3, 0.08, rng.uniform(0.5, 1.0))[kind]
    label, material = ((TrainId.WALL, Material.CONCRETE), (TrainId.FENCE, Material.FENCE),
                       (TrainId.VEGETATION, Material.FOLIAGE))[kind]
    color = (pick_color(rng, WALL_COLORS, SPREAD), np.clip(rng.uniform(0.15, 0.45) + rng.normal(0, 0.04, 3), 0, 1),
             np.array([0.20, 0.38, 0.14]) + rng.normal(0, 0.04, 3))[kind]
    style = (rng.uniform(0.3, 0.8), rng.uniform(0.08, 0.25), 0.0, 0.0)
    boxes.add(side.point(c + width / 2, 0.2 + thick / 2, -height / 2), (width / 2 - 0.05, height / 2, thick / 2),
              label, material, color, yaw=side.yaw, style=style)


def pole(boxes: BoxList, at: np.ndarray, height: float, radius: float, yaw: float) -> None:
    """A metal pole standing on the ground at ``at``."""
    boxes.add(at + (0.0, -height / 2, 0.0), (radius, height / 2, radius), TrainId.POLE, Material.METAL,
              np.full(3, 0.42), yaw=yaw)


def street_furniture(boxes: BoxList, side: Side, grid: Grid, rng: np.random.Generator, trees: bool,
                     obstacles: list) -> None:
    """Lamps, trees and signs along the sidewalk of ``side``; traffic lights near its ends.

    Appends ``(x, z, radius)`` of every footprint to ``obstacles``.
    """
    curb = -grid.sidewalk + 0.5
    start = max(grid.corner_radius - grid.sidewalk, 0.0) + 1.0
    for end in (start, side.length - start):
        if rng.random() < 0.5:
            at = side.point(end, curb, 0.0)
            height = rng.uniform(3.2, 4.5)
            pole(boxes, at, height, 0.08, side.yaw)
            boxes.add(at + (0.0, -height - 0.5, 0.0), (0.18, 0.5, 0.15), TrainId.TRAFFIC_LIGHT, Material.LIGHT,
                      np.full(3, 0.12), yaw=side.heading, style=(rng.integers(3), 0, 0, 0))
            obstacles.append((at[0], at[2], 0.3))
    for c in np.arange(start + rng.uniform(4.0, 12.0), side.length - start - 2.0, rng.uniform(24.0, 36.0)):
        at, height = side.point(c, curb, 0.0), rng.uniform(6.0, 8.0)
        pole(boxes, at, height, 0.1, side.yaw)
        boxes.add(side.point(c, curb - 0.8, -height + 0.08), (0.08, 0.08, 0.8), TrainId.POLE, Material.METAL,
                  np.full(3, 0.4), yaw=side.yaw)
        obstacles.append((at[0], at[2], 0.3))
    if trees:
        for c in np.arange(start + rng.uniform(2.0, 8.0), side.length - start - 2.0, rng.uniform(8.0, 14.0)):
            at, trunk, crown = side.point(c, curb + 0.5, 0.0), rng.uniform(2.4, 3.4), rng.uniform(1.2, 2.0)
            boxes.add(at + (0.0, -trunk / 2, 0.0), (0.15, trunk / 2, 0.15), TrainId.VEGETATION, Material.BARK,
                      np.array([0.32, 0.25, 0.18]), yaw=side.yaw)
            boxes.add(at + (0.0, -trunk - crown + 0.3, 0.0), (crown, crown, crown), TrainId.VEGETATION,
                      Material.FOLIAGE, np.array([0.18, 0.36, 0.12]) + rng.normal(0, 0.04, 3), yaw=side.yaw + 0.3)
            obstacles.append((at[0], at[2], 0.4))
    for c in rng.uniform(start + 2.0, side.length - start - 2.0, rng.integers(0, 3)):
        at = side.point(c, curb, 0.0)
        pole(boxes, at, 2.6, 0.04, side.yaw)
        boxes.add(at + (0.0, -2.6 - 0.35, 0.0), (0.03, 0.35, 0.35), TrainId.TRAFFIC_SIGN, Material.SIGN,
                  np.full(3, 0.8), yaw=side.yaw, style=(rng.integers(4), 0, 0, 0))
        obstacles.append((at[0], at[2], 0.2))


def parked_cars(side: Side, grid: Grid, rng: np.random.Generator, density: float,
                place: Callable[[np.ndarray, float], float]) -> None:
    """Cars parked in the parking strip along ``side``, clear of the turns at both intersections.

    ``place(xz, heading)`` puts one car at ground point ``xz`` facing ``heading`` and returns its length.
    """
    c = max(grid.corner_radius - grid.sidewalk, 0.0) + 4.0
    while c < side.length - max(grid.corner_radius - grid.sidewalk, 0.0) - 9.0:
        if rng.random() < density:
            xz = side.origin + (c + 2.5) * side.along - (grid.sidewalk + 1.0) * side.inward
            c += place(xz, side.heading + np.pi * rng.integers(2)) + rng.uniform(0.8, 2.5)
        else:
            c += rng.uniform(3.0, 8.0)


def backdrop(boxes: BoxList, grid: Grid, i: int, j: int, rng: np.random.Generator, height_scale: float) -> None:
    """A lower building in the middle of block ``(i, j)``'s lot, seen through the gaps of the rows."""
    inset = grid.half_width + grid.sidewalk + 17.0
    half = (grid.spacing[0] / 2 - inset, grid.spacing[1] / 2 - inset)
    if min(half) < 2.0:
        return
    height = height_scale * rng.uniform(8.0, 25.0)
    centre = ((i + 0.5) * grid.spacing[0], -height / 2, (j + 0.5) * grid.spacing[1])
    boxes.add(centre, (half[0], height / 2, half[1]), TrainId.BUILDING, Material.FACADE,
              pick_color(rng, FACADE_COLORS, SPREAD),
              style=(rng.uniform(2.0, 3.5), rng.uniform(2.8, 3.6), rng.uniform(0.35, 0.65), rng.integers(3)))
