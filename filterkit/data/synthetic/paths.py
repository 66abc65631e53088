"""Lanes of a Manhattan street grid and the paths that vehicles, riders and pedestrians follow along them.

Roads run along z at ``x = i * Lx`` and along x at ``z = j * Lz``; their curbs are ``half_width`` from the
centreline and the block corners are rounded with ``corner_radius``. A path follows a lane, ``offset`` metres to
the right of a road's centreline, straight through an intersection or around it on a circular arc concentric with
the rounded curb (a right turn hugs the near-right corner with radius ``a - offset``, a left turn the near-left
corner with radius ``a + offset``, ``a = half_width + corner_radius``). A lane change moves the offset by a smooth
step on a straight stretch. Headings are yaws (``primitives.py``): 0 is +z, ``pi/2`` is +x.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STEP = 0.05  # metres between path samples


@dataclass(frozen=True)
class Grid:
    """The street grid of one scene.

    Attributes:
        spacing: ``(Lx, Lz)`` distance between road centrelines along x and along z (metres).
        half_width: centreline to curb (two lanes and a parking strip per direction).
        sidewalk: sidewalk width.
        corner_radius: radius of the rounded curb at block corners.
        lane_width: width of a traffic lane.
    """

    spacing: tuple[float, float]
    half_width: float
    sidewalk: float
    corner_radius: float
    lane_width: float = 3.2

    @property
    def turn_start(self) -> float:
        """Distance before an intersection's centre at which a turn begins (``a``)."""
        return self.half_width + self.corner_radius

    def node(self, ij: tuple[int, int]) -> np.ndarray:
        """``(2,)`` ``(x, z)`` of intersection ``(i, j)``."""
        return np.array([ij[0] * self.spacing[0], ij[1] * self.spacing[1]])

    def block_length(self, heading: int) -> float:
        """Distance between consecutive intersections along cardinal heading ``heading``."""
        return self.spacing[int(heading % 2 == 0)]


STEPS = ((0, 1), (1, 0), (0, -1), (-1, 0))  # node step of cardinal headings 0..3 (yaw = k * pi / 2)


def forward(yaw: np.ndarray | float) -> np.ndarray:
    """``(..., 2)`` unit ``(x, z)`` direction of heading ``yaw``."""
    return np.stack((np.sin(yaw), np.cos(yaw)), axis=-1)


def right(yaw: np.ndarray | float) -> np.ndarray:
    """``(..., 2)`` unit ``(x, z)`` direction to the right of heading ``yaw``."""
    return np.stack((np.cos(yaw), -np.sin(yaw)), axis=-1)


def smoothstep(x: np.ndarray) -> np.ndarray:
    """``3x^2 - 2x^3`` on ``[0, 1]``, 0 below and 1 above."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass
class Path:
    """A path sampled every :data:`STEP` metres of arc length.

    Attributes:
        xz: ``(M, 2)`` positions on the ground.
        yaw: ``(M,)`` heading, continuous (not wrapped).
        curvature: ``(M,)`` signed curvature (1/m, positive turning right).
    """

    xz: np.ndarray
    yaw: np.ndarray
    curvature: np.ndarray

    def __post_init__(self) -> None:
        self.bends = np.abs(self.curvature)

    @property
    def length(self) -> float:
        """Arc length of the path."""
        return STEP * (len(self.yaw) - 1)

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(n, 2)`` positions, ``(n,)`` yaws and ``(n,)`` curvatures at arc lengths ``s`` (clamped to the path)."""
        i = np.clip(np.asarray(s, dtype=float) / STEP, 0.0, len(self.yaw) - 1.0)
        i0 = np.minimum(i.astype(int), len(self.yaw) - 2)
        w = i - i0
        xz = self.xz[i0] * (1.0 - w[:, None]) + self.xz[i0 + 1] * w[:, None]
        return xz, self.yaw[i0] * (1.0 - w) + self.yaw[i0 + 1] * w, self.curvature[np.rint(i).astype(int)]

    def max_curvature_ahead(self, s: float, lookahead: float) -> float:
        """Largest ``|curvature|`` between arc lengths ``s`` and ``s + lookahead``."""
        i = int(s / STEP)
        return float(self.bends[i : i + int(lookahead / STEP) + 1].max(initial=0.0))


