"""Synthetic cameras and textures with analytic answers, shared by the geometry tests."""

from __future__ import annotations

import torch


def pinhole(H: int, W: int, f: float, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``(1, 3, 3)`` intrinsics with focal length ``f`` px and the principal point at the image centre."""
    return torch.tensor([[[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]]], dtype=dtype)


def translation(tx: float, ty: float, tz: float, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``(1, 4, 4)`` pose ``X_tgt = X_src + t``."""
    T = torch.eye(4, dtype=dtype)[None].clone()
    T[0, :3, 3] = torch.tensor([tx, ty, tz], dtype=dtype)
    return T


class BilinearTexture:
    """Per-channel texture ``a + b u + c v + d u v`` of pixel coordinates.

    Bilinear interpolation reproduces such a texture exactly, and an average over a block equals its value at the
    block centre, so warped and downsampled images of it have exact analytic values.
    """

    def __init__(self, channels: int = 3, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        self.coeffs = torch.rand(4, channels, generator=g, dtype=torch.float64)
        self.coeffs[1:3] = (self.coeffs[1:3] - 0.5) * 0.02  # gradients of about 0.01 per pixel
        self.coeffs[3] = (self.coeffs[3] - 0.5) * 2e-4

    def at(self, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Texture at pixel positions ``u, v`` of shape ``(H, W)``, as ``(1, C, H, W)``."""
        a, b, c, d = (x.view(-1, 1, 1) for x in self.coeffs)
        u, v = u.double(), v.double()
        return (a + b * u + c * v + d * u * v)[None]

    def image(self, H: int, W: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """``(1, C, H, W)`` texture sampled at the pixel centres."""
        v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
        return self.at(u, v).to(dtype)
