"""``filterkit bench``: the paper's appendix tables of parameters, time per frame and FPS for our code."""

from filterkit.bench.run import bench, format_table

__all__ = ["bench", "format_table"]
