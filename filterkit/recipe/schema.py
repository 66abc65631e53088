"""The recipe schema: pydantic models, with the component unions built at run time from the registry.

A component is written ``{name: <registered name>, args: {...}}``. Its type is a discriminated union keyed by
``name`` over every plugin registered in the component's entry-point group, and the member of each plugin the recipe
names validates ``args`` with the plugin's own ``Args`` model, so ``model.backbone.args.<field>`` is checked before
anything is built. Only the plugins a recipe names are imported; the others stand in the unions by name. A recipe
never names an import path.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, create_model, field_validator, model_validator

from filterkit.arguments import DEVICES
from filterkit.errors import PluginConflict, PluginLoadError
from filterkit.filter.paper_modules import PAPER_MODULES
from filterkit.registry import Registry, default_registry

#: What a component of each group is called in messages.
KINDS = {
    "backbones": "backbone",
    "seg_heads": "segmentation head",
    "depth_heads": "depth head",
    "pose_heads": "pose head",
    "flow_heads": "flow head",
    "predict_steps": "predict step",
    "fusions": "fusion",
    "flow_teachers": "flow teacher",
    "datasets": "dataset",
}

#: The loss terms a stage may weight (paper, section "Model Training" and the appendix training table).
LOSS_TERMS = (
    "segmentation",  # L_Segm, cross entropy on labelled frames
    "photometric",  # L_Photo of the SSL view synthesis, min-reprojection with auto-masking (eq. 2-3)
    "smoothness",  # L_Reg, edge-aware disparity smoothness (eq. 4)
    "residual_flow",  # L_Flow, L1 distillation of the teacher's flow (eq. 5)
    "ego_photometric",  # L_Ego, photometric loss of the ego-warped state over a clip (eq. 9)
    "temporal_consistency",  # L_TC between decoded propagated state and prediction (eq. 10)
)


class Strict(BaseModel):
    """Base of the recipe sections: unknown keys are errors."""

    model_config = ConfigDict(extra="forbid")


class OptimizerSpec(Strict):
    """The optimiser of a stage."""

    name: Literal["adam", "adamw", "sgd"] = "adam"
    lr: float = Field(gt=0)
    weight_decay: float = Field(0.0, ge=0)
    betas: tuple[float, float] = (0.9, 0.999)
    momentum: float = Field(0.9, ge=0)


class ScheduleSpec(Strict):
    """The learning-rate schedule of a stage (over its steps)."""

    name: Literal["constant", "cosine", "step"] = "constant"
    warmup_steps: int = Field(0, ge=0)
    step_size: int = Field(1000, gt=0)
    gamma: float = Field(0.1, gt=0)
    min_lr_ratio: float = Field(0.0, ge=0, le=1)


class FlowLossSpec(Strict):
    """Options of ``L_Flow`` (the ``residual_flow`` term)."""

    moving_threshold: float | None = Field(None, gt=0, description="teacher flow length (px) above which a pixel "
                                           "is moving; the loss is then the mean over moving pixels plus the mean "
                                           "over the others (motion-balanced); none: the paper's plain mean")


class PhotometricLossSpec(Strict):
    """Options of ``L_Photo`` (the ``photometric`` and ``ego_photometric`` terms)."""

    match_gain: bool = Field(False, description="scale each source frame per colour channel to the anchor's mean "
                             "(over the pixels its warp covers) before the loss, which undoes exposure and white-"
                             "balance changes between frames; false: monodepth2's loss")
    strides: list[int] = Field([1], min_length=1, description="the depth decoder's strides whose depth renders the "
                               "anchor in stage 1, each upsampled to the image first; the photometric and smoothness "
                               "terms are means over them (monodepth2's multi-scale loss, the smoothness at a "
                               "stride weighted 1/stride); must include 1")

    @field_validator("strides")
    @classmethod
    def _full_resolution_and_powers_of_two(cls, strides: list[int]) -> list[int]:
        if 1 not in strides or len(set(strides)) != len(strides) or any(s < 1 or s & (s - 1) for s in strides):
            raise ValueError(f"expected distinct powers of two that include 1, got {strides}")
        return strides


class LockInSpec(Strict):
    """The check that self-supervised depth and pose have locked in (docs/training.md, "Lock-in check")."""

    step: int = Field(gt=0, description="the step after which the stage is checked")
    min_smoothness: float = Field(gt=0, description="the least mean of the smoothness term (the edge-aware "
                                  "gradient of the mean-normalised inverse depth) over the 50 steps up to `step`: "
                                  "below it the depth is flat, the failure of a pose that does not follow its input")
    attempts: int = Field(3, ge=1, description="how often the stage may start, each time from its first weights "
                          "and with another order of clips and random stream; all fail: an error")


class StageSpec(Strict):
    """One training stage (paper, appendix table "training stages and hyper-parameters")."""

    name: str = Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$")
    goal: str = ""
    frames: list[int] = Field(min_length=1, description="frame offsets around the anchor, e.g. [-1, 0, 1]")
    losses: dict[Literal[LOSS_TERMS], Annotated[float, Field(ge=0)]] = Field(min_length=1)  # type: ignore[valid-type]
    trainable: list[Literal[PAPER_MODULES]] = Field(min_length=1)  # type: ignore[valid-type]
    optimizer: OptimizerSpec
    schedule: ScheduleSpec = ScheduleSpec()
    batch_size: int = Field(gt=0)
    steps: int = Field(gt=0)
    grad_clip: float | None = Field(None, gt=0)
    flow_loss: FlowLossSpec = FlowLossSpec()
    photometric_loss: PhotometricLossSpec = PhotometricLossSpec()
    view_synthesis: Literal["forward", "backward"] = Field(
        "forward", description="how L_Photo renders the anchor from a source: forward, the paper's eq. 1 (the source "
        "splatted with its own depth); backward, monodepth2's inverse warp (the source sampled with the anchor's "
        "depth), which encodes only the anchor where the pose head reads pixels")
    on_nonfinite: Literal["stop", "skip"] = "stop"
    lock_in: LockInSpec | None = None
    skip: bool = False

    @field_validator("frames")
    @classmethod
    def _frames_in_time_order(cls, frames: list[int]) -> list[int]:
        # the clip's order is time's: the filter unrolls over it and the pose head reads its pairs in it
        if any(a >= b for a, b in zip(frames, frames[1:])):
            raise ValueError(f"frame offsets must be distinct and in time order (increasing), e.g. [-1, 0, 1], got "
                             f"{frames}")
        return frames

    @model_validator(mode="after")
    def _loss_options_need_their_terms(self) -> StageSpec:
        if self.flow_loss.moving_threshold is not None and not self.losses.get("residual_flow"):
            raise ValueError("flow_loss sets options of the residual_flow loss term, which this stage does not weight")
        if self.photometric_loss.match_gain and not (self.losses.get("photometric") or
                                                     self.losses.get("ego_photometric")):
            raise ValueError("photometric_loss sets options of the photometric and ego_photometric loss terms, which "
                             "this stage does not weight")
        if self.photometric_loss.strides != [1] and not self.losses.get("photometric"):
            raise ValueError("photometric_loss.strides sets the scales of the photometric loss term, which this stage "
                             "does not weight")
        if self.lock_in is not None and not self.losses.get("smoothness"):
            raise ValueError("lock_in reads the smoothness loss term, which this stage does not weight")
        if self.lock_in is not None and self.lock_in.step >= self.steps:
            raise ValueError(f"lock_in.step ({self.lock_in.step}) must come before the last step ({self.steps})")
        return self


class EvalSpec(Strict):
    """How ``filterkit eval`` measures a model."""

    split: str = "val"
    frames: list[int] = Field(default_factory=lambda: list(range(6)), min_length=2,
                              description="consecutive frame offsets of one evaluation sequence around the anchor")
    tc_occlusion_mask: bool = False
    etc_compatible: bool = False
    max_sequences: int | None = Field(None, gt=0)
    tc_sequences: Path | None = Field(
        None, description="a text file naming the sequences TC is scored on, one per line (ETC's list of Cityscapes "
                          "snippets as it is); None: every evaluated sequence")
    panels: int = Field(4, ge=0)
    depth_range: tuple[PositiveFloat, PositiveFloat] | None = Field(
        None, description="ground-truth depth (m) the depth metrics score, and the range predictions are clamped to, "
                          "for every model and reference alike; None: the recipe's model.min_depth, max_depth")

    @field_validator("depth_range")
    @classmethod
    def _increasing_range(cls, depth_range: tuple[float, float] | None) -> tuple[float, float] | None:
        if depth_range is not None and not depth_range[0] < depth_range[1]:
            raise ValueError(f"expected [min, max] with min < max, got {list(depth_range)}")
        return depth_range

    @field_validator("frames")
    @classmethod
    def _consecutive_frames(cls, frames: list[int]) -> list[int]:
        if frames != list(range(frames[0], frames[0] + len(frames))):
            raise ValueError(f"evaluation frames must be consecutive increasing offsets, got {frames}")
        return frames


class OutputSpec(Strict):
    """Where a run writes checkpoints, metrics and pictures."""

    dir: Path = Path("runs/default")
    log_every: int = Field(10, gt=0)
    checkpoint_every: int = Field(100, gt=0)
    tensorboard: bool = False


def _component(group: str, registry: Registry, named: frozenset[tuple[str, str]] | None) -> Any:
    """The type of one component of ``group``: a discriminated union over its registered plugins, of which those
    ``named`` (every one when None) are imported for their ``Args``."""
    members = [_member(group, name, registry) if named is None or (group, name) in named else _unimported(group, name)
               for name in registry.names(group)]
    if not members:
        return _unregistered(group, registry)
    return Annotated[Union[tuple(members)], Field(discriminator="name")]  # noqa: UP007


def _member(group: str, name: str, registry: Registry) -> type[BaseModel]:
    try:
        args_model: Any = registry.get(group, name).Args
    except (PluginLoadError, PluginConflict) as exc:
        return _broken(group, name, str(exc))
    return create_model(
        f"{KINDS[group]} {name!r}",
        __config__=ConfigDict(extra="forbid"),
        name=(Literal[name], ...),
        # no `args` is `args: {}`, validated: an argument without a default is then missing at `args.<name>`
        args=(args_model, Field(default_factory=dict, validate_default=True)),
    )


def _depth_range(model: Any) -> Any:
    if model.max_depth <= model.min_depth:
        raise ValueError(f"max_depth ({model.max_depth}) must be larger than min_depth ({model.min_depth})")
    return model


def _unique_stage_names(stages: list) -> list:
    names = [s.name for s in stages]
    if len(set(names)) != len(names):
        raise ValueError(f"stage names must be unique, got {names}")
    return stages


def _broken(group: str, name: str, error: str) -> type[BaseModel]:
    def refuse(value: Any) -> Any:
        raise ValueError(error)

    return create_model(
        f"{KINDS[group]} {name!r} (broken)",
        __config__=ConfigDict(extra="allow"),
        __validators__={"refuse": model_validator(mode="before")(refuse)},
        name=(Literal[name], ...),
    )


def _unimported(group: str, name: str) -> type[BaseModel]:
    """A member that only holds the union's place for ``name``: a recipe that does not name it never selects it."""
    return create_model(f"{KINDS[group]} {name!r} (not imported)", __config__=ConfigDict(extra="allow"),
                        name=(Literal[name], ...))


