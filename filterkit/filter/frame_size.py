"""The frame sizes a filter runs on: heights and widths that are positive multiples of its stride (the image
encoder's coarsest, ``FeatureInfo.stride``)."""

from __future__ import annotations


def frame_size_problem(size: tuple[int, int], stride: int) -> str | None:
    """Why frames of ``size`` ``(H, W)`` cannot run through a filter of ``stride``, with the nearest size below that
    can; None where they can.

    Example:
        >>> print(frame_size_problem((50, 100), 8))
        50x100: the filter runs on frames whose height and width are positive multiples of its stride 8, e.g. 48x96
    """
    H, W = size
    if H >= stride and W >= stride and not H % stride and not W % stride:
        return None
    fit = f", e.g. {H - H % stride}x{W - W % stride}" if min(H, W) >= stride else ""
    return (f"{H}x{W}: the filter runs on frames whose height and width are positive multiples of its stride "
            f"{stride}{fit}")
