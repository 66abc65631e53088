"""The optical flows an evaluation sequence needs, computed once and shared by every model evaluated on it.

* For temporal consistency, the flow of each neighbouring pair from the recipe's ``eval.flow_teacher``:
  ``flow_cur_to_prev`` (``teacher(source=x_{t-1}, target=x_t)``) and, for the occlusion mask or the ETC-compatible
  protocol, ``flow_prev_to_cur`` (``teacher(source=x_t, target=x_{t-1})``). Without a teacher in the recipe, the
  ground truth is used where the clips carry it, OpenCV's DIS flow otherwise.
* For the residual-flow error, where the clips carry ground truth, in the filter's convention (at the pixels of
  ``t``, pointing into ``t - 1``): the full flow, from which each model's meters compose the residual its own ego
  warp leaves, and its object-motion part (the ``ground_truth`` teacher's ``flow`` and ``residual_flow`` kinds),
  and the moving pixels of ``t`` (those of ``t - 1`` moved along the flow).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch
from pydantic import BaseModel
from torch import Tensor, nn

from filterkit.data.sample import Clip
from filterkit.errors import DataError, RecipeError, RecipeIssue
from filterkit.filter.build import build_teacher
from filterkit.filter.contracts import teacher_flow
from filterkit.filter.interfaces import missing_ground_truth
from filterkit.geometry import backward_warp
from filterkit.registry import build

GROUND_TRUTH, FALLBACK = "ground_truth", "opencv_dis"


@dataclass
class SequenceFlows:
    """Flows of one clip (batch of 1), each list indexed by the later frame ``t`` of the pair (index 0 is None).

    Attributes:
        cur_to_prev: ``(1, 2, H, W)`` teacher flow from ``t`` to ``t - 1``, or None where TC is not scored.
        prev_to_cur: ``(1, 2, H, W)`` teacher flow from ``t - 1`` to ``t``, or None when not needed.
        gt_flow: ``(1, 2, H, W)`` true flow from ``t`` to ``t - 1``, or None without ground truth.
        gt_residual: ``(1, 2, H, W)`` its object-motion part (the residual flow after ego compensation), or None.
        gt_moving: ``(1, 1, H, W)`` bool, independently moving pixels of ``t``, or None.
    """

    cur_to_prev: list[Tensor | None] = field(default_factory=list)
    prev_to_cur: list[Tensor | None] = field(default_factory=list)
    gt_flow: list[Tensor | None] = field(default_factory=list)
    gt_residual: list[Tensor | None] = field(default_factory=list)
    gt_moving: list[Tensor | None] = field(default_factory=list)


def has_flow_ground_truth(clip: Clip) -> bool:
    """Whether a clip carries the flow, residual flow and moving masks of its frames."""
    return clip.flow is not None and clip.residual_flow is not None and clip.moving is not None


def tc_teacher(spec: BaseModel | None, clip: Clip, occlusion_mask: bool = False) -> tuple[nn.Module, str]:
    """The flow teacher of temporal consistency and its description.

    Args:
        spec: the recipe's ``eval.flow_teacher``, or None (ground truth when ``clip`` has it, else OpenCV DIS).
        clip: the first evaluation clip.
        occlusion_mask: the recipe's ``eval.tc_occlusion_mask``.

    Raises:
        RecipeError: the teacher is ``ground_truth`` of the residual flow only (TC needs the whole flow), or needs
            ground truth the clips do not have; or it is ``ground_truth`` with the occlusion mask, whose
            forward-backward check needs the flows of the two directions estimated each on its own, where
            ``ground_truth`` inverts the forward flow for the backward one, so that the check flags no pixel.
    """
    if spec is None:
        name, args = (GROUND_TRUTH, {"kind": "flow"}) if has_flow_ground_truth(clip) else (FALLBACK, {})
    else:
        name, args = spec.name, spec.args
        if name == GROUND_TRUTH and getattr(args, "kind", "flow") != "flow":
            raise RecipeError([RecipeIssue(None, None, "eval.flow_teacher.args.kind",
                                           "temporal consistency needs the whole optical flow: set kind: flow")])
    if name == GROUND_TRUTH and occlusion_mask:
        where = "eval.flow_teacher" if spec is not None else "eval.tc_occlusion_mask"
        raise RecipeError([RecipeIssue(None, None, where, (
            "the occlusion mask's forward-backward check needs the flow of each direction estimated on its own; the "
            "ground_truth teacher (TC's default on clips with ground-truth flow) inverts the forward flow for the "
            "backward one, which passes the check at every pixel: set eval.flow_teacher to opencv_dis or raft, or "
            "turn tc_occlusion_mask off"))])
    teacher = build("flow_teachers", name, args).eval() if spec is None else build_teacher(spec, "eval.flow_teacher")
    missing = missing_ground_truth(teacher, clip)
    if missing:
        raise RecipeError([RecipeIssue(None, None, "eval.flow_teacher", missing)])
    return teacher, name


#: File extensions a line of ``eval.tc_sequences`` may end with (ETC's lists name ``.txt`` files).
LIST_EXTENSIONS = (".txt", ".png", ".jpg", ".jpeg", ".mp4", ".avi", ".mov", ".mkv")


def tc_sequence_names(path: Path) -> set[str]:
    """The names of the sequences ``eval.tc_sequences`` lists, one per line (blank lines and ``#`` comments aside).

    A line may be a name as the dataset gives it (``frankfurt_000000_000294``, a Cityscapes snippet named by its
    annotated frame) or a file of it: its folder, a file extension (:data:`LIST_EXTENSIONS`) and ``_leftImg8bit`` are
    dropped, so that ETC's list of snippets (``frankfurt_000000_000294_leftImg8bit.txt`` per line) serves as it is.

    Raises:
        DataError: the file cannot be read or names no sequence.
    """
    try:
        lines = Path(path).read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"eval.tc_sequences: cannot read {path}: {exc}") from None
    names = set()
    for line in lines:
        line = line.split("#", 1)[0].strip()
        if line:
            name = Path(line)
            name = name.stem if name.suffix.lower() in LIST_EXTENSIONS else name.name
            names.add(name.removesuffix("_leftImg8bit"))
    if not names:
        raise DataError(f"eval.tc_sequences: {path} names no sequence (expected one name per line)")
    return names


@torch.no_grad()
def sequence_flows(clip: Clip, teacher: nn.Module | None, *, both_directions: bool,
                   ground_truth: tuple[nn.Module, nn.Module] | None) -> SequenceFlows:
    """The flows of every neighbouring pair of a clip (module docstring).

    Args:
        clip: one evaluation sequence, batch of 1.
        teacher: the TC flow teacher, or None where the clip's TC is not scored (``cur_to_prev`` and ``prev_to_cur``
            are then None).
        both_directions: also compute ``prev_to_cur``.
        ground_truth: the ``ground_truth`` teachers of kinds ``flow`` and ``residual_flow``, or None.
    """
    def flow(of: nn.Module, source: int, target: int) -> Tensor:
        return teacher_flow(of, clip.images[:, source], clip.images[:, target], clip, (source, target))

    flows = SequenceFlows([None], [None], [None], [None], [None])
    for t in range(1, clip.images.shape[1]):
        flows.cur_to_prev.append(flow(teacher, t - 1, t) if teacher is not None else None)
        flows.prev_to_cur.append(flow(teacher, t, t - 1) if teacher is not None and both_directions else None)
        full = residual = moving = None
        if ground_truth is not None and has_flow_ground_truth(clip):
            full, residual = (flow(g, t - 1, t) for g in ground_truth)
            moving = moving_pixels(clip, t, full)
        flows.gt_flow.append(full)
        flows.gt_residual.append(residual)
        flows.gt_moving.append(moving)
    return flows


def moving_pixels(clip: Clip, t: int, flow_to_previous: Tensor) -> Tensor:
    """``(B, 1, H, W)`` bool: the pixels of ``x_t`` whose point moved by itself between ``t - 1`` and ``t``, the pixels
    the residual flow of step ``t`` is scored on. The data's ``moving`` mask of ``t - 1`` (agents that move to the next
    frame) carried to ``t`` along the true flow ``flow_to_previous`` from ``t`` to ``t - 1``; the mask of ``t`` itself
    says which agents move on to ``t + 1``."""
    return backward_warp(clip.moving[:, t - 1].float(), flow_to_previous, mode="nearest")[0] > 0.5


def ground_truth_teachers() -> tuple[nn.Module, nn.Module]:
    """The ``ground_truth`` teachers of the whole flow and of its object-motion part."""
    return tuple(build("flow_teachers", GROUND_TRUTH, {"kind": kind}).eval() for kind in ("flow", "residual_flow"))
