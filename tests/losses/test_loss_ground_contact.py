"""Ground contact against a rendered pinhole scene: a vertical face standing on the ground plane."""

import math

import pytest
import torch

from filterkit.losses import ground_contact_depth, ground_contact_loss

ROAD, BUILDING, SKY, PERSON, CAR = 0, 2, 10, 11, 13
F, HEIGHT, CY = 100.0, 1.5, 9.5  # focal length (px), camera height (m), horizon between rows 9 and 10


def street(face_depth: float, rows: int = 40, cols: int = 3, top: int = 14) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth and labels of a level pinhole camera over the ground plane, a car's vertical rear face at
    ``face_depth`` from row ``top`` down to the ground, sky above: the ground of row ``v`` lies at
    ``F * HEIGHT / (v - CY)``, and is hidden by the face where it would be farther."""
    v = torch.arange(rows, dtype=torch.float64).view(rows, 1).expand(rows, cols)
    ground = F * HEIGHT / (v - CY).clamp(min=1e-9)
    is_ground = (v > CY) & (ground < face_depth)
    labels = torch.where(is_ground, ROAD, torch.where(v >= top, CAR, SKY))
    depth = torch.where(is_ground, ground, torch.where(v >= top, torch.full_like(v, face_depth), 1000.0))
    return depth.view(1, 1, rows, cols), labels.view(1, rows, cols).long()


def test_contact_is_the_faces_depth_when_it_meets_the_ground_between_rows():
    depth, labels = street(10.0)  # meets the ground at row 24.5: the face covers rows 14-24, the road rows 25-39
    contact, valid = ground_contact_depth(depth, labels)
    face = labels.unsqueeze(1) == CAR
    assert valid.equal(face) and int(face[0, 0, :, 0].sum()) == 11
    torch.testing.assert_close(contact[face], torch.full_like(contact[face], 10.0))
    assert (contact[~valid] == 0).all()


@pytest.mark.parametrize("face_depth", [6.0, 7.3, 12.0, 25.0])
def test_contact_is_within_half_a_row_of_the_faces_depth(face_depth):
    depth, labels = street(face_depth)
    contact, valid = ground_contact_depth(depth, labels)
    boundary = CY + F * HEIGHT / face_depth  # the row where the face meets the ground
    first_ground = math.floor(boundary) + 1
    # the contact is extrapolated to half a row above the first ground row; the boundary lies within that row
    lo, hi = F * HEIGHT / (first_ground - CY), F * HEIGHT / (first_ground - 1 - CY)
    assert ((contact[valid] >= lo - 1e-9) & (contact[valid] <= hi + 1e-9)).all()
    assert contact[valid].sub(face_depth).abs().max() / face_depth <= 0.5 / (boundary - 0.5 - CY)


def test_a_contact_needs_one_standing_class_all_the_way_down_to_the_ground():
    depth, labels = street(10.0, cols=4)
    labels[0, 14:18, 1] = PERSON  # a person's head above the car: stands on the car, not on the ground
    labels[0, 20, 2] = 255  # an unlabelled pixel inside the face ends the contact of the rows above it
    labels[0, 20:25, 3] = BUILDING  # a car seen above the foot of a building: only the building stands here
    _, valid = ground_contact_depth(depth, labels)
    column = valid[0, 0]
    assert column[14:25, 0].all() and not column[:14, 0].any()
    assert not column[14:18, 1].any() and column[18:25, 1].all()
    assert not column[14:21, 2].any() and column[21:25, 2].all()
    assert not column[14:20, 3].any() and column[20:25, 3].all()


def test_a_single_ground_row_gives_its_own_depth():
    depth = torch.tensor([9.0, 9.0, 3.0]).view(1, 1, 3, 1)
    contact, valid = ground_contact_depth(depth, torch.tensor([CAR, CAR, ROAD]).view(1, 3, 1))
    assert contact.flatten().tolist() == [3.0, 3.0, 0.0] and valid.flatten().tolist() == [True, True, False]


def test_loss_is_the_log_ratio_and_teaches_only_the_standing_pixels():
    depth, labels = street(10.0)
    depth = torch.where(labels.unsqueeze(1) == CAR, 2 * depth, depth).requires_grad_()  # the face twice too far
    loss = ground_contact_loss(depth, labels)
    assert loss.item() == pytest.approx(math.log(2.0))
    loss.backward()
    face = labels.unsqueeze(1) == CAR
    torch.testing.assert_close(depth.grad[face], 1 / (int(face.sum()) * depth.detach()[face]))
    assert (depth.grad[~face] == 0).all()  # the ground's depth is the detached target


def test_loss_without_standing_pixels_is_a_connected_zero():
    depth = torch.rand(2, 1, 5, 6).add(1).requires_grad_()
    loss = ground_contact_loss(depth, torch.full((2, 5, 6), ROAD))
    loss.backward()
    assert loss.item() == 0 and depth.grad is not None


def test_shapes_are_checked():
    with pytest.raises(ValueError, match=r"labels and depth shape must agree"):
        ground_contact_depth(torch.rand(1, 1, 5, 6), torch.zeros(1, 5, 7, dtype=torch.long))
