"""Image encoders: the declared output of every registered backbone is its real output; local weights only."""

from __future__ import annotations

import pytest
import timm
import torch
from pydantic import ValidationError

from filterkit.errors import CheckpointError
from filterkit.filter.interfaces import ImageEncoder
from filterkit.registry import build, default_registry

#: Arguments for backbones whose Args have required fields (every other one is built with its defaults).
EXAMPLE_ARGS = {"timm": {"model": "resnet10t", "skip_indices": [1], "out_index": 2, "channels": 12}}


def _example(name: str):
    cls = default_registry().get("backbones", name)
    if name in EXAMPLE_ARGS:
        return cls.Args(**EXAMPLE_ARGS[name])
    try:
        return cls.Args()
    except ValidationError:
        pytest.skip(f"backbone {name!r} has required arguments and no example here")


@pytest.mark.parametrize("name", default_registry().names("backbones"))
@torch.no_grad()
def test_declared_channels_and_strides_are_the_real_ones(name):
    encoder = build("backbones", name, _example(name)).eval()
    assert isinstance(encoder, ImageEncoder)
    info = encoder.feature_info
    x = torch.rand(1, 3, 64, 96)
    features = encoder(x)
    assert features.h.shape == (1, info.channels, 64 // info.stride, 96 // info.stride)
    assert len(features.skips) == len(info.skip_channels) == len(info.skip_strides)
    for skip, c, s in zip(features.skips, info.skip_channels, info.skip_strides):
        assert skip.shape == (1, c, 64 // s, 96 // s)


def test_the_paper_encoders_declare_the_paper_shapes():
    deeplab = build("backbones", "deeplabv3plus", {}).feature_info
    assert (deeplab.channels, deeplab.stride, deeplab.skip_channels, deeplab.skip_strides) == (256, 8, (64,), (4,))
    hrnet = build("backbones", "hrnetv2", {})
    assert (hrnet.feature_info.channels, hrnet.feature_info.stride) == (18 + 36 + 72 + 144, 4)
    assert abs(sum(p.numel() for p in hrnet.parameters()) - 9.56e6) < 0.01e6
    with pytest.raises(ValueError, match="multiples of 32, the stride of HRNet's coarsest branch, got 136x264"):
        hrnet(torch.rand(1, 3, 136, 264))  # divisible by its stride 4, not by 32
    with pytest.raises(ValueError, match="^plugin 'hrnetv2' of group 'filterkit.backbones': its arguments do not "
                                         "validate: model: Value error, expected a timm HRNet"):
        build("backbones", "hrnetv2", {"model": "resnet18"})


@torch.no_grad()
def test_deeplab_extra_skips_come_after_the_decoders_skip_in_the_order_asked():
    args = {"model": "resnet10t", "out_index": 2, "aspp_channels": 8, "atrous_rates": [2, 4, 6]}
    encoder = build("backbones", "deeplabv3plus", {**args, "extra_skip_indices": [0]}).eval()
    plain = build("backbones", "deeplabv3plus", args).eval()
    assert (encoder.feature_info.skip_strides, encoder.feature_info.skip_channels) == ((4, 2), (64, 64))
    plain.load_state_dict(encoder.state_dict())
    x = torch.rand(1, 3, 32, 64)
    features, reference = encoder(x), plain(x)
    assert torch.equal(features.skips[0], reference.skips[0]) and torch.equal(features.h, reference.h)
    assert torch.equal(features.skips[1], encoder.backbone(x)[0])  # the stride-2 stem, whatever timm's order
    with pytest.raises(ValueError, match="feature levels must be distinct, got \\(1, -4\\)"):
        build("backbones", "deeplabv3plus", {**args, "out_index": -4})  # level 1 again


def test_timm_encoder_returns_h_at_out_index_also_when_a_skip_is_deeper():
    encoder = build("backbones", "timm", {"model": "resnet10t", "out_index": 1, "skip_indices": [3]})
    features = encoder(torch.rand(1, 3, 64, 64))
    assert (encoder.feature_info.channels, encoder.feature_info.stride) == (64, 4)
    assert features.h.shape == (1, 64, 16, 16) and features.skips[0].shape == (1, 256, 4, 4)


def test_aspp_dropout_is_an_argument():
    encoder = build("backbones", "deeplabv3plus", {"model": "resnet10t", "out_index": 2, "aspp_channels": 8,
                                                   "atrous_rates": [1, 2, 3], "aspp_dropout": 0.0}).train()
    x = torch.rand(2, 3, 32, 32)
    torch.testing.assert_close(encoder(x).h.mean(), encoder(x).h.mean())  # no dropout: two passes agree
    default = build("backbones", "deeplabv3plus", {"model": "resnet10t"})
    assert default.aspp.project[-1].p == 0.5  # torchvision's


def test_weights_come_from_a_local_file(tmp_path):
    reference = timm.create_model("resnet10t", pretrained=False)
    path = tmp_path / "resnet10t.pth"
    torch.save(reference.state_dict(), path)
    encoder = build("backbones", "deeplabv3plus", {"model": "resnet10t", "weights": path, "aspp_channels": 8})
    assert torch.equal(encoder.backbone.conv1[0].weight, reference.conv1[0].weight)
    fresh = build("backbones", "deeplabv3plus", {"model": "resnet10t", "aspp_channels": 8})
    assert not torch.equal(fresh.backbone.conv1[0].weight, reference.conv1[0].weight)


def test_weights_of_another_model_or_no_weights_file_are_clear_errors(tmp_path):
    prefixed = tmp_path / "prefixed.pth"  # a training framework's keys: timm would load none of them, silently
    torch.save({f"encoder.{k}": v for k, v in timm.create_model("resnet10t").state_dict().items()}, prefixed)
    with pytest.raises(CheckpointError, match=r"model.backbone.args.weights: '.*prefixed.pth' holds no weights for "
                                              r"\d+ of the \d+ tensors of the timm model 'resnet10t' \(e.g. 'conv1.0."
                                              r"weight'; the file's keys begin with 'encoder.conv1.0.weight'\)"):
        build("backbones", "deeplabv3plus", {"model": "resnet10t", "weights": prefixed, "aspp_channels": 8})
    junk = tmp_path / "junk.pth"
    junk.write_text("junk")
    with pytest.raises(CheckpointError, match=r"model.backbone.args.weights: '.*junk.pth' cannot be read as the "
                                              r"weights of the timm model 'resnet10t'"):
        build("backbones", "deeplabv3plus", {"model": "resnet10t", "weights": junk, "aspp_channels": 8})


def test_a_missing_weights_file_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match=r"model.backbone.args.weights: weights file '.*nowhere.pth' does not "
                                              r"exist"):
        build("backbones", "hrnetv2", {"weights": tmp_path / "nowhere.pth"})


def test_an_unknown_timm_model_suggests_close_names():
    with pytest.raises(ValidationError, match="unknown timm model 'resnet81'; did you mean 'resnet18'"):
        default_registry().get("backbones", "deeplabv3plus").Args(model="resnet81")
