"""Albedo of every surface: one shader per material, the street surface and the sky.

Shaders read surface coordinates in metres, so patterns are fixed to the surface and move with it; every pattern
is filtered over the pixel footprint (``noise.py``). Each shader gives a photometric gradient almost everywhere:
facades have windows, floors and plaster noise, the road has asphalt grain, patches and markings, the sky a
gradient and clouds. Classes that look alike on purpose: walls and facades share plaster colours, terrain and
vegetation share greens, buses and trucks share paints and window bands.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from filterkit.data.synthetic.noise import band, noise, stripes
from filterkit.data.synthetic.paths import Grid
from filterkit.data.synthetic.primitives import Material, TrainId

GLASS = np.array([0.16, 0.19, 0.24], np.float32)
DARK = np.array([0.05, 0.05, 0.06], np.float32)


@dataclass
class Surface:
    """The box surface seen by ``n`` pixels.

    Attributes:
        u: ``(n,)`` horizontal coordinate on the face (metres from its left edge; on top faces, local x from the
            box's edge, ``x + half_x``).
        v: ``(n,)`` height above the box's bottom (on top faces, local z from the box's edge, ``z + half_z``).
        side: ``(n,)`` bool, True on vertical faces.
        front: ``(n,)`` bool, True on the faces crossed by the box's local z axis.
        width: ``(n,)`` extent of the face along ``u``.
        height: ``(n,)`` height of the box.
        color: ``(n, 3)`` base albedo.
        style: ``(n, 4)`` material parameters.
        seed: ``(n,)`` offset (metres) that decorrelates the noise of different boxes.
        fu: ``(n,)`` length along ``u`` that one pixel covers (metres; larger where the face is seen edge-on).
        fv: ``(n,)`` length along ``v`` that one pixel covers.
    """

    u: np.ndarray
    v: np.ndarray
    side: np.ndarray
    front: np.ndarray
    width: np.ndarray
    height: np.ndarray
    color: np.ndarray
    style: np.ndarray
    seed: np.ndarray
    fu: np.ndarray
    fv: np.ndarray

    def grain(self, cell: float, su: float = 1.0, sv: float = 1.0, shift: float = 0.0) -> np.ndarray:
        """``(n, 1)`` noise of texel size ``cell`` at ``(su u, sv v)`` on this surface (stretched by ``1/s``)."""
        footprint = np.sqrt(su * self.fu * sv * self.fv)
        return noise(su * self.u + self.seed, sv * self.v + shift, cell, footprint)[:, None]


def mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``a (1 - t) + b t`` with ``t`` of shape ``(n,)`` broadcast over colour channels."""
    return a + (b - a) * t[:, None]


def facade(f: Surface) -> np.ndarray:
    """Plaster (plain, banded or panelled) with rows of windows, shop windows on the ground floor, a dark roof."""
    spacing, floor, duty, variant = f.style.T
    wall = f.color * (0.6 + 0.8 * f.grain(0.04))
    wall *= 1.0 - 0.08 * np.where(variant == 1, stripes(f.v, 0.5, 0.15, f.fv), 0.0)[:, None]
    wall *= 1.0 - 0.10 * np.where(variant == 2, stripes(f.u, 1.2, 0.1, f.fu), 0.0)[:, None]
    upper = stripes(f.u, spacing, duty, f.fu, 0.5 * spacing * (1 - duty)) * stripes(f.v, floor, 0.5, f.fv, 0.3 * floor)
    shop = stripes(f.u, 2 * spacing, 0.8, f.fu, 0.1 * spacing) * band(f.v, 0.4, 0.8 * floor, f.fv)
    window = np.where(f.v < floor, shop, upper) * band(f.v, 0.0, f.height - 0.6, f.fv)
    glass = GLASS * (0.7 + 0.8 * f.grain(0.5, 0.3, 0.3))
    rgb = mix(wall, glass, window)
    roof = f.color * 0.45 * (0.6 + 0.8 * f.grain(0.08))
    return np.where(f.side[:, None], rgb, roof)


def concrete(f: Surface) -> np.ndarray:
    """Blocks of plaster or stone with darker joints."""
    block, joint = f.style[:, 0], 0.04
    row = np.floor(f.v / block)
    joints = np.maximum(stripes(f.v, block, joint / block, f.fv),
                        stripes(f.u + 0.5 * block * (row % 2), 2 * block, joint / (2 * block), f.fu))
    return f.color * (0.6 + 0.8 * f.grain(0.03)) * (1.0 - 0.35 * joints)[:, None]


