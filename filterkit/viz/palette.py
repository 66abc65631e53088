"""The Cityscapes colours of the train ids, as a lookup table for label maps.

The colours are the official ones of :data:`filterkit.data.labels.PALETTE`; ignored pixels (``255``) and any id
without a class are black.
"""

from __future__ import annotations

import numpy as np

from filterkit.data.labels import IGNORE_INDEX, PALETTE

IGNORE_COLOR = (0, 0, 0)
"""RGB colour of pixels without a class (train id ``255``)."""


def palette_lut() -> np.ndarray:
    """A ``(256, 3)`` uint8 table: row ``i`` is the RGB colour of train id ``i``.

    Example:
        >>> palette_lut()[[0, 13, 255]].tolist()
        [[128, 64, 128], [0, 0, 142], [0, 0, 0]]
    """
    lut = np.zeros((256, 3), dtype=np.uint8)
    lut[: len(PALETTE)] = np.asarray(PALETTE, dtype=np.uint8)
    lut[IGNORE_INDEX] = IGNORE_COLOR
    return lut
