"""Per-frame camera nuisance: motion blur, exposure and white-balance flicker, sensor noise, 8-bit quantisation.

These change from frame to frame independently, as an auto-exposure camera's do, so that a single frame is
ambiguous (a dark car in an underexposed frame, a grey wall under a colour cast) and a filter that integrates over
time has something to gain. The flicker of every frame is mild, so that photometric losses still hold between
neighbouring frames; a few "glitch" frames (an exposure jump and much more noise) are where memory pays most.
The ground truth is untouched: it describes the scene, not the sensor. Each frame's nuisance is drawn from its own
generator seeded by ``(scene seed, frame index)``, so a frame looks the same whichever frames are rendered with it.
"""

from __future__ import annotations

import numpy as np
import pydantic

from filterkit.data.synthetic.noise import bilinear

BLUR_TAPS = 7


class Nuisance(pydantic.BaseModel, extra="forbid", frozen=True):
    """Strength of each nuisance (all zero: clean renders, only quantised to 8 bits).

    Attributes:
        exposure: standard deviation of the log exposure gain of a frame.
        white_balance: standard deviation of the log gain of each colour channel of a frame.
        noise: standard deviation of the sensor noise at mid grey (it grows with the signal, as shot noise does;
            the level itself varies from frame to frame by a log-normal factor).
        blur_probability: chance that a frame is motion-blurred.
        blur_extent: fraction of the motion to the next frame during which the shutter of a blurred frame is open.
        glitch_probability: chance that a frame is a glitch: its log exposure jumps by ``glitch_strength`` (up or
            down) and its noise grows ``1 + 6 glitch_strength`` times.
        glitch_strength: size of a glitch.
    """

    exposure: float = pydantic.Field(0.05, ge=0.0)
    white_balance: float = pydantic.Field(0.03, ge=0.0)
    noise: float = pydantic.Field(0.01, ge=0.0)
    blur_probability: float = pydantic.Field(0.1, ge=0.0, le=1.0)
    blur_extent: float = pydantic.Field(0.8, ge=0.0)
    glitch_probability: float = pydantic.Field(0.1, ge=0.0, le=1.0)
    glitch_strength: float = pydantic.Field(0.5, ge=0.0)


def motion_blur(rgb: np.ndarray, flow: np.ndarray, extent: float) -> np.ndarray:
    """Averages the image along each pixel's motion: ``mean_a rgb(p + a flow(p))``, ``a`` in ``[-e/2, e/2]``.

    Args:
        rgb: ``(H, W, 3)`` float32 image.
        flow: ``(H, W, 2)`` forward flow to the next frame (pixels).
        extent: ``e``, the fraction of that motion the shutter is open.

    Returns:
        ``(H, W, 3)`` float32 blurred image.
    """
    H, W = rgb.shape[:2]
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    taps = np.linspace(-extent / 2, extent / 2, BLUR_TAPS, dtype=np.float32)
    return sum(bilinear(rgb, u + a * flow[..., 0], v + a * flow[..., 1]) for a in taps) / BLUR_TAPS


def apply_nuisance(rgb: np.ndarray, flow: np.ndarray, how: Nuisance, seed: int, frame: int) -> np.ndarray:
    """The 8-bit image a real camera would record of a clean render.

    Args:
        rgb: ``(H, W, 3)`` float32 clean render in ``[0, 1]``.
        flow: ``(H, W, 2)`` its forward flow (for motion blur).
        how: nuisance strengths.
        seed: the scene's seed.
        frame: the frame's index in its sequence.

    Returns:
        ``(H, W, 3)`` uint8 image.
    """
    rng = np.random.default_rng([seed, frame, 7])
    blurred, glitched, up = rng.random() < how.blur_probability, rng.random() < how.glitch_probability, rng.random()
    gains, level = rng.normal(size=4), rng.normal()
    noise = rng.standard_normal(rgb.shape, dtype=np.float32)
    if blurred and how.blur_extent > 0:
        rgb = motion_blur(rgb, flow, how.blur_extent)
    glitch = how.glitch_strength if glitched else 0.0
    log_gain = how.exposure * gains[0] + how.white_balance * gains[1:] + (glitch if up < 0.5 else -glitch)
    out = rgb * np.exp(log_gain).astype(np.float32)
    sigma = how.noise * np.exp(0.4 * level) * (1.0 + 6.0 * glitch)
    out = out + (sigma * np.sqrt((0.25 + np.clip(out, 0, 1)) / 0.75) * noise).astype(np.float32)
    return np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8)
