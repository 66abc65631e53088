"""Training: the recipe's stages, checkpoints that survive a kill, data-parallel runs under ``torchrun``.

Entry point: :func:`filterkit.train.engine.train` (``filterkit train RECIPE [--stage N] [--resume] [--output DIR]``),
also reachable as ``filterkit.train.train``; see ``docs/training.md``.
"""

from typing import Any

__all__ = ["train"]


def __getattr__(name: str) -> Any:  # the engine imports the model and losses: load it when first used
    if name == "train":
        from filterkit.train.engine import train

        return train
    raise AttributeError(f"module 'filterkit.train' has no attribute {name!r}")
