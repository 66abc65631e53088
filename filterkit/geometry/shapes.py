"""Shape checks shared by the geometry and loss functions.

A wrong shape is reported with the tensor's name, the expected layout and the actual shape, in the manner of
kornia's ``KORNIA_CHECK_SHAPE`` (``kornia/core/check.py``) but naming the argument.
"""

from __future__ import annotations

import torch


def check_shape(name: str, tensor: torch.Tensor, spec: str) -> tuple[int, ...]:
    """Check that ``tensor`` has the layout ``spec`` and return its shape.

    Args:
        name: the argument's name, used in the message (e.g. ``"depth"``).
        tensor: the tensor to check.
        spec: space-separated dimensions, each a number that must match exactly or a letter that matches any size
            (e.g. ``"B 1 H W"``). Equal letters are not required to be equal sizes here; callers compare sizes that
            must agree across tensors with :func:`check_same`.

    Returns:
        ``tuple(tensor.shape)``.

    Raises:
        TypeError: if ``tensor`` is not a tensor.
        ValueError: if its shape does not fit ``spec``.

    Example:
        >>> check_shape("K", torch.eye(3)[None], "B 3 3")
        (1, 3, 3)
    """
    dims = spec.split()
    if not isinstance(tensor, torch.Tensor):
        raise TypeError(f"{name}: expected a tensor of shape ({', '.join(dims)}), got {type(tensor).__name__}")
    shape = tuple(tensor.shape)
    fits = len(shape) == len(dims) and all(not d.isdigit() or int(d) == s for d, s in zip(dims, shape))
    if not fits:
        raise ValueError(f"{name}: expected shape ({', '.join(dims)}), got {shape}")
    return shape


def check_same(what: str, **sizes: int) -> None:
    """Check that sizes which must agree across tensors do agree.

    Args:
        what: the quantity being compared, used in the message (e.g. ``"batch size"``).
        **sizes: one size per tensor, keyed by the tensor's name.

    Raises:
        ValueError: if the sizes differ.

    Example:
        >>> check_same("batch size", src=2, depth=2, K=2)
    """
    if len(set(sizes.values())) > 1:
        listed = ", ".join(f"{k}={v}" for k, v in sizes.items())
        raise ValueError(f"{what} must agree: {listed}")
