"""Analytic ray casting of a scene with every ground-truth map, vectorised in numpy.

A pixel ``p = (u, v)`` (integer pixel centres) casts the ray ``X(t) = o + t R K^-1 [u, v, 1]`` from the camera
centre ``o``; because the ray's camera-frame direction has unit z, the ray parameter ``t`` of the nearest hit *is*
the pixel's depth. Rays are intersected with the ground plane ``y = 0``, the sky sphere and every box (the slab test
of Kay and Kajiya, "Ray tracing complex scenes", SIGGRAPH 1986, in the box's frame). Boxes are cast front to back,
each only over the pixels of its projected bounding rectangle (clipped to the near plane), and skipped when nearer
hits already cover that rectangle. Geometric edges are not antialiased; textures are (``noise.py``).

Flow follows the hit point: a point of owner ``o`` (static world or an agent) moves by ``inv(P_{t+1}) M_o P_t``
from camera ``t`` to camera ``t + 1`` (``P`` camera-to-world, ``M_o`` the owner's world motion), so the flow is the
projection difference and the residual flow is what the owner's own motion adds to the rigid flow
``inv(P_{t+1}) P_t`` of the static world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from filterkit.data.synthetic.primitives import Material, TrainId
from filterkit.data.synthetic.scene import SKY_RADIUS, Scene
from filterkit.data.synthetic.textures import SHADERS, Surface, sky, street

NEAR = 0.05  # metres: hits nearer than this are ignored
FAR = 250.0  # metres: boxes entirely farther than this are not cast
AMBIENT, DIFFUSE = 0.55, 0.55
SOFTNESS = 2.0  # textures are filtered over this many pixels, so that warping them by bilinear sampling is accurate
CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64)  # (8, 3)
EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8) if np.abs(CORNERS[i] - CORNERS[j]).sum() == 2])


@dataclass
class Frame:
    """One rendered frame and its ground truth (``H x W`` maps).

    Attributes:
        rgb: ``(H, W, 3)`` float32 noise-free colour in ``[0, 1]``.
        semantic: ``(H, W)`` uint8 Cityscapes train ids.
        instance: ``(H, W)`` uint16 instance ids (``train_id * 1000 + k`` for things, 0 elsewhere).
        moving: ``(H, W)`` bool, pixels of agents that move between this frame and the next.
        depth: ``(H, W)`` float32 z-depth (metres).
        flow: ``(H, W, 2)`` float32 forward flow to the next frame (pixels, ``(dx, dy)``).
        residual_flow: ``(H, W, 2)`` float32 part of ``flow`` due to the agents' own motion.
        next_depth: ``(H, W)`` float32 z-depth of each pixel's point in the next camera (for occlusion tests).
    """

    rgb: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray
    moving: np.ndarray
    depth: np.ndarray
    flow: np.ndarray
    residual_flow: np.ndarray
    next_depth: np.ndarray


class Renderer:
    """Renders the frames of one scene at one resolution.

    Args:
        scene: the scene.
        K: ``(3, 3)`` intrinsics in pixels of the ``size`` image.
        size: ``(H, W)``.
    """

    def __init__(self, scene: Scene, K: np.ndarray, size: tuple[int, int]):
        self.scene, self.K, self.size = scene, np.asarray(K, np.float64), size
        H, W = size
        v, u = np.mgrid[0:H, 0:W].astype(np.float64)
        pixels = np.stack((u.ravel(), v.ravel(), np.ones(H * W)))
        self.pixels = pixels[:2].astype(np.float32)  # (2, N)
        self.rays = (np.linalg.inv(self.K) @ pixels).astype(np.float32)  # (3, N), unit z

    def frame(self, t: int) -> Frame:
        """Renders frame ``t`` (``0 <= t < scene.frames``).

        Raises:
            ValueError: ``t`` is outside the scene's frames.
        """
        scene, (H, W) = self.scene, self.size
        if not 0 <= t < scene.frames:
            raise ValueError(f"t: expected 0 <= t < {scene.frames} (the scene's frames), got {t}")
        P = scene.camera[t]
        o = P[:3, 3].astype(np.float32)
        d = (P[:3, :3].astype(np.float32) @ self.rays).astype(np.float32)  # (3, N) world ray directions
        depth, hit = self.cast_boxes(t, P, d)
        ground = np.where(d[1] > 1e-6, -o[1] / np.where(d[1] > 1e-6, d[1], 1.0), np.inf)
        to_sky = self.sky_distance(o, d)
        ground = np.where(ground < to_sky, ground, np.inf)
        hit = np.where(depth <= ground, hit, -1)
        depth = np.minimum(depth, ground)
        hit = np.where(np.isfinite(depth), hit, -2)
        depth = np.where(np.isfinite(depth), depth, to_sky).astype(np.float32)
        X = o[:, None] + depth * d  # (3, N) world points

        rgb = np.zeros((H * W, 3), np.float32)
        semantic = np.full(H * W, TrainId.SKY, np.uint8)
        instance = np.zeros(H * W, np.uint16)
        owner = np.zeros(H * W, np.int64)
        reach = SOFTNESS * depth * np.linalg.norm(d, axis=0) / float(self.K[0, 0])  # filter width at the hit
        g = np.flatnonzero(hit == -1)
        fx, fz = footprints(reach[g], d[:, g], np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]),
                            np.array([0.0, -1.0, 0.0]))
        rgb[g], semantic[g] = street(X[0, g], X[2, g], fx, fz, scene.grid, scene.street)
        rgb[g] *= AMBIENT + DIFFUSE * max(-scene.sun[1], 0.0)
        s = np.flatnonzero(hit == -2)
        towards = X[:, s].T - scene.sky_center.astype(np.float32)
        rgb[s] = sky(towards / np.linalg.norm(towards, axis=1, keepdims=True), 1.0 / float(self.K[0, 0]), scene.sky)
        b = np.flatnonzero(hit >= 0)
        box = hit[b]
        rgb[b] = self.shade_boxes(t, box, X[:, b], d[:, b], reach[b])
        semantic[b], instance[b], owner[b] = scene.boxes.label[box], scene.boxes.instance[box], scene.boxes.owner[box]

        flow, residual, next_depth, moving = self.motion(t, depth, owner)
        return Frame(rgb.reshape(H, W, 3), semantic.reshape(H, W), instance.reshape(H, W), moving.reshape(H, W),
                     depth.reshape(H, W), flow.T.reshape(H, W, 2), residual.T.reshape(H, W, 2),
                     next_depth.reshape(H, W))

    def sky_distance(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """``(N,)`` ray parameter at which each ray leaves the sky sphere (the camera is inside it)."""
        oc = o - self.scene.sky_center.astype(np.float32)
        a = np.einsum("kn,kn->n", d, d)
        b = oc @ d
        c = float(oc @ oc) - SKY_RADIUS**2
        return ((-b + np.sqrt(b * b - a * c)) / a).astype(np.float32)

    def cast_boxes(self, t: int, P: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest box hit of every ray: ``(N,)`` depth (inf where none) and ``(N,)`` box index (-1 where none)."""
        (H, W), boxes = self.size, self.scene.boxes
        centre, yaw = self.scene.world_boxes(t)
        depth = np.full(H * W, np.inf, np.float32)
        hit = np.full(H * W, -1, np.int64)
        order, rects, nearest = self.visible(P, centre, yaw, boxes.half)
        depth2, hit2, d2 = depth.reshape(H, W), hit.reshape(H, W), d.reshape(3, H, W)
        o = P[:3, 3]
        for k, (u0, u1, v0, v1), z0 in zip(order, rects, nearest):
            zr = depth2[v0:v1, u0:u1]
            if zr.max() < z0:
                continue  # hidden behind nearer boxes
            c, s = float(np.cos(yaw[k])), float(np.sin(yaw[k]))  # Python floats keep the float32 arrays float32
            rel = (o - centre[k]).tolist()
            origin = (c * rel[0] - s * rel[2], rel[1], s * rel[0] + c * rel[2])
            dx, dy, dz = d2[0, v0:v1, u0:u1], d2[1, v0:v1, u0:u1], d2[2, v0:v1, u0:u1]
            enter, leave = None, None
            with np.errstate(divide="ignore", invalid="ignore"):
                for direction, start, h in zip((c * dx - s * dz, dy, s * dx + c * dz), origin, boxes.half[k].tolist()):
                    inv = np.float32(1.0) / direction
                    t1, t2 = (-h - start) * inv, (h - start) * inv
                    near, far = np.minimum(t1, t2), np.maximum(t1, t2)
                    enter = near if enter is None else np.maximum(enter, near)
                    leave = far if leave is None else np.minimum(leave, far)
            found = (enter <= leave) & (enter > NEAR) & (enter < zr)
            zr[found] = enter[found]
            hit2[v0:v1, u0:u1][found] = k
        return depth, hit

    def visible(self, P: np.ndarray, centre: np.ndarray, yaw: np.ndarray, half: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Boxes that may be seen, nearest first: indices, pixel rectangles ``(u0, u1, v0, v1)`` and nearest z.

        A box's rectangle bounds the projection of the box clipped to the near plane: its corners in front of the
        plane and the points where its edges cross it.
        """
        H, W = self.size
        local = CORNERS[None] * half[:, None, :]  # (N, 8, 3)
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        world = np.stack((c * local[..., 0] + s * local[..., 2], local[..., 1], -s * local[..., 0] + c * local[..., 2]),
                         axis=-1) + centre[:, None, :]
        cam = (world - P[:3, 3]) @ P[:3, :3]  # (N, 8, 3) camera coordinates
        z = cam[..., 2]
        keep = np.flatnonzero((z.max(1) > NEAR) & (z.min(1) < FAR))
        cam, z = cam[keep], z[keep]
        a, b = cam[:, EDGES[:, 0]], cam[:, EDGES[:, 1]]  # (n, 12, 3) edge end points
        za, zb = a[..., 2:], b[..., 2:]
        crossing = (za - NEAR) * (zb - NEAR) < 0
        cut = a + (NEAR - za) / np.where(crossing, zb - za, 1.0) * (b - a)
        points = np.concatenate((cam, cut), axis=1)
        inside = np.concatenate((z >= NEAR, crossing[..., 0]), axis=1)
        zs = np.maximum(points[..., 2], NEAR)
        u = self.K[0, 0] * points[..., 0] / zs + self.K[0, 2]
        v = self.K[1, 1] * points[..., 1] / zs + self.K[1, 2]
        u0 = np.floor(np.where(inside, u, np.inf).min(1)).clip(0, W)
        u1 = (np.ceil(np.where(inside, u, -np.inf).max(1)) + 1).clip(0, W)
        v0 = np.floor(np.where(inside, v, np.inf).min(1)).clip(0, H)
        v1 = (np.ceil(np.where(inside, v, -np.inf).max(1)) + 1).clip(0, H)
        rects = np.stack((u0, u1, v0, v1), 1).astype(int)
        nearest = np.maximum(z.min(1), NEAR)
        sel = np.flatnonzero((rects[:, 1] > rects[:, 0]) & (rects[:, 3] > rects[:, 2]))
        sel = sel[np.argsort(nearest[sel], kind="stable")]
        return keep[sel], rects[sel], nearest[sel]

    def shade_boxes(self, t: int, box: np.ndarray, X: np.ndarray, d: np.ndarray, reach: np.ndarray) -> np.ndarray:
        """``(n, 3)`` lit albedo of box hits at world points ``X`` ``(3, n)`` seen along rays ``d`` ``(3, n)``.

        ``reach`` ``(n,)`` is the size of a pixel at each hit, across the ray (metres).
        """
        boxes, n = self.scene.boxes, np.arange(len(box))
        centre, yaw = self.scene.world_boxes(t)
        c, s = np.cos(yaw[box]).astype(np.float32), np.sin(yaw[box]).astype(np.float32)
        rel = X.T - centre[box].astype(np.float32)
        local = np.stack((c * rel[:, 0] - s * rel[:, 2], rel[:, 1], s * rel[:, 0] + c * rel[:, 2]), axis=1)
        half = boxes.half[box].astype(np.float32)
        axis = np.argmax(np.abs(local) / half, axis=1)
        zero = np.zeros_like(c)
        ex, ey, ez = np.stack((c, zero, -s)), np.stack((zero, zero + 1, zero)), np.stack((s, zero, c))  # box axes
        normal = np.choose(axis, (ex, ey, ez)) * np.sign(local[n, axis])
        side = axis != 1
        along = np.where(axis == 0, 2, 0)  # the local axis that runs horizontally across a vertical face
        tu = np.where(axis == 0, ez, ex)
        tv = np.where(side, ey, ez)
        fu, fv = footprints(reach, d, tu, tv, normal)
        surface = Surface(u=local[n, along] + half[n, along], v=np.where(side, half[:, 1] - local[:, 1], local[:, 2] +
                          half[:, 2]), side=side, front=axis == 2, width=2 * half[n, along], height=2 * half[:, 1],
                          color=boxes.color[box], style=boxes.style[box], seed=(box % 97).astype(np.float32) * 7.3,
                          fu=fu, fv=fv)
        rgb = np.zeros((len(box), 3), np.float32)
        material = boxes.material[box]
        for m in np.unique(material):
            idx = np.flatnonzero(material == m)
            rgb[idx] = SHADERS[Material(m)](subset(surface, idx))
        light = AMBIENT + DIFFUSE * np.clip(self.scene.sun.astype(np.float32) @ normal, 0.0, None)
        return np.clip(rgb * light[:, None], 0.0, 1.0)

    def motion(self, t: int, depth: np.ndarray, owner: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Flow, residual flow, next-frame depth (each ``(2 | 1, N)``) and the moving mask ``(N,)``."""
        scene = self.scene
        P0, P1 = scene.camera[t], scene.camera[t + 1]
        motion = scene.motion(t)
        to_next = np.linalg.inv(P1)[None] @ motion @ P0[None]  # (A + 1, 4, 4) camera t -> camera t+1 per owner
        moves = np.abs(motion - np.eye(4)).max(axis=(1, 2)) > 1e-9
        X = self.rays * depth  # (3, N) camera-t points
        rigid = self.project(to_next[0], X)
        full = rigid.copy()
        moving = moves[owner]
        m = np.flatnonzero(moving)
        T = to_next[owner[m]].astype(np.float32)
        Xm = np.einsum("nij,jn->in", T[:, :3, :3], X[:, m]) + T[:, :3, 3].T
        full[:, m] = self.uv(Xm)
        next_depth = (to_next[0, 2, :3].astype(np.float32) @ X + np.float32(to_next[0, 2, 3])).astype(np.float32)
        next_depth[m] = Xm[2]
        flow = (full - self.pixels).astype(np.float32)
        residual = np.zeros_like(flow)
        residual[:, m] = full[:, m] - rigid[:, m]
        return flow, residual, next_depth, moving

    def project(self, T: np.ndarray, X: np.ndarray) -> np.ndarray:
        """``(2, N)`` pixels of camera-``t`` points ``X`` ``(3, N)`` in the camera ``T`` maps them to."""
        T = T.astype(np.float32)
        return self.uv(T[:3, :3] @ X + T[:3, 3:])

    def uv(self, Xc: np.ndarray) -> np.ndarray:
        """``(2, N)`` pixel coordinates of camera points ``(3, N)``."""
        z = np.where(np.abs(Xc[2]) > 1e-6, Xc[2], 1e-6)
        K = self.K.astype(np.float32)
        return np.stack((K[0, 0] * Xc[0] / z + K[0, 2], K[1, 1] * Xc[1] / z + K[1, 2]))


def footprints(reach: np.ndarray, d: np.ndarray, tu: np.ndarray, tv: np.ndarray, normal: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Lengths along a surface's two tangents that one pixel covers (the extents of its footprint ellipse).

    A pixel of size ``reach`` across the ray covers ``reach / cos`` along the ray's projection onto the surface
    (``cos`` between ray and normal) and ``reach`` across it; the ellipse's extent along each tangent is what a box
    filter along that tangent must span.

    Args:
        reach: ``(n,)`` pixel size across the ray at the hit (metres).
        d: ``(3, n)`` ray directions (any length).
        tu: ``(3,)`` or ``(3, n)`` unit tangent of the surface's ``u`` coordinate.
        tv: ``(3,)`` or ``(3, n)`` unit tangent of its ``v`` coordinate.
        normal: ``(3,)`` or ``(3, n)`` unit normal.

    Returns:
        ``(n,)`` float32 extents along ``u`` and along ``v``.
    """
    d = d / np.linalg.norm(d, axis=0)
    dot = lambda a: np.einsum("kn,kn->n", d, np.broadcast_to(a.reshape(3, -1), d.shape))  # noqa: E731
    cos = np.maximum(np.abs(dot(normal)), 0.05)
    au, av = dot(tu), dot(tv)
    sin = np.maximum(np.hypot(au, av), 1e-6)
    au, av = au / sin, av / sin
    fu = reach * np.sqrt((au / cos) ** 2 + av**2)
    fv = reach * np.sqrt((av / cos) ** 2 + au**2)
    return fu.astype(np.float32), fv.astype(np.float32)


def subset(surface: Surface, idx: np.ndarray) -> Surface:
    """The rows ``idx`` of every field of ``surface``."""
    return Surface(**{name: getattr(surface, name)[idx] for name in Surface.__dataclass_fields__})
