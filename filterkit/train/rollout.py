"""The model run over one batch of clips, with each intermediate a loss term or a validation measure reads computed
once, when first asked for.

Two ways of running the filter over a clip, chosen by the stage's frames:

* **per frame** (frames after the anchor, stage 1's triplet ``(t-1, t, t+1)``): each frame is encoded on its own,
  the anchor is segmented from its own features, and each other frame is a *source* of the self-supervised view
  synthesis (paper eq. 1): ``x^_t = F_fwd(x_s, D_s, T_{s -> t}, K)``, with the source's own depth ``D_s`` and the
  camera motion from the source to the anchor; or, with the stage's ``view_synthesis: backward``, monodepth2's
  inverse warp of each source with the anchor's depth;
* **unrolled** (a causal clip ending at the anchor: pairs ``(t-1, t)``, clips of six): the filter runs
  ``init`` + ``step`` over the frames, exactly as at inference, and the ego-warped image of each step
  ``x^_t = F_fwd(x_{t-1}, D(s_{t-1}), T_{t-1 -> t}, K)`` uses the depth of the state it warps and the pose of the
  (recurrent) ego-motion filter.

Geometry runs in float32 even under mixed precision.
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from filterkit.data.sample import Clip
from filterkit.errors import RecipeError, RecipeIssue
from filterkit.filter.contracts import teacher_flow
from filterkit.filter.state import Depth, Features, StepOutputs
from filterkit.geometry import backward_warp, forward_warp, invert_pose, resize_flow, rigid_flow

FULL_RES = 1  # stride of the full-resolution depth the image warps use


def full_precision(like: Tensor):
    """A context in which autocast is off (the geometry and the losses run in float32)."""
    return torch.autocast(device_type=like.device.type, enabled=False)


def is_causal(frames: list[int]) -> bool:
    """True when a stage's frames (in time order) form a clip that ends at the anchor (the filter is unrolled over
    it)."""
    return frames[-1] == 0


class Rollout:
    """Lazily computed intermediates of a filter over one batch of clips.

    Args:
        model: the filter (``filterkit.filter``'s ``StructuredFilter`` API).
        clip: the batch, images ``(B, T, 3, H, W)``.
        frames: the stage's frame offsets, in time order; offset 0 is the anchor (the target of the view synthesis,
            the labelled frame in Cityscapes).
        teacher: the stage's flow teacher, or None.
        loc: the stage's place in the recipe (``stages.1``), for error messages.
        decode_segmentation: the unrolled filter decodes the segmentation of its states (``L_Segm`` and ``L_TC``
            need it; stages 2 and 3 do not).
        decode_propagated: the unrolled filter also decodes its propagated states (``L_TC`` needs them).
        view_synthesis: ``forward`` or ``backward`` (:meth:`synthesised_anchor`).
        synthesis_strides: the depth decoder's strides whose depth renders the anchor (monodepth2's scales); they
            include ``FULL_RES``.
        unrolled_segmentation: ``L_Segm`` and the validation's mIoU read the unrolled filter's output of every
            frame (stage 4, eq. 10), not the anchor's own segmentation (stage 1); default: on a causal clip.
    """

    def __init__(self, model: nn.Module, clip: Clip, frames: list[int], teacher: nn.Module | None = None,
                 loc: str = "stages", decode_segmentation: bool = True, decode_propagated: bool = True,
                 view_synthesis: str = "forward", synthesis_strides: tuple[int, ...] = (FULL_RES,),
                 unrolled_segmentation: bool | None = None):
        self.model, self.clip, self.teacher, self.loc = model, clip, teacher, loc
        self.decode_segmentation, self.decode_propagated = decode_segmentation, decode_propagated
        self.view_synthesis = view_synthesis
        self.synthesis_strides = synthesis_strides
        if clip.images.shape[1] != len(frames):
            raise ValueError(f"{loc}.frames: the clip holds {clip.images.shape[1]} frames, the stage's frames "
                             f"{frames} are {len(frames)}")
        self.anchor = frames.index(0)
        self.unrolled_segmentation = is_causal(frames) if unrolled_segmentation is None else unrolled_segmentation
        self.T = clip.images.shape[1]
        self.size = tuple(clip.images.shape[-2:])
        self._cache: dict[tuple, Any] = {}

    def _cached(self, key: tuple, compute):
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    def require(self, value: Any, what: str, term: str) -> Any:
        """``value``, or a recipe error naming the loss term that needs what the model did not compute."""
        if value is None:
            raise RecipeError([RecipeIssue(None, None, f"{self.loc}.losses.{term}",
                                           f"needs {what}, which this filter does not compute (see model.predict)")])
        return value

    # ---- per frame: stage 1's view synthesis -------------------------------------------------------------------

    @property
    def sources(self) -> list[int]:
        """Clip indices of the frames other than the anchor."""
        return [i for i in range(self.T) if i != self.anchor]

    def features(self, i: int) -> Features:
        """``h_i = E(x_i)`` of clip frame ``i`` alone."""
        return self._cached(("features", i), lambda: self.model.encode(self.clip.images[:, i]))

    def frame_depth(self, i: int) -> Depth:
        """Depth of frame ``i`` at the :attr:`synthesis_strides` from its own features (the scene state of a single
        frame is ``s = h``)."""
        features = self.features(i)
        return self._cached(("frame_depth", i),
                            lambda: self.model.estimate_depth(features.h, features, self.synthesis_strides))

    def synthesis_depth(self, i: int, stride: int) -> Tensor:
        """``(B, 1, H, W)`` float32 depth of frame ``i`` at ``stride``, its inverse upsampled bilinearly to the image
        (monodepth2 upsamples each scale's disparity before the warp; ``1/D`` is affine in the decoder's sigmoid)."""
        depth = self.frame_depth(i).depth[stride].float()
        if stride == FULL_RES:
            return depth
        with full_precision(depth):
            return 1.0 / F.interpolate(1.0 / depth, size=self.size, mode="bilinear", align_corners=False)

    def frame_logits(self, i: int) -> Tensor:
        """``(B, K, H, W)`` per-frame segmentation of frame ``i``."""
        return self._cached(("frame_logits", i),
                            lambda: self.model.decode_segmentation(self.features(i).h, self.features(i)))

    def pose_input(self, i: int) -> Features:
        """What the pose head reads of frame ``i``: its features, or, for a head that reads only pixels
        (``PoseHead.reads_features`` False), the frame alone, without encoding it (``h`` is then empty,
        ``(B, 0, H, W)``)."""
        head = self.model.pose_head
        if head is None or head.reads_features:  # without a head, estimate_ego_motion says which is missing
            return self.features(i)
        image = self.clip.images[:, i]
        return Features(h=image[:, :0], image_size=self.size, image=image)

    def _pose(self, earlier: int, later: int) -> Tensor:
        """``(B, 4, 4)`` ``T_{earlier -> later}`` from the ego-motion decoder, which sees the frames in time order."""
        return self._cached(("pose", earlier, later), lambda: self.model.estimate_ego_motion(
            self.pose_input(earlier), self.pose_input(later)).T)

    def pose_to_anchor(self, s: int) -> Tensor:
        """``(B, 4, 4)`` ``T_{s -> anchor}``; the pose of a later source is the inverse (as monodepth2 does)."""
        a = self.anchor
        return self._pose(s, a) if s < a else invert_pose(self._pose(a, s).float())

    def pose_from_anchor(self, s: int) -> Tensor:
        """``(B, 4, 4)`` ``T_{anchor -> s}``; the pose of an earlier source is the inverse."""
        a = self.anchor
        return self._pose(a, s) if s > a else invert_pose(self._pose(s, a).float())

    @property
    def synthesis_depth_frames(self) -> list[int]:
        """The frames whose depth the view synthesis warps with: each source (``forward``) or the anchor
        (``backward``)."""
        return [self.anchor] if self.view_synthesis == "backward" else self.sources

    def synthesised_anchor(self, s: int, stride: int = FULL_RES) -> tuple[Tensor, Tensor]:
        """The anchor rendered from source ``s`` with the depth of ``stride`` (:meth:`synthesis_depth`):
        ``(warped, valid)``, ``(B, 3, H, W)`` and ``(B, 1, H, W)``.

        ``forward``: paper eq. 1, ``F_fwd(x_s, D_s, T_{s -> anchor}, K)``. ``backward``: monodepth2's inverse warp,
        ``x_s`` sampled at the rigid flow of the anchor's depth under ``T_{anchor -> s}``.
        """

        def compute() -> tuple[Tensor, Tensor]:
            images, K = self.clip.images, self.clip.K
            if self.view_synthesis == "backward":
                depth, pose = self.synthesis_depth(self.anchor, stride), self.pose_from_anchor(s)
                with full_precision(depth):
                    return backward_warp(images[:, s], rigid_flow(depth, pose.float(), K))
            depth, pose = self.synthesis_depth(s, stride), self.pose_to_anchor(s)
            with full_precision(depth):
                return forward_warp(images[:, s], depth, pose.float(), K)

        return self._cached(("synthesised", s, stride), compute)

    # ---- unrolled: stages 2 to 4 -------------------------------------------------------------------------------

    @cached_property
    def outputs(self) -> list[StepOutputs]:
        """The filter's outputs of every frame: ``init`` on the first, ``step`` on each next one."""
        return self.model(self.clip.images, self.clip.K, decode_segmentation=self.decode_segmentation,
                          decode_propagated=self.decode_propagated)

    def warp_depth(self, t: int) -> Tensor:
        """``(B, 1, H, W)`` ``D(s_{t-1})`` of the ego warp of step ``t`` on the frame's grid: the depth the ego step
        moved the frame's maps with (``StepOutputs.warp_depth``), else, for a step that does not report it, the
        full-resolution level decoded from ``s_{t-1}`` here."""
        decoded = self.outputs[t].warp_depth
        if decoded is not None and tuple(decoded.shape[-2:]) == self.size:
            return decoded
        out = self.outputs[t - 1]
        return self._cached(("warp_depth", t),
                            lambda: self.model.estimate_depth(out.state, out.features, (FULL_RES,)).depth[FULL_RES])

    def ego_warped_image(self, t: int, term: str) -> tuple[Tensor, Tensor]:
        """The ego-warped image ``x^_t = F_fwd(x_{t-1}, D(s_{t-1}), T_{t-1 -> t}, K)`` and its validity, ``t >= 1``."""

        def compute() -> tuple[Tensor, Tensor]:
            pose = self.require(self.outputs[t].pose, "the ego-motion T_{t-1 -> t} (StepOutputs.pose)", term)
            depth = self.warp_depth(t)
            with full_precision(depth):
                return forward_warp(self.clip.images[:, t - 1], depth.float(), pose.float(), self.clip.K)

        return self._cached(("ego_warped", t), compute)

    def flow_source_image(self, t: int, term: str) -> tuple[Tensor, Tensor]:
        """The image that the flow of step ``t`` aligns with ``x_t``, and its validity: the frame a flow decoder
        that reads pixels compared (``StepOutputs.flow_source``), else the ego-warped image ``x^_t`` where the
        filter compensates ego-motion (the flow is the residual), else ``x_{t-1}`` (the whole flow), as the
        evaluation decides (:mod:`filterkit.eval.meters`)."""
        out = self.outputs[t]
        if out.flow_source is not None:
            return out.flow_source, out.flow_source_valid
        if out.ego_warped is not None:
            return self.ego_warped_image(t, term)
        previous = self.clip.images[:, t - 1]
        return previous, torch.ones_like(previous[:, :1])

    def ego_displacement(self, t: int, term: str) -> Tensor:
        """``(B, 2, H, W)`` where the ego warp of step ``t`` moves each pixel of ``x_{t-1}``: the rigid flow of
        ``D(s_{t-1})`` under ``T_{t-1 -> t}`` (no gradient)."""
        pose = self.require(self.outputs[t].pose, "the ego-motion T_{t-1 -> t} (StepOutputs.pose)", term)
        depth = self.warp_depth(t)
        with torch.no_grad(), full_precision(depth):
            return rigid_flow(depth.float(), pose.float(), self.clip.K)

    def teacher_flow(self, t: int, term: str) -> Tensor:
        """``(B, 2, H, W)`` the teacher's flow from :meth:`flow_source_image` to the frame ``x_t`` (no gradient).

        A teacher that reads the clip's ground truth (``needs_clip``) is also told how the ego warp moved the source
        (``source_warp``, :meth:`ego_displacement`; None for ``x_{t-1}`` itself)."""

        def compute() -> Tensor:
            teacher = self.teacher  # present: check_stage asks for one
            source = self.flow_source_image(t, term)[0].detach()
            warp = None
            if getattr(teacher, "needs_clip", False) and self.outputs[t].ego_warped is not None:
                warp = self.ego_displacement(t, term)
            with full_precision(source):
                return teacher_flow(teacher, source, self.clip.images[:, t], self.clip, (t - 1, t), warp)

        return self._cached(("teacher_flow", t), compute)

    def residual_flow(self, t: int, term: str) -> Tensor:
        """``(B, 2, H, W)`` the filter's residual flow of step ``t``, resized to the image and in its pixels."""
        flow = self.require(self.outputs[t].residual_flow, "the residual flow (StepOutputs.residual_flow)", term)
        return resize_flow(flow.float(), self.size)

    def segmentation(self) -> tuple[Tensor, Tensor, Tensor]:
        """``(logits (N, K, H, W), labels (N, H, W), labelled (N,))`` of the segmentation ``L_Segm`` trains: the
        anchor's own (per frame, ``N = B``), or the unrolled filter's output ``y_t`` of every frame (``N = B T``)."""
        clip = self.clip
        if not self.unrolled_segmentation:
            a = self.anchor
            return self.frame_logits(a), clip.labels[:, a], clip.label_mask[:, a]
        logits = torch.stack([self.require(o.logits, "the segmentation of every step", "segmentation")
                              for o in self.outputs], dim=1)
        return logits.flatten(0, 1), clip.labels.flatten(0, 1), clip.label_mask.flatten()
