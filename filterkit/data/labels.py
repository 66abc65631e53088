"""Cityscapes label ids, the 19 training classes and their colours.

The table is the official one of cityscapesScripts (``cityscapesscripts/helpers/labels.py``, Cordts et al., "The
Cityscapes Dataset for Semantic Urban Scene Understanding", CVPR 2016): ``*_gtFine_labelIds.png`` stores the 34 label
ids (0..33), training and evaluation use the 19 train ids (0..18), every other id maps to :data:`IGNORE_INDEX`.
The license plate (id -1) never appears in a label image.
"""

from __future__ import annotations

import torch
from torch import Tensor

from filterkit.errors import DataError

IGNORE_INDEX = 255
"""Train id of pixels that are not evaluated (void classes, unlabelled frames)."""

NUM_CLASSES = 19

CLASS_NAMES = (
    "road", "sidewalk", "building", "wall", "fence", "pole", "traffic light", "traffic sign", "vegetation",
    "terrain", "sky", "person", "rider", "car", "truck", "bus", "train", "motorcycle", "bicycle",
)
"""Name of each train id, ``CLASS_NAMES[train_id]``."""

PALETTE = (
    (128, 64, 128), (244, 35, 232), (70, 70, 70), (102, 102, 156), (190, 153, 153), (153, 153, 153),
    (250, 170, 30), (220, 220, 0), (107, 142, 35), (152, 251, 152), (70, 130, 180), (220, 20, 60),
    (255, 0, 0), (0, 0, 142), (0, 0, 70), (0, 60, 100), (0, 80, 100), (0, 0, 230), (119, 11, 32),
)
"""Official RGB colour (uint8) of each train id, ``PALETTE[train_id]``."""

LABEL_ID_TO_TRAIN_ID = {
    7: 0, 8: 1, 11: 2, 12: 3, 13: 4, 17: 5, 19: 6, 20: 7, 21: 8, 22: 9, 23: 10,
    24: 11, 25: 12, 26: 13, 27: 14, 28: 15, 31: 16, 32: 17, 33: 18,
}
"""Label ids (``*_labelIds.png``) of the 19 training classes; every other id is ignored."""


def _lookup_table() -> Tensor:
    table = torch.full((256,), IGNORE_INDEX, dtype=torch.int64)
    for label_id, train_id in LABEL_ID_TO_TRAIN_ID.items():
        table[label_id] = train_id
    return table


_LABEL_ID_LUT = _lookup_table()


def label_ids_to_train_ids(label_ids: Tensor) -> Tensor:
    """Converts Cityscapes label ids to train ids with the official table.

    Args:
        label_ids: integer tensor of any shape with values in ``[0, 255]`` (a ``*_labelIds.png``).

    Returns:
        int64 tensor of the same shape: train ids ``0..18``, :data:`IGNORE_INDEX` elsewhere.

    Example:
        >>> label_ids_to_train_ids(torch.tensor([7, 26, 0, 33]))
        tensor([  0,  13, 255,  18])
    """
    return _LABEL_ID_LUT[label_ids.long()]


def check_class_ids(labels: Tensor, num_classes: int, sequences: object) -> Tensor:
    """``labels`` if each is a class id in ``[0, num_classes)`` or :data:`IGNORE_INDEX`.

    Raises:
        DataError: some are not (the message names the ``sequences`` of the clips, the ids and
            ``model.num_classes``).
    """
    bad = (labels != IGNORE_INDEX) & ((labels < 0) | (labels >= num_classes))
    if bool(bad.any()):
        ids = labels[bad].unique()[:8].tolist()
        raise DataError(f"the labels of {sequences} hold class ids {ids}, outside the [0, {num_classes}) of "
                        f"model.num_classes ({IGNORE_INDEX} is ignored): give model.num_classes the data's classes")
    return labels
