"""One procedural scene: a street grid, its static city, road users and the camera's drive, from a seed.

:func:`make_scene` draws everything from ``numpy.random.SeedSequence(seed)``, so a seed always gives the same
scene. The ego vehicle starts on a straight stretch before an intersection and takes a random route (straight,
right or left at each intersection) at a cruise speed, slowing for turns, sometimes changing lanes and sometimes
stopping. Agents are placed around the intersections of that route.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from filterkit.data.synthetic import layout
from filterkit.data.synthetic.agents import Parts, Track, car, circles, place_agents
from filterkit.data.synthetic.paths import STEPS, Grid, Path, lane_path, route
from filterkit.data.synthetic.primitives import Boxes, BoxList, TrainId
from filterkit.data.synthetic.textures import SkyLook, StreetLook
from filterkit.data.synthetic.trajectory import Driving, Mount, camera_poses

SKY_RADIUS = 1000.0  # metres: the sky is a world-fixed sphere this far around the start of the drive
DRAW_DISTANCE = 130.0  # blocks farther than this from every camera position are not built
AGENT_CANDIDATES = {"car": 12, "truck": 2, "bus": 2, "person": 16, "bicycle": 3, "motorcycle": 2}


@dataclass
class Scene:
    """Everything needed to render frames ``0 .. frames`` of one drive (one more pose than frames, for the flow
    of the last frame).

    Attributes:
        seed: the seed the scene was made from.
        grid: the street grid.
        boxes: static boxes (owner 0, world frame) and agents' boxes (owner ``a + 1``, agent frame).
        agents: ``(A, frames + 1, 3)`` ``(x, z, yaw)`` of each agent per frame.
        camera: ``(frames + 1, 4, 4)`` camera-to-world poses, OpenCV camera axes.
        sun: ``(3,)`` unit world direction towards the sun.
        street: colours of the street surface.
        sky: colours of the sky.
        sky_center: ``(3,)`` centre of the sky sphere (radius :data:`SKY_RADIUS`).
    """

    seed: int
    grid: Grid
    boxes: Boxes
    agents: np.ndarray
    camera: np.ndarray
    sun: np.ndarray
    street: StreetLook
    sky: SkyLook
    sky_center: np.ndarray

    @property
    def frames(self) -> int:
        """Number of frames of the drive."""
        return len(self.camera) - 1

    def agent_frames(self, t: int) -> np.ndarray:
        """``(A + 1, 4, 4)`` agent-to-world transforms at frame ``t`` (index 0, the static world, is identity)."""
        x, z, yaw = self.agents[:, t].T if len(self.agents) else np.zeros((3, 0))
        c, s = np.cos(yaw), np.sin(yaw)
        M = np.tile(np.eye(4), (len(yaw) + 1, 1, 1))
        M[1:, 0, 0], M[1:, 0, 2], M[1:, 2, 0], M[1:, 2, 2] = c, s, -s, c
        M[1:, 0, 3], M[1:, 2, 3] = x, z
        return M

    def world_boxes(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """``(N, 3)`` world centres and ``(N,)`` yaws of all boxes at frame ``t``."""
        M = self.agent_frames(t)[self.boxes.owner]
        centre = np.einsum("nij,nj->ni", M[:, :3, :3], self.boxes.center) + M[:, :3, 3]
        yaw = self.boxes.yaw + np.arctan2(M[:, 0, 2], M[:, 0, 0])
        return centre, yaw

    def motion(self, t: int) -> np.ndarray:
        """``(A + 1, 4, 4)`` world motion of each owner from frame ``t`` to ``t + 1`` (identity when static)."""
        return self.agent_frames(t + 1) @ np.linalg.inv(self.agent_frames(t))


class Instances:
    """Hands out instance ids ``train_id * 1000 + k``, ``k = 1, 2, ...`` per class.

    Raises:
        ValueError: a class needs a 1000th instance, whose id would read as the next class's.
    """

    def __init__(self) -> None:
        self.count: dict[int, int] = {}

    def __call__(self, label: TrainId) -> int:
        self.count[label] = self.count.get(label, 0) + 1
        if self.count[label] > 999:
            raise ValueError(f"more than 999 instances of {TrainId(label).name.lower()} in one scene: the id "
                             f"train_id * 1000 + k holds k < 1000 (a shorter sequence has fewer road users)")
        return int(label) * 1000 + self.count[label]


def ego_drive(grid: Grid, rng: np.random.Generator, times: np.ndarray
              ) -> tuple[Path, Driving, Mount, list[tuple[int, int]]]:
    """The ego vehicle's path, driving behaviour, camera mount and the intersections near its route.

    Half of the drives start within 15 m of a turn's start, so that short sequences often turn; a drive cruises
    (80 %), brakes to a stop (12 %) or starts from a standstill (8 %); a third change lanes early on.
    """
    heading, a = int(rng.integers(4)), grid.turn_start
    free = grid.block_length(heading) - 2 * a - 1.0
    before = a + (rng.uniform(1.0, 15.0) if rng.random() < 0.5 else rng.uniform(1.0, free))
    actions = [int(action) for action in rng.choice((0, 1, -1), size=4, p=(0.4, 0.3, 0.3))]
    lanes = (grid.lane_width / 2, 1.5 * grid.lane_width)
    lane = int(rng.integers(2))
    change = (rng.uniform(-12.0, 6.0), rng.uniform(20.0, 35.0), lanes[1 - lane]) if rng.random() < 0.35 else None
    cruise = rng.uniform(5.0, 11.0)
    mode = rng.choice(3, p=(0.8, 0.12, 0.08))
    # a stop from more than about 3 m/s takes longer than a sequence of 30 frames (1.8 s)
    start = (cruise, rng.uniform(1.2, 2.8), 0.0)[mode]
    stops = ((), ((rng.uniform(0.0, 0.3) * times[-1], rng.uniform(1.0, 3.0)),), ((0.0, rng.uniform(0.3, 1.5)),))[mode]
    how = Driving(cruise, start, stops, brake=rng.uniform(2.5, 4.5), wobble=0.1, phase=rng.uniform(0, 2 * np.pi))
    path = lane_path(grid, (0, 0), heading, before, lanes[lane], actions, change, min_length=1.3 * cruise * times[-1])
    mount = Mount(height=rng.uniform(1.25, 1.6), pitch=rng.uniform(-0.03, 0.01),
                  phases=tuple(rng.uniform(0, 2 * np.pi, 3)))
    nodes = [(-STEPS[heading][0], -STEPS[heading][1])] + [n for n, _, _ in route((0, 0), heading, actions)]
    return path, how, mount, nodes


def make_scene(seed: int, frames: int, frame_rate: float = 17.0) -> Scene:
    """Draws one scene.

    Args:
        seed: the scene's seed.
        frames: number of frames of the drive.
        frame_rate: frames per second (Cityscapes: 17).

    Returns:
        The :class:`Scene`.
    """
    rng_city, rng_ego, rng_agents, rng_look = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4))
    sidewalk = rng_city.uniform(3.0, 4.5)
    grid = Grid((rng_city.uniform(60.0, 95.0), rng_city.uniform(60.0, 110.0)), 8.4, sidewalk,
                rng_city.uniform(max(4.0, 0.6 * sidewalk + 1.5), 8.0))
    times = np.arange(frames + 1) / frame_rate
    path, how, mount, nodes = ego_drive(grid, rng_ego, times)
    camera = camera_poses(path, times, how, mount)
    ego_shape = circles(4.6, 1.9) - np.array([0.8, 0.0])
    ego = Track.along(path, times, how, ego_shape)

    static, instance, obstacles = BoxList(), Instances(), []

    def park(xz: np.ndarray, heading: float) -> float:
        """Parks a car at ``xz`` facing ``heading``; returns its length."""
        parts = Parts(0)
        shape = car(parts, rng_city)
        parts.place(xz, heading)
        parts.move_to(static, instance)
        for z, r in shape:
            obstacles.append((xz[0] + z * np.sin(heading), xz[1] + z * np.cos(heading), r))
        return float(2 * (shape[-1, 0] + shape[-1, 1]) - 0.2)  # the car's length, from its footprint circles

    heights, trees, density = rng_city.uniform(0.7, 1.4), rng_city.uniform(0.2, 0.8), rng_city.uniform(0.2, 0.8)
    camera_xz = camera[:, [0, 2], 3]
    for i, j in blocks_near(grid, camera_xz, DRAW_DISTANCE):
        for side in layout.lot_sides(grid, i, j):
            layout.building_row(static, side, rng_city, heights)
            layout.street_furniture(static, side, grid, rng_city, rng_city.random() < trees, obstacles)
            layout.parked_cars(side, grid, rng_city, density, park)
        layout.backdrop(static, grid, i, j, rng_city, heights)

    near = [n for n in nodes if np.min(np.linalg.norm(camera_xz - grid.node(n), axis=1)) < 90.0] or nodes[:2]
    movers = BoxList()
    tracks = place_agents(grid, rng_agents, near, times, ego, np.array(obstacles).reshape(-1, 3), AGENT_CANDIDATES,
                          movers, instance)
    elevation, azimuth = rng_look.uniform(0.4, 1.1), rng_look.uniform(0, 2 * np.pi)
    return Scene(
        seed=seed, grid=grid, boxes=Boxes.concat([static.pack(), movers.pack()]),
        agents=np.array([t.pose for t in tracks]).reshape(len(tracks), frames + 1, 3), camera=camera,
        sun=np.array([np.cos(elevation) * np.sin(azimuth), -np.sin(elevation), np.cos(elevation) * np.cos(azimuth)]),
        street=street_look(rng_look), sky=sky_look(rng_look),
        sky_center=np.array([camera[0, 0, 3], 0.0, camera[0, 2, 3]]),
    )


def blocks_near(grid: Grid, points: np.ndarray, distance: float) -> list[tuple[int, int]]:
    """Blocks ``(i, j)`` of the grid that come within ``distance`` of any of the ``(n, 2)`` ground ``points``."""
    lo = np.floor((points.min(0) - distance) / grid.spacing).astype(int)
    hi = np.floor((points.max(0) + distance) / grid.spacing).astype(int)
    found = []
    for i in range(lo[0], hi[0] + 1):
        for j in range(lo[1], hi[1] + 1):
            corner = np.array([i, j]) * grid.spacing
            gap = np.maximum(np.maximum(corner - points, points - corner - grid.spacing), 0.0)
            if np.min(np.linalg.norm(gap, axis=1)) < distance:
                found.append((i, j))
    return found


def street_look(rng: np.random.Generator) -> StreetLook:
    """Random colours of the street surface."""
    grey = rng.uniform(0.26, 0.4)
    return StreetLook(asphalt=np.clip(grey + rng.normal(0, 0.015, 3), 0, 1).astype(np.float32),
                      paving=np.clip(rng.uniform(0.5, 0.65) + rng.normal(0, 0.03, 3), 0, 1).astype(np.float32),
                      grass=np.array([0.22, 0.36, 0.13], np.float32) + rng.normal(0, 0.03, 3).astype(np.float32),
                      soil=np.array([0.42, 0.34, 0.24], np.float32) + rng.normal(0, 0.03, 3).astype(np.float32),
                      tile=float(rng.uniform(0.4, 1.0)))


def sky_look(rng: np.random.Generator) -> SkyLook:
    """Random colours of the sky."""
    zenith = np.array([0.30, 0.48, 0.80]) + rng.normal(0, 0.05, 3)
    horizon = np.array([0.78, 0.84, 0.90]) + rng.normal(0, 0.03, 3)
    return SkyLook(np.clip(zenith, 0, 1).astype(np.float32), np.clip(horizon, 0, 1).astype(np.float32),
                   float(rng.uniform(0.1, 0.7)))