def _unregistered(group: str, registry: Registry) -> type[BaseModel]:
    def refuse(value: Any) -> Any:
        name = value.get("name") if isinstance(value, dict) else value
        raise ValueError(registry.not_found(group, str(name)).describe(KINDS[group]))

    return create_model(
        f"{KINDS[group]} (none registered)",
        __validators__={"refuse": model_validator(mode="before")(refuse)},
    )


@cache
def recipe_model(registry: Registry | None = None, named: frozenset[tuple[str, str]] | None = None
                 ) -> type[BaseModel]:
    """Builds the ``Recipe`` model for the plugins of ``registry`` (the default registry when None).

    Args:
        registry: where the plugins are registered.
        named: the ``(group, name)`` of the components a recipe names (``recipe.load.named_components``): only
            these plugins are imported. None imports every plugin.
    """
    registry = registry or default_registry()
    c = {group: _component(group, registry, named) for group in KINDS}

    model = create_model(
        "ModelSpec",
        __base__=Strict,
        __validators__={"depth_range": model_validator(mode="after")(_depth_range)},
        __doc__="The filter: its components, its predict steps and its fusion (docs/model.md, 'Predict steps and "
                "fusions').",
        num_classes=(int, Field(19, gt=0)),
        min_depth=(float, Field(0.1, gt=0)),
        max_depth=(float, Field(100.0, gt=0)),
        backbone=(c["backbones"], ...),
        seg_head=(c["seg_heads"], ...),
        depth_head=(c["depth_heads"] | None, None),
        pose_head=(c["pose_heads"] | None, None),
        flow_head=(c["flow_heads"] | None, None),
        predict=(list[c["predict_steps"]], []),
        fusion=(c["fusions"], ...),
        skip_memory=(float, Field(0.0, ge=0.0, lt=1.0)),
    )
    data = create_model(
        "DataSpec",
        __base__=Strict,
        dataset=(c["datasets"], ...),
        train_split=(str, "train"),
        val_split=(str | None, Field("val", description="the split each stage is validated on at its end; None: "
                                                        "no validation")),
        num_workers=(int, Field(0, ge=0)),
    )
    stage = create_model("Stage", __base__=StageSpec, flow_teacher=(c["flow_teachers"] | None, None))
    evaluation = create_model("Eval", __base__=EvalSpec, flow_teacher=(c["flow_teachers"] | None, None))

    return create_model(
        "Recipe",
        __base__=Strict,
        __validators__={"unique_stage_names": field_validator("stages")(_unique_stage_names)},
        seed=(int, Field(0, ge=0)),
        device=(Literal[DEVICES], "auto"),
        model=(model, ...),
        data=(data, ...),
        stages=(list[stage], []),
        eval=(evaluation, Field(default_factory=evaluation)),
        output=(OutputSpec, Field(default_factory=OutputSpec)),
    )