def fence(f: Surface) -> np.ndarray:
    """Vertical bars and a top rail against the dark of what lies behind."""
    bars = np.maximum(stripes(f.u, f.style[:, 1], 0.35, f.fu), band(f.v, f.height - 0.1, f.height, f.fv))
    behind = np.array([0.16, 0.20, 0.14], np.float32) * (0.6 + 0.8 * f.grain(0.1))
    return mix(behind, f.color * (0.9 + 0.2 * f.grain(0.05)), bars)


def metal(f: Surface) -> np.ndarray:
    """Brushed metal: fine vertical grain and a faint gradient with height."""
    return f.color * (0.75 + 0.4 * f.grain(0.02, 8.0, 0.5) + 0.05 * np.sin(f.v)[:, None])


SIGN_COLORS = np.array([[0.75, 0.08, 0.07], [0.08, 0.25, 0.65], [0.90, 0.75, 0.10], [0.10, 0.10, 0.10]], np.float32)


def sign(f: Surface) -> np.ndarray:
    """Sign plates: a red ring, a blue square, a yellow diamond or a black-framed white panel, grey backs."""
    du, dv = f.u / np.maximum(f.width, 1e-3) - 0.5, f.v / np.maximum(f.height, 1e-3) - 0.5
    variant = f.style[:, 0].astype(int)
    ring, square, diamond = np.hypot(du, dv), np.maximum(np.abs(du), np.abs(dv)), np.abs(du) + np.abs(dv)
    aa = 2 * np.maximum(f.fu, f.fv) / np.maximum(f.height, 1e-3)
    shape = np.choose(variant, (ring, square, diamond, square))
    inner = 1.0 - band(shape, 0.0, np.choose(variant, (0.35, 0.38, 0.42, 0.40)), aa)
    outer = band(shape, 0.0, np.choose(variant, (0.5, 0.5, 0.5, 0.48)), aa)
    white = np.full_like(f.color, 0.92)
    face = mix(mix(white, SIGN_COLORS[variant], inner), np.full_like(f.color, 0.5), 1.0 - outer)
    return np.where((f.side & ~f.front)[:, None], face, np.full_like(face, 0.55)) * (0.9 + 0.2 * f.grain(0.02))


LAMPS = np.array([[0.9, 0.1, 0.05], [0.95, 0.7, 0.05], [0.1, 0.85, 0.3]], np.float32)


def light(f: Surface) -> np.ndarray:
    """A dark housing with three lamps on its front and back, one of them lit."""
    rgb = f.color * (0.8 + 0.4 * f.grain(0.02))
    for k in range(3):
        lit = np.where(f.style[:, 0] == k, 1.0, 0.25)[:, None]
        centre = f.height * (0.8 - 0.3 * k)
        disc = band(np.hypot(f.u - f.width / 2, f.v - centre), 0.0, 0.11, np.maximum(f.fu, f.fv)) * (f.side & f.front)
        rgb = mix(rgb, LAMPS[k] * lit, disc)
    return rgb


def foliage(f: Surface) -> np.ndarray:
    """Leaves: strong high-frequency contrast over darker clumps."""
    return f.color * (0.35 + 1.76 * f.grain(0.03) * f.grain(0.15, 0.7, 0.7, 3.0))


def bark(f: Surface) -> np.ndarray:
    """Vertical bark grain."""
    return f.color * (0.6 + 0.8 * f.grain(0.02, 6.0, 0.6))


