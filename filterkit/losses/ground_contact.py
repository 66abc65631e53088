"""Ground contact: what stands on the ground is as far away as the ground it stands on (not in the paper).

Self-supervised depth cannot learn the depth of a vehicle that moves with the camera: it does not move in the
image, so any depth explains it, and auto-masking leaves it out of ``L_Photo`` (eq. 3). Its depth is then
guessed from the layout of the scene, far behind it. But a vehicle, a person or a wall stands on the road, and
for a level camera every point of a vertical surface above a ground point ``(X, 0, Z)`` has the camera depth
``Z`` of that point: its pixels share the image column and the depth of the ground where the surface meets it.
The road's depth is what the view synthesis learns well. This module reads, for every pixel of a standing class,
the depth of the ground at the foot of its column, and :func:`ground_contact_loss` pulls the pixel's depth there.

Along each column, upwards from the bottom of the image: a ground pixel sets the contact depth, pixels of one
standing class directly above it (the same class all the way down to the ground) take it, and any other pixel
ends the column's contact. The contact lies at the boundary between the last ground pixel and the first pixel
above it, half a row above the ground pixel's centre; since the inverse depth of a plane is affine in the image
row, it is extrapolated there from the two ground pixels below the boundary.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from filterkit.geometry.shapes import check_same, check_shape

#: Cityscapes train ids of the ground (road, sidewalk, terrain).
GROUND_CLASSES = (0, 1, 9)
#: Cityscapes train ids of what stands on the ground with vertical faces (building, wall, fence, pole, person,
#: rider, car, truck, bus, train, motorcycle, bicycle).
STANDING_CLASSES = (2, 3, 4, 5, 11, 12, 13, 14, 15, 16, 17, 18)


def ground_contact_depth(depth: torch.Tensor, labels: torch.Tensor, ground: Sequence[int] = GROUND_CLASSES,
                         standing: Sequence[int] = STANDING_CLASSES) -> tuple[torch.Tensor, torch.Tensor]:
    """The depth of the ground at the foot of every standing pixel's column.

    Args:
        depth: ``(B, 1, H, W)`` depth (positive), read at the ground pixels.
        labels: ``(B, H, W)`` class ids (train ids; any id not in ``ground`` or ``standing`` ends a contact).
        ground: the ids of the ground.
        standing: the ids of what stands on it.

    Returns:
        ``(contact, valid)``, both ``(B, 1, H, W)``: the contact depth, and True at the standing pixels that have
        one. A contact seen over a single ground row is that row's depth (no second row to extrapolate from).

    Example:
        >>> depth = torch.tensor([9.0, 9.0, 4.0, 2.0]).view(1, 1, 4, 1)  # a car over two rows of road
        >>> contact, valid = ground_contact_depth(depth, torch.tensor([13, 13, 0, 0]).view(1, 4, 1))
        >>> contact.flatten().tolist(), valid.flatten().tolist()  # 1/D = 1/4 + (1/4 - 1/2) / 2 at the foot
        ([8.0, 8.0, 0.0, 0.0], [True, True, False, False])
    """
    B, _, H, W = check_shape("depth", depth, "B 1 H W")
    check_same("labels and depth shape", labels=tuple(check_shape("labels", labels, "B H W")), depth=(B, H, W))
    is_ground = torch.isin(labels, torch.as_tensor(ground, device=labels.device))
    is_standing = torch.isin(labels, torch.as_tensor(standing, device=labels.device))
    inverse = 1.0 / depth[:, 0]
    contact = torch.zeros_like(inverse)
    valid = torch.zeros_like(is_ground)
    foot = torch.zeros_like(inverse[:, 0])  # inverse depth at the foot of each column's current chain
    chain = torch.full_like(labels[:, 0], -1)  # class standing on the current foot; -2 right above the ground
    below = torch.zeros_like(inverse[:, 0])  # inverse depth of the ground pixel below the current one
    below_ground = torch.zeros_like(is_ground[:, 0])
    for y in range(H - 1, -1, -1):
        row, g, s = labels[:, y], is_ground[:, y], is_standing[:, y]
        takes = s & ((chain == -2) | (chain == row))
        contact[:, y] = torch.where(takes, foot, contact[:, y])
        valid[:, y] = takes
        at_foot = inverse[:, y] + 0.5 * (inverse[:, y] - below)
        foot = torch.where(g, torch.where(below_ground, at_foot, inverse[:, y]), foot)
        chain = torch.where(g, torch.full_like(chain, -2), torch.where(takes, row, torch.full_like(chain, -1)))
        below, below_ground = inverse[:, y], g
    contact = torch.where(valid, 1.0 / contact.clamp(min=1e-6), torch.zeros_like(contact))
    return contact.unsqueeze(1), valid.unsqueeze(1)


def ground_contact_loss(depth: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Mean ``|log D - log D_contact|`` over the standing pixels with a ground contact; the contact depth, read
    from ``depth`` itself, is detached: the ground teaches what stands on it, not the other way round.

    Args:
        depth: ``(B, 1, H, W)`` depth.
        labels: ``(B, H, W)`` train ids.

    Returns:
        Scalar loss; 0, still connected to the graph, when no pixel has a contact.
    """
    contact, valid = ground_contact_depth(depth.detach(), labels)
    error = (depth.clamp(min=1e-6).log() - contact.clamp(min=1e-6).log()).abs()
    return (error * valid).sum() / valid.sum().clamp(min=1)
