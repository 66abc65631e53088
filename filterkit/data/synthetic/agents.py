"""Road users: what cars, trucks, buses, pedestrians and riders look like, and where they go.

Each kind is a few boxes in the agent's own frame (origin on the ground under its centre, forward +z, y down)
plus a row of circles along its length that stands for its footprint. Agents follow lanes and sidewalks of the
street grid (``paths.lane_path``), going straight or turning at intersections; :func:`place_agents` keeps a
candidate only when its footprint never meets the ego vehicle, another agent or a static obstacle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from filterkit.data.synthetic.paths import Grid, Path, forward, lane_path
from filterkit.data.synthetic.primitives import BoxList, Material, TrainId, pick_color, yaw_matrix
from filterkit.data.synthetic.trajectory import Driving, drive

CAR_COLORS = np.array([[0.85, 0.85, 0.85], [0.10, 0.10, 0.11], [0.55, 0.56, 0.58], [0.55, 0.08, 0.07],
                       [0.12, 0.20, 0.45], [0.30, 0.32, 0.34], [0.70, 0.66, 0.55], [0.20, 0.35, 0.25]])
CLOTH_COLORS = np.array([[0.12, 0.12, 0.14], [0.20, 0.25, 0.45], [0.55, 0.10, 0.10], [0.75, 0.75, 0.72],
                         [0.35, 0.30, 0.22], [0.15, 0.35, 0.20], [0.60, 0.50, 0.20]])
SKIN_COLORS = np.array([[0.85, 0.68, 0.55], [0.62, 0.45, 0.32], [0.40, 0.28, 0.20]])


#: How much the colours of road users vary around their palettes.
SPREAD = 0.04


class Parts(BoxList):
    """The boxes of one road user, all with the same owner."""

    def __init__(self, owner: int):
        super().__init__()
        self.owner = owner

    def part(self, bottom: float, height: float, width: float, length: float, z: float, label: TrainId,
             material: Material, color: np.ndarray, style=(0.0, 0.0, 0.0, 0.0)) -> None:
        """A box ``width x height x length`` standing ``bottom`` metres above the ground, centred at ``z``."""
        self.add((0.0, -bottom - height / 2, z), (width / 2, height / 2, length / 2), label, material, color,
                 style=style, owner=self.owner)

    def place(self, xz: np.ndarray, heading: float) -> None:
        """Moves these boxes from the road user's frame to the world: standing at ground point ``xz``, facing
        ``heading``."""
        R = yaw_matrix(heading)
        self.rows = [(R @ np.asarray(row[0]) + (xz[0], 0.0, xz[1]), row[1], row[2] + heading) + row[3:]
                     for row in self.rows]

    def move_to(self, boxes: BoxList, instance: Callable[[TrainId], int]) -> None:
        """Appends these boxes to ``boxes``, giving each class of this road user a new instance id."""
        ids: dict[int, int] = {}
        for row in self.rows:
            label = row[3]
            if label not in ids:
                ids[label] = instance(TrainId(label))
            boxes.rows.append(row[:7] + (ids[label],) + row[8:])


def circles(length: float, width: float) -> np.ndarray:
    """``(k, 2)`` ``(z offset, radius)`` of circles covering a ``width x length`` footprint."""
    count = max(1, int(np.ceil(length / width)))
    return np.stack((np.linspace(-(length - width) / 2, (length - width) / 2, count), np.full(count, width / 2 + 0.1)),
                    axis=1)


def car(parts: Parts, rng: np.random.Generator) -> np.ndarray:
    """A car: a body (its wheels painted on) and a glass cabin; returns its footprint circles."""
    length, width, body = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.95), rng.uniform(0.75, 0.9)
    color = pick_color(rng, CAR_COLORS, SPREAD)
    parts.part(0.1, body, width, length, 0.0, TrainId.CAR, Material.PAINT, color, style=(0, 0.3 / body, 0, 0))
    parts.part(0.1 + body, rng.uniform(0.45, 0.6), width - 0.15, length * rng.uniform(0.45, 0.6),
              -length * rng.uniform(0.0, 0.12), TrainId.CAR, Material.GLASS, color)
    return circles(length, width)


def truck(parts: Parts, rng: np.random.Generator) -> np.ndarray:
    """A truck: a cab with a window band and a cargo box with panels; returns its footprint circles."""
    cab, cargo, width = rng.uniform(2.0, 2.4), rng.uniform(5.0, 8.0), rng.uniform(2.3, 2.5)
    parts.part(0.4, rng.uniform(2.2, 2.6), width, cab, (cargo + 0.2) / 2, TrainId.TRUCK, Material.PAINT,
              pick_color(rng, CAR_COLORS, SPREAD), style=(2, 0.15, 0, 0))
    parts.part(0.5, rng.uniform(2.8, 3.4), width, cargo, -(cab + 0.2) / 2, TrainId.TRUCK, Material.PAINT,
              pick_color(rng, CAR_COLORS[[0, 2, 4, 6]], SPREAD), style=(1, 0.15, 0, 0))
    return circles(cab + cargo + 0.2, width)


def bus(parts: Parts, rng: np.random.Generator) -> np.ndarray:
    """A bus: one long box with a window band; returns its footprint circles."""
    length, width = rng.uniform(10.0, 12.0), 2.5
    parts.part(0.3, rng.uniform(2.7, 3.1), width, length, 0.0, TrainId.BUS, Material.PAINT,
              pick_color(rng, CAR_COLORS[[0, 3, 4, 6]], SPREAD), style=(2, 0.12, 0, 0))
    return circles(length, width)


def person(parts: Parts, rng: np.random.Generator, label: TrainId = TrainId.PERSON, bottom: float = 0.0,
           height: float | None = None) -> np.ndarray:
    """A person: clothes (a top over trousers) and a head; standing on the ground, or seated ``bottom`` metres up
    as a rider. Returns the footprint circles."""
    height = rng.uniform(1.3, 1.65) if height is None else height
    legs = pick_color(rng, CLOTH_COLORS, SPREAD)
    parts.part(bottom, height, rng.uniform(0.38, 0.48), rng.uniform(0.24, 0.32), 0.0, label, Material.CLOTH,
              pick_color(rng, CLOTH_COLORS, SPREAD), style=(*legs, 0.47 if bottom == 0.0 else 0.25))
    parts.part(bottom + height, 0.24, 0.2, 0.22, 0.0, label, Material.SKIN, pick_color(rng, SKIN_COLORS, SPREAD))
    return circles(0.5, 0.5)


def cyclist(parts: Parts, rng: np.random.Generator, motor: bool = False) -> np.ndarray:
    """A bicycle (or motorcycle) and its rider; returns their footprint circles."""
    label = TrainId.MOTORCYCLE if motor else TrainId.BICYCLE
    length, width = (2.0, 0.6) if motor else (1.75, 0.18)
    parts.part(0.0, 1.0, width, length, 0.0, label, Material.PAINT, pick_color(rng, CAR_COLORS, SPREAD),
               style=(3, 0.0, 0, 0))
    person(parts, rng, TrainId.RIDER, bottom=0.65, height=rng.uniform(0.8, 0.95))
    return circles(length, 0.7)


@dataclass(frozen=True)
class Kind:
    """A kind of road user: its look, where it goes (lane offsets) and how fast."""

    build: Callable[[Parts, np.random.Generator], np.ndarray]
    offsets: tuple[str, ...]
    speed: tuple[float, float]
    turns: tuple[float, float, float]  # probabilities of straight, right, left at an intersection


KINDS = {
    "car": Kind(car, ("inner", "outer"), (5.0, 12.0), (0.5, 0.25, 0.25)),
    "truck": Kind(truck, ("outer",), (4.0, 9.0), (0.6, 0.2, 0.2)),
    "bus": Kind(bus, ("outer",), (4.0, 9.0), (0.7, 0.15, 0.15)),
    "person": Kind(person, ("sidewalk", "far_sidewalk"), (0.0, 1.8), (0.6, 0.4, 0.0)),
    "bicycle": Kind(cyclist, ("bike",), (2.5, 6.0), (0.6, 0.4, 0.0)),
    "motorcycle": Kind(lambda p, r: cyclist(p, r, motor=True), ("inner", "outer"), (5.0, 12.0), (0.6, 0.2, 0.2)),
}


def lane_offset(grid: Grid, lane: str) -> float:
    """Offset (metres right of the centreline) of a named lane."""
    return {"inner": grid.lane_width / 2, "outer": 1.5 * grid.lane_width, "bike": 2 * grid.lane_width - 0.6,
            "sidewalk": grid.half_width + 0.6 * grid.sidewalk,
            "far_sidewalk": -(grid.half_width + 0.6 * grid.sidewalk)}[lane]


@dataclass
class Track:
    """Where a footprint is at every frame.

    Attributes:
        pose: ``(n, 3)`` ``(x, z, yaw)`` per frame.
        discs: ``(n, k, 3)`` ``(x, z, radius)`` of its footprint circles per frame.
    """

    pose: np.ndarray
    discs: np.ndarray

    @staticmethod
    def along(path: Path, times: np.ndarray, how: Driving, shape: np.ndarray) -> Track:
        """The track of a footprint ``shape`` (``(k, 2)`` from :func:`circles`) driving along ``path``."""
        xz, yaw, _ = path.at(drive(path, times, how)[0])
        centres = xz[:, None, :] + shape[None, :, :1] * forward(yaw)[:, None, :]
        return Track(np.concatenate((xz, yaw[:, None]), axis=1),
                     np.concatenate((centres, np.broadcast_to(shape[None, :, 1:], centres.shape[:2] + (1,))), 2))

    def clear_of(self, discs: np.ndarray, margin: float) -> bool:
        """Whether this footprint stays ``margin`` away from ``discs`` (``(n, m, 3)`` per frame or ``(m, 3)``)."""
        if discs.ndim == 2:  # static discs: only those near the track matter
            reach = self.discs[..., 2].max() + discs[:, 2].max() + margin
            lo, hi = self.discs[..., :2].min((0, 1)) - reach, self.discs[..., :2].max((0, 1)) + reach
            discs = discs[((discs[:, :2] > lo) & (discs[:, :2] < hi)).all(1)]
        if discs.size == 0:
            return True
        other = np.broadcast_to(discs, (len(self.discs),) + discs.shape[-2:])
        offset = self.discs[:, :, None, :2] - other[:, None, :, :2]
        gap = np.sqrt((offset**2).sum(-1))
        return bool((gap - self.discs[:, :, None, 2] - other[:, None, :, 2] > margin).all())


def place_agents(grid: Grid, rng: np.random.Generator, nodes: list[tuple[int, int]], times: np.ndarray,
                 ego: Track, obstacles: np.ndarray, counts: dict[str, int], boxes: BoxList,
                 instance: Callable[[TrainId], int]) -> list[Track]:
    """Road users around the intersections ``nodes`` of the ego route, none of them ever colliding.

    Args:
        grid: the street grid.
        rng: random numbers.
        nodes: intersections near which agents start (their street segments lead to them).
        times: ``(n,)`` frame times (seconds).
        ego: the ego vehicle's track.
        obstacles: ``(m, 3)`` ``(x, z, radius)`` of static footprints (poles, trees, parked cars).
        counts: candidates to try per kind (see :data:`KINDS`).
        boxes: receives the agents' boxes, owner ``a + 1`` for the ``a``-th kept agent.
        instance: gives the next instance id of a class.

    Returns:
        The kept agents' tracks, in owner order.
    """
    tracks: list[Track] = []
    for name, count in counts.items():
        kind = KINDS[name]
        for _ in range(count):
            lane = kind.offsets[rng.integers(len(kind.offsets))]
            heading, node = int(rng.integers(4)), nodes[rng.integers(len(nodes))]
            before = rng.uniform(grid.turn_start + 1.0, grid.block_length(heading) - grid.turn_start - 1.0)
            actions = [int(a) for a in rng.choice((0, 1, -1), size=3, p=kind.turns)]
            speed = rng.uniform(*kind.speed) if rng.random() > 0.15 or name != "person" else 0.0
            path = lane_path(grid, node, heading, before, lane_offset(grid, lane), actions,
                             min_length=speed * times[-1] + 10.0)
            parts = Parts(len(tracks) + 1)
            shape = kind.build(parts, rng)
            track = Track.along(path, times, Driving(speed, speed, wobble=0.05, phase=rng.uniform(0, 6.3)), shape)
            others = [ego.discs] + [t.discs for t in tracks]
            if track.clear_of(obstacles, 0.1) and all(track.clear_of(d, 0.3) for d in others):
                parts.move_to(boxes, instance)
                tracks.append(track)
    return tracks