def paint(f: Surface) -> np.ndarray:
    """Vehicle paint: car bodies with wheels, cargo panels, bus and cab window bands, bike frames."""
    variant, low = f.style[:, 0], f.style[:, 1]
    rgb = f.color * (0.7 + 0.6 * f.grain(0.05)) * (1.0 + 0.12 * (f.v / np.maximum(f.height, 1e-3) - 0.5))[:, None]
    rgb = mix(rgb, DARK * 2, band(f.v, 0.0, low * f.height, f.fv) * f.side)
    panels = stripes(f.u, 0.6, 0.06, f.fu) * (variant == 1) * f.side
    rgb = mix(rgb, rgb * 0.7, panels)
    band_of_windows = band(f.v, 0.55 * f.height, 0.85 * f.height, f.fv) * (variant == 2) * f.side
    windows = band_of_windows * stripes(f.u, 1.3, 0.82, f.fu)
    rgb = mix(rgb, GLASS * (0.8 + 0.4 * f.grain(0.3)), windows)
    wheel_u = np.minimum(np.abs(f.u - 0.18 * f.width), np.abs(f.u - 0.82 * f.width))
    wheels = band(np.hypot(wheel_u, f.v - 0.25), 0.0, 0.33, np.maximum(f.fu, f.fv)) * (f.side & ~f.front)
    wheels *= variant != 3
    frame = np.maximum(stripes(f.u, 0.35, 0.3, f.fu), stripes(f.v, 0.5, 0.25, f.fv)) * (variant == 3)
    rgb = mix(rgb, DARK, np.maximum(wheels, 1.0 - frame - (variant != 3)))
    return np.where(f.side[:, None], rgb, f.color * (0.55 + 0.6 * f.grain(0.05)))


def glass(f: Surface) -> np.ndarray:
    """A car's cabin: dark windows between pillars of the body colour, a painted roof."""
    pane = band(f.u, 0.12, f.width - 0.12, f.fu) * band(f.v, 0.05, f.height - 0.08, f.fv)
    pane *= 1.0 - stripes(f.u, f.width / 2, 0.08, f.fu, f.width / 2 - 0.04 * f.width) * ~f.front
    reflection = GLASS * (0.6 + 0.9 * f.grain(0.2, 0.5))
    return np.where(f.side[:, None], mix(f.color, reflection, pane), f.color * (0.6 + 0.6 * f.grain(0.05)))


def cloth(f: Surface) -> np.ndarray:
    """Clothes: a top over trousers (or legs) of another colour, with a fine weave."""
    legs = band(f.v, 0.0, f.style[:, 3] * f.height, f.fv)
    return mix(f.color, f.style[:, :3], legs) * (0.6 + 0.8 * f.grain(0.02))


def skin(f: Surface) -> np.ndarray:
    """A head: skin with dark hair on its top third."""
    hair = band(f.v, 0.65 * f.height, f.height + 1.0, f.fv)
    return mix(f.color, DARK * 3, hair) * (0.9 + 0.2 * f.grain(0.02))


SHADERS = {Material.FACADE: facade, Material.CONCRETE: concrete, Material.FENCE: fence, Material.METAL: metal,
           Material.SIGN: sign, Material.LIGHT: light, Material.FOLIAGE: foliage, Material.BARK: bark,
           Material.PAINT: paint, Material.GLASS: glass, Material.CLOTH: cloth, Material.SKIN: skin}


@dataclass(frozen=True)
class StreetLook:
    """The colours of one scene's street surface.

    Attributes:
        asphalt: ``(3,)`` asphalt albedo.
        paving: ``(3,)`` sidewalk albedo.
        grass: ``(3,)`` terrain albedo where it is green.
        soil: ``(3,)`` terrain albedo where it is bare.
        tile: sidewalk tile size (metres).
    """

    asphalt: np.ndarray
    paving: np.ndarray
    grass: np.ndarray
    soil: np.ndarray
    tile: float


