"""A plugin that breaks its interface is an error naming it, the tensor and what was expected: when it is built and
when it runs (``filterkit.filter.contracts``)."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import pytest
import torch
import yaml
from tiny_recipes import REPO, tiny_recipe

from filterkit.api import checkpoint_recipe
from filterkit.errors import CheckpointError, ComponentNotFound, FilterkitError, PluginLoadError
from filterkit.filter.build import _build, build_filter, build_teacher
from filterkit.filter.contracts import PluginOutputError, teacher_flow
from filterkit.filter.interfaces import FeatureInfo, FlowHead, FlowTeacher, ImageEncoder, PoseHead
from filterkit.filter.predict import PredictResult
from filterkit.recipe import dump_recipe

H, W = 32, 64


@pytest.fixture(scope="module")
def recipe(tmp_path_factory):
    return tiny_recipe(REPO / "recipes/cityscapes/mcds_vss_r18.yaml", tmp_path_factory.mktemp("tiny"))


@pytest.fixture
def model(recipe):
    torch.manual_seed(0)
    return build_filter(recipe.model).eval()


def K(B: int = 1) -> torch.Tensor:
    return torch.tensor([[30.0, 0.0, W / 2 - 0.5], [0.0, 30.0, H / 2 - 0.5], [0.0, 0.0, 1.0]]).expand(B, 3, 3)


def two_steps(model) -> None:
    x = torch.rand(2, 1, 3, H, W, generator=torch.Generator().manual_seed(1))
    _, state = model.init(x[0], K())
    model.step(x[1], K(), state)


def registry_building(cls):
    return SimpleNamespace(build=lambda group, name, args, **context: cls(args, **context))


def test_a_constructor_that_raises_is_an_error_at_the_recipe_field():
    def refuses(args, **context):
        raise ValueError("width must be even")

    with pytest.raises(PluginLoadError, match=r"model.backbone: plugin 'acme' of group 'filterkit.backbones' cannot "
                                              r"be built with these arguments: ValueError: width must be even"):
        _build(registry_building(refuses), "backbones", "model.backbone", SimpleNamespace(name="acme", args={}),
               ImageEncoder)


def test_an_error_of_a_component_a_plugin_builds_says_where_it_was_built():
    def builds_a_teacher(args, **context):
        raise ComponentNotFound("flow_teachers", "opencv_diss", ["opencv_dis", "raft"])

    with pytest.raises(ComponentNotFound) as err:
        _build(registry_building(builds_a_teacher), "flow_heads", "model.flow_head",
               SimpleNamespace(name="pixels", args={}), FlowHead)
    assert err.value.user_message() == (
        "No 'filterkit.flow_teachers' plugin named 'opencv_diss'; did you mean 'opencv_dis'? Registered: opencv_dis, "
        "raft\n(in model.flow_head, when plugin 'pixels' of group 'filterkit.flow_heads' was built)")


def registry_declaring(feature_info):
    """The default registry, but for the backbones it builds, which declare ``feature_info``."""
    from filterkit.registry import default_registry

    class Declaring:
        def build(self, group, name, args, **context):
            built = default_registry().build(group, name, args, **context)
            if group == "backbones":
                built.feature_info = feature_info
            return built

    return Declaring()


def test_a_backbone_without_its_feature_info_is_named_at_its_field(recipe):
    with pytest.raises(PluginLoadError, match=rf"model.backbone: plugin '{recipe.model.backbone.name}' of group "
                                              r"'filterkit.backbones': backbone \w+ declares feature_info None, "
                                              r"expected a filterkit.filter.FeatureInfo"):
        build_filter(recipe.model, registry_declaring(None))


def test_an_attribute_the_interface_declares_is_required(recipe):
    class Monolithic(PoseHead):  # overrides forward, as PoseHead allows, and has none of the paper's three parts
        camera_channels = 8

        def __init__(self, args, **context):
            super().__init__()

        def forward(self, previous, current, camera):
            raise NotImplementedError

    with pytest.raises(PluginLoadError, match=r"model.pose_head: plugin 'mono' .* built a Monolithic without "
                                              r"motion_encoder, motion_update, ego_motion_decoder, which every "
                                              r"PoseHead has"):
        _build(registry_building(Monolithic), "pose_heads", "model.pose_head", SimpleNamespace(name="mono", args={}),
               PoseHead)


def test_a_predict_step_that_requires_no_part_of_a_filter_says_so(recipe, model):
    step = model.predict_steps[0]
    step.requires = ("flow_decoder",)
    parts = dict(image_encoder=model.image_encoder, segmentation_decoder=model.segmentation_decoder,
                 feature_fusion=model.feature_fusion, depth_decoder=model.depth_decoder, pose_head=model.pose_head,
                 residual_flow_decoder=model.residual_flow_decoder)
    with pytest.raises(FilterkitError, match=r"requires 'flow_decoder', which is no part of a filter; its parts: "
                                             r"depth_decoder, pose_head, residual_flow_decoder, image_encoder, "):
        type(model)(predict_steps=[step], num_classes=19, **parts)
    step.requires = ("residual_flow_decoder", "image_encoder")  # a part every filter has
    assert type(model)(predict_steps=[step], num_classes=19, **parts).predict_steps[0] is step


@pytest.mark.parametrize("broken, match", [
    ("stride", r"backbone \w+ returned h of shape \(1, \d+, 8, 16\), expected \(1, \d+, 4, 8\)"),
    ("skips", r"backbone \w+ returned 0 skip\(s\), its feature_info declares 1"),
    ("dtype", r"backbone \w+ returned h as torch.float64, expected torch.float32"),
    ("type", r"backbone \w+ returned a Tensor, expected filterkit.filter.Features"),
    ("bare", r"backbone \w+ returned skips as a Tensor, expected a tuple or list of tensors"),
])
def test_an_encoder_returns_what_its_feature_info_declares(model, broken, match):
    encode = model.image_encoder.forward

    def encoder(images):
        features = encode(images)
        return {"stride": lambda: replace(features, h=features.h.repeat_interleave(2, -1).repeat_interleave(2, -2)),
                "skips": lambda: replace(features, skips=()),
                "dtype": lambda: replace(features, h=features.h.double()),
                "type": lambda: features.h,
                "bare": lambda: replace(features, skips=features.skips[0])}[broken]()

    model.image_encoder.forward = encoder
    with pytest.raises(PluginOutputError, match=match):
        model.init(torch.rand(1, 3, H, W), K())


def test_heads_and_predict_steps_return_what_their_interfaces_promise(model):
    pose, flow, step = model.pose_head.forward, model.residual_flow_decoder.forward, model.predict_steps[-1].forward
    model.pose_head.forward = lambda *a: (pose(*a)[0][:, :5], pose(*a)[1])
    with pytest.raises(PluginOutputError, match=r"pose_head \w+ returned the pose vector of shape \(1, 5\), "
                                                r"expected \(1, 6\)"):
        two_steps(model)
    model.pose_head.forward = lambda *a: (pose(*a)[0], pose(*a)[1].double())
    with pytest.raises(PluginOutputError, match=r"pose_head \w+ returned the camera state as torch.float64, "
                                                r"expected torch.float32"):
        two_steps(model)
    model.pose_head.forward = lambda *a: (pose(*a)[0], pose(*a)[1][0, 0, 0, 0])
    with pytest.raises(PluginOutputError, match=r"pose_head \w+ returned a camera state of torch.Size\(\[\]\), "
                                                r"expected a tensor of batch 1"):
        two_steps(model)
    model.pose_head.forward = pose
    model.residual_flow_decoder.forward = lambda *a: torch.cat([flow(*a), flow(*a)[:, :1]], 1)
    with pytest.raises(PluginOutputError, match=r"flow_head \w+ returned the flow of shape \(1, 3, \d+, \d+\), "
                                                r"expected \(1, 2, \d+, \d+\)"):
        two_steps(model)
    model.residual_flow_decoder.forward = flow

    def cropped(m, p):
        result = step(m, p)
        return PredictResult(result.scene[..., :-1], result.camera, result.intermediates, result.move)

    model.predict_steps[-1].forward = cropped
    with pytest.raises(PluginOutputError, match=r"predict step \w+ returned a scene state of shape \(1, \d+, 4, 7\), "
                                                r"expected \(1, \d+, 4, 8\)"):
        two_steps(model)

    def half(m, p):
        result = step(m, p)
        return PredictResult(result.scene.half(), result.camera, result.intermediates, result.move)

    model.predict_steps[-1].forward = half
    with pytest.raises(PluginOutputError, match=r"predict step \w+ returned a scene state as torch.float16, expected "
                                                r"torch.float32"):
        two_steps(model)
    model.predict_steps[-1].forward = step
    two_steps(model)  # the filter as built runs


def test_the_segmentation_and_depth_heads_return_what_their_interfaces_promise(model):
    seg, depth = model.segmentation_decoder.forward, model.depth_decoder.forward
    x = torch.rand(1, 3, H, W)
    for broken, match in [
        (lambda *a: torch.cat([seg(*a), seg(*a)[:, :1]], 1),
         r"seg_head \w+ returned the logits of shape \(1, 20, \d+, \d+\), expected \(1, 19, h, w\)"),
        (lambda *a: seg(*a)[0],
         r"seg_head \w+ returned the logits of shape \(19, \d+, \d+\), expected \(1, 19, h, w\)"),
        (lambda *a: seg(*a).double(), r"seg_head \w+ returned the logits as torch.float64, expected torch.float32"),
        (lambda *a: seg(*a).to("meta"), r"seg_head \w+ returned the logits on meta, expected its input's device, cpu"),
    ]:
        model.segmentation_decoder.forward = broken
        with pytest.raises(PluginOutputError, match=match):
            model.init(x, K())
    model.segmentation_decoder.forward = seg
    state = model.init(x, K())[1]
    for broken, match in [
        (lambda scene, strides, skips: {s: d for s, d in depth(scene, strides, skips).items() if s != 1},
         r"depth_head \w+ returned the disparity at strides \[\], not at the requested \[1\] \(its strides: "),
        (lambda *a: {s: d.repeat(1, 2, 1, 1) for s, d in depth(*a).items()},
         rf"depth_head \w+ returned the disparity at stride 1 of shape \(1, 2, {H}, {W}\), expected "
         rf"\(1, 1, {H}, {W}\)"),
        (lambda *a: {s: d[..., ::2, ::2] for s, d in depth(*a).items()},
         rf"the disparity at stride 1 of shape \(1, 1, {H // 2}, {W // 2}\), expected \(1, 1, {H}, {W}\)"),
        (lambda *a: list(depth(*a).values()), r"depth_head \w+ returned a list, expected a dict stride -> disparity"),
    ]:
        model.depth_decoder.forward = broken
        with pytest.raises(PluginOutputError, match=match):
            model.estimate_depth(state.scene, state.features, strides=(1,))
    model.depth_decoder.forward = depth
    assert model.estimate_depth(state.scene, state.features, strides=(1,)).depth[1].shape == (1, 1, H, W)


def test_a_flow_head_on_the_state_grid_returns_it_there_and_results_are_their_types(model):
    assert not model.residual_flow_decoder.reads_pixels  # the paper's decoder: the flow of the state grid
    flow, fuse = model.residual_flow_decoder.forward, model.feature_fusion.forward
    step = model.predict_steps[-1].forward
    model.residual_flow_decoder.forward = lambda *a: flow(*a)[..., ::2, ::2]
    with pytest.raises(PluginOutputError, match=r"flow_head \w+ returned the flow of shape \(1, 2, 2, 4\), "
                                                r"expected \(1, 2, 4, 8\)"):
        two_steps(model)
    model.residual_flow_decoder.forward = lambda *a: flow(*a)[0]
    with pytest.raises(PluginOutputError, match=r"returned the flow of shape \(2, 4, 8\), expected \(1, 2, 4, 8\)"):
        two_steps(model)
    model.residual_flow_decoder.forward = flow
    model.feature_fusion.forward = lambda *a: fuse(*a).state
    with pytest.raises(PluginOutputError, match=r"fusion \w+ returned a Tensor, expected a "
                                                r"filterkit.filter.fuse.FusionResult"):
        two_steps(model)
    model.feature_fusion.forward = fuse
    model.predict_steps[-1].forward = lambda *a: (step(*a).scene, None)
    with pytest.raises(PluginOutputError, match=r"predict step \w+ returned a tuple, expected a "
                                                r"filterkit.filter.predict.PredictResult"):
        two_steps(model)

    def misshapen(m, p):
        result = step(m, p)
        return PredictResult(result.scene, result.camera, {**result.intermediates, "pose_vec": result.scene[:, :2]},
                             result.move)

    model.predict_steps[-1].forward = misshapen
    with pytest.raises(PluginOutputError, match=r"predict step \w+ returned the intermediate pose_vec of shape "
                                                r"\(1, 2, 4, 8\), expected \(1, 6\)"):
        two_steps(model)


def test_a_checkpoint_whose_plugin_is_gone_names_the_field(recipe):
    data = yaml.safe_load(dump_recipe(recipe))
    data["model"]["backbone"]["name"] = "acme_convnet"
    with pytest.raises(CheckpointError, match=r"ckpt.pt: its recipe does not validate with the plugins installed "
                                              r"now .*\n.*ckpt.pt: model.backbone.name: unknown backbone "
                                              r"'acme_convnet'.*Registered:"):
        checkpoint_recipe({"recipe": yaml.safe_dump(data), "path": "ckpt.pt"})


def test_every_intermediate_is_a_field_of_the_step_outputs():
    from dataclasses import fields

    from filterkit.filter.state import INTERMEDIATE_SHAPES, StepOutputs

    assert set(INTERMEDIATE_SHAPES) <= {f.name for f in fields(StepOutputs)}


@pytest.mark.parametrize("info, match", [
    (FeatureInfo(channels=16, stride=0), "expected positive whole numbers of channels and strides"),
    (FeatureInfo(channels="16", stride=8), "expected positive whole numbers of channels and strides"),
    (FeatureInfo(channels=16, stride=8, skip_channels=8, skip_strides=4), "with one stride per skip channel count"),
])
def test_a_feature_info_of_no_sizes_is_the_backbones_error(recipe, info, match):
    with pytest.raises(PluginLoadError, match=rf"^model.backbone: plugin '{recipe.model.backbone.name}' .* {match}"):
        build_filter(recipe.model, registry_declaring(info))


class HalfTeacher(FlowTeacher):
    """A teacher that answers at half the frames' size."""

    def __init__(self, args, **context):
        super().__init__()

    def forward(self, source, target, **clip_info):
        return torch.zeros(source.shape[0], 2, source.shape[2] // 2, source.shape[3] // 2)


def test_a_flow_teacher_is_built_as_one_and_returns_a_flow_at_the_frames_pixels():
    where = "stages.1.flow_teacher"
    with pytest.raises(PluginLoadError, match=rf"^{where}: plugin 'acme' of group 'filterkit.flow_teachers' built a "
                                              r"SimpleNamespace, which is not a "
                                              r"filterkit.filter.interfaces.FlowTeacher"):
        build_teacher(SimpleNamespace(name="acme", args={}), where, registry_building(lambda args: SimpleNamespace()))

    def refuses(args):
        raise KeyError("scale")

    with pytest.raises(PluginLoadError, match=rf"^{where}: plugin 'acme' .* cannot be built with these arguments: "
                                              r"KeyError: 'scale'"):
        build_teacher(SimpleNamespace(name="acme", args={}), where, registry_building(refuses))
    teacher = build_teacher(SimpleNamespace(name="half", args={}), where, registry_building(HalfTeacher))
    assert not teacher.training
    frames = torch.rand(2, 3, H, W)
    with pytest.raises(PluginOutputError, match=rf"^flow_teacher HalfTeacher returned the flow of shape \(2, 2, "
                                                rf"{H // 2}, {W // 2}\), expected \(2, 2, {H}, {W}\)$"):
        teacher_flow(teacher, frames, frames, None, (0, 1))