def _straight(start: np.ndarray, yaw: float, length: float, offsets: tuple[float, float], change: tuple[float, float]
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of a straight stretch whose lane offset goes from ``offsets[0]`` to ``offsets[1]``.

    ``start`` is the point of the stretch at the first offset; the change is a smooth step over arc lengths
    ``[change[0], change[0] + change[1]]`` of the stretch.
    """
    s = np.arange(0.0, length, STEP)
    ramp = (s - change[0]) / change[1]
    lateral = (offsets[1] - offsets[0]) * smoothstep(ramp)
    slope = np.where((ramp > 0) & (ramp < 1), (offsets[1] - offsets[0]) * 6.0 * ramp * (1 - ramp) / change[1], 0.0)
    xz = start + s[:, None] * forward(yaw) + lateral[:, None] * right(yaw)
    return xz, yaw + np.arctan(slope), np.zeros_like(s)


def _arc(center: np.ndarray, radius: float, yaw0: float, turn: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of a quarter circle turning right (``turn = 1``) or left (``turn = -1``) from heading ``yaw0``."""
    phi = np.arange(0.0, np.pi / 2, STEP / radius)
    yaw = yaw0 + turn * phi
    xz = center - turn * radius * right(yaw)
    return xz, yaw, np.full_like(phi, turn / radius)


def route(node: tuple[int, int], heading: int, actions: list[int]) -> list[tuple[tuple[int, int], int, int]]:
    """The intersections a route passes: ``(node, heading before, heading after)`` for each action in turn.

    Args:
        node: the first intersection ahead.
        heading: cardinal heading ``k`` (yaw ``k * pi / 2``) on arrival at ``node``.
        actions: 0 straight, 1 turn right, -1 turn left, at each intersection in turn.
    """
    passed = []
    for action in actions:
        passed.append((node, heading, (heading + action) % 4))
        heading = (heading + action) % 4
        node = (node[0] + STEPS[heading][0], node[1] + STEPS[heading][1])
    return passed


def lane_path(grid: Grid, node: tuple[int, int], heading: int, before: float, offset: float, actions: list[int],
              lane_change: tuple[float, float, float] | None = None, min_length: float = 0.0) -> Path:
    """The path along a lane through a sequence of intersections.

    Args:
        grid: the street grid.
        node: the first intersection ahead.
        heading: cardinal heading ``k`` (yaw ``k * pi / 2``).
        before: distance from the start of the path to that intersection's centre (at least
            ``grid.turn_start`` when the first action is a turn).
        offset: lane offset, metres right of the centreline (negative: left; such a path only goes straight).
        actions: what to do at each intersection in turn (see :func:`route`); the path ends at the intersection
            after the last one or ``min_length`` metres after its start, whichever is later.
        lane_change: ``(start, length, new_offset)`` on the first straight stretch (start may be negative: the
            change is then under way when the path begins; it is moved earlier when it would not end before the
            first turn), or None.
        min_length: the least arc length of the path.

    Returns:
        The sampled :class:`Path`.
    """
    if offset <= 0:
        actions = [0] * len(actions)
    a = grid.turn_start
    yaw = heading * np.pi / 2
    start = grid.node(node) - before * forward(yaw) + offset * right(yaw)
    offsets, change = (offset, offset), (0.0, 1.0)
    if lane_change is not None:
        turn = next((k for k, action in enumerate(actions) if action != 0), None)
        first = np.inf if turn is None else before + sum(grid.block_length(heading) for _ in range(turn)) - a
        offsets, change = (offset, lane_change[2]), (min(lane_change[0], first - lane_change[1]), lane_change[1])
    pieces, travelled, to_node = [], 0.0, before  # travelled: arc length so far; to_node: from `start` to the node
    for node, heading, after in route(node, heading, actions):
        if after == heading:
            to_node += grid.block_length(heading)
            continue
        turn = 1 if after == (heading + 1) % 4 else -1
        pieces.append(_straight(start, yaw, to_node - a, offsets, change))
        radius = a - turn * offsets[1]
        pieces.append(_arc(grid.node(node) + a * (turn * right(yaw) - forward(yaw)), radius, yaw, turn))
        travelled += to_node - a + radius * np.pi / 2
        yaw += turn * np.pi / 2
        offsets, change = (offsets[1], offsets[1]), (0.0, 1.0)
        start = grid.node(node) + a * forward(yaw) + offsets[1] * right(yaw)
        to_node = grid.block_length(after) - a
    pieces.append(_straight(start, yaw, max(to_node, min_length - travelled) + STEP, offsets, change))
    xz, yaws, curvature = (np.concatenate(c) for c in zip(*pieces))
    return Path(xz, yaws, curvature)