def street(x: np.ndarray, z: np.ndarray, fx: np.ndarray, fz: np.ndarray, grid: Grid, look: StreetLook
           ) -> tuple[np.ndarray, np.ndarray]:
    """Albedo and class of ground points: road with markings, sidewalks with curbs and tiles, terrain.

    Args:
        x: ``(n,)`` world x of the points.
        z: ``(n,)`` world z.
        fx: ``(n,)`` length along x that one pixel covers (metres).
        fz: ``(n,)`` length along z that one pixel covers.
        grid: the street grid.
        look: the scene's colours.

    Returns:
        ``(n, 3)`` float32 albedo and ``(n,)`` uint8 train ids (road, sidewalk or terrain).
    """
    gx = x - grid.spacing[0] * np.round(x / grid.spacing[0])  # offset from the nearest road along z
    gz = z - grid.spacing[1] * np.round(z / grid.spacing[1])
    a, b = np.abs(gx) - grid.half_width, np.abs(gz) - grid.half_width  # metres past each curb line
    rc = grid.corner_radius
    corner = (a > 0) & (b > 0) & (a < rc) & (b < rc)
    inside = np.where(corner, rc - np.hypot(rc - a, rc - b), np.minimum(a, b))  # depth into the block
    label = np.where(inside < 0, TrainId.ROAD, np.where(inside < grid.sidewalk, TrainId.SIDEWALK, TrainId.TERRAIN))
    fp = np.sqrt(fx * fz)
    grain = noise(x, z, 0.03, fp)[:, None]
    road = look.asphalt * (0.5 + 1.0 * grain) * (0.8 + 0.4 * noise(x + 40.0, z, 0.6, fp))[:, None]
    markings = np.zeros_like(x)
    lw = grid.lane_width
    for along, across, far, fa, fc in ((z, gx, b, fz, fx), (x, gz, a, fx, fz)):  # roads along z, roads along x
        on_road = far > rc
        centre = band(np.abs(across), 0.05, 0.2, fc)
        dashed = band(np.abs(np.abs(across) - lw), 0.0, 0.08, fc) * stripes(along, 6.0, 0.5, fa)
        edge = band(np.abs(np.abs(across) - 2 * lw), 0.0, 0.08, fc)
        zebra = stripes(across, 1.0, 0.5, fc) * band(far, 0.8, grid.sidewalk - 0.3, fa) * (np.abs(across) < 2 * lw)
        markings = np.maximum(markings, np.maximum(np.maximum(centre, dashed), edge) * on_road + zebra * (far > 0))
    road = mix(road, np.full_like(road, 0.82) * (0.9 + 0.2 * grain), markings * 0.9)
    tiles = np.maximum(stripes(x, look.tile, 0.06, fx), stripes(z, look.tile, 0.06, fz))
    paving = look.paving * (0.85 + 0.3 * grain) * (1.0 - 0.25 * tiles)[:, None]
    paving = mix(paving, np.full_like(paving, 0.72), band(inside, 0.0, 0.25, fp))
    bare = noise(x * 0.5 + 7.0, z * 0.5, 0.5, 0.5 * fp)
    terrain = mix(look.grass, look.soil, np.clip(2.5 * bare - 1.0, 0.0, 1.0)) * (0.55 + 0.9 * grain)
    fi = np.maximum(fx, fz)  # footprint across the curb lines (which run along x or z)
    on_road, on_sidewalk = band(inside, -np.inf, 0.0, fi), band(inside, 0.0, grid.sidewalk, fi)
    rgb = mix(mix(terrain, paving, on_sidewalk / np.maximum(1.0 - on_road, 1e-6)), road, on_road)
    return rgb.astype(np.float32), label.astype(np.uint8)


@dataclass(frozen=True)
class SkyLook:
    """One scene's sky: ``zenith`` and ``horizon`` colours (``(3,)``) and ``clouds`` cover in ``[0, 1]``."""

    zenith: np.ndarray
    horizon: np.ndarray
    clouds: float


def sky(direction: np.ndarray, pixel: float, look: SkyLook) -> np.ndarray:
    """Albedo of the sky seen along unit world directions ``(n, 3)`` (y down): a gradient and clouds.

    Clouds lie on a plane three units above the camera (coordinates ``3 xz / up``), so they have no seam and shrink
    towards the horizon; ``pixel`` is the angular size of a pixel (radians), which sets their filter width.
    """
    up = np.maximum(-direction[:, 1], 0.0)
    rgb = mix(look.horizon, look.zenith, np.sqrt(np.arcsin(np.minimum(up, 1.0)) / (np.pi / 2)))
    lift = np.maximum(up, 0.05)
    px, pz = 3.0 * direction[:, 0] / lift, 3.0 * direction[:, 2] / lift
    fp = (3.0 * pixel / lift**2).astype(np.float32)
    cover = noise(px, pz, 0.02, fp) * noise(0.5 * px + 9.0, 0.5 * pz, 0.03, 0.5 * fp)
    cloud = np.clip((cover * 1.8 - (1.0 - look.clouds)) * 3.0, 0.0, 1.0) * np.clip(up * 8.0, 0.0, 1.0)
    haze = 0.92 + 0.16 * noise(px + 3.0, pz, 0.002, fp)[:, None]
    return (mix(rgb, np.full_like(rgb, 0.92) * (0.85 + 0.3 * cover[:, None]), cloud) * haze).astype(np.float32)
