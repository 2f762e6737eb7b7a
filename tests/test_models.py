"""Early-fusion networks: first-layer inflation (seed 000 eq. 1), heads, Fig. 5 transfer, Glorot init."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torchvision
from torch import nn

from fusionservo.models import (ARCHS, FusionNet, StaticAdaptiveAvgPool2d, build, first_conv, inflate_rgb_filters,
                                load_state_dict, transfer_map_filters)

TORCHVISION = {"resnet18": (torchvision.models.resnet18, "conv1", "fc"),
               "alexnet": (torchvision.models.alexnet, "features.0", "classifier.6")}


@pytest.fixture(scope="module")
def state_dicts(tmp_path_factory):
    """Random torchvision-format RGB state dicts saved to files, as a user's local weights would be."""
    torch.manual_seed(123)
    out = {}
    for name, (make, _, _) in TORCHVISION.items():
        path = tmp_path_factory.mktemp("weights") / f"{name}.pth"
        sd = make(weights=None).state_dict()
        torch.save(sd, path)
        out[name] = (path, sd)
    return out


@pytest.mark.parametrize("arch", ["resnet18", "alexnet"])
@pytest.mark.parametrize("in_channels", [6, 8, 12])
def test_first_layer_inflation_is_seed000_eq1(state_dicts, arch, in_channels):
    path, sd = state_dicts[arch]
    _, conv_name, fc_name = TORCHVISION[arch]
    model = build(arch, in_channels, pretrained=path, input_size=64)
    w = sd[f"{conv_name}.weight"].double().numpy()
    got = first_conv(model).weight.detach().double().numpy()
    assert got.shape == (w.shape[0], in_channels, *w.shape[2:])
    # I1 and I2 inherit the RGB filters unchanged.
    np.testing.assert_array_equal(got[:, 0:3], w)
    np.testing.assert_array_equal(got[:, 3:6], w)
    # Every map channel is the grey conversion of the RGB filter.
    grey = 0.299 * w[:, 0] + 0.587 * w[:, 1] + 0.114 * w[:, 2]
    for c in range(6, in_channels):
        np.testing.assert_allclose(got[:, c], grey, rtol=0, atol=1e-7)
    # Everything else is the file's weights; the classifier became 6 linear outputs.
    own = model.backbone.state_dict()
    for key, value in sd.items():
        if not key.startswith((conv_name + ".weight", fc_name + ".")):
            torch.testing.assert_close(own[key], value, rtol=0, atol=0)
    last = model.backbone.get_submodule(fc_name)
    assert isinstance(last, nn.Linear) and last.out_features == 6


def test_maps_only_network_gets_grey_filters_on_every_channel(state_dicts):
    path, sd = state_dicts["alexnet"]
    model = build("alexnet", 6, pretrained=path, input_size=64, rgb_images=0)
    w = sd["features.0.weight"]
    grey = 0.299 * w[:, 0] + 0.587 * w[:, 1] + 0.114 * w[:, 2]
    for c in range(6):
        torch.testing.assert_close(first_conv(model).weight[:, c], grey)
    torch.testing.assert_close(first_conv(model).bias, sd["features.0.bias"], rtol=0, atol=0)


def test_inflate_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(out, 3, k, k\)"):
        inflate_rgb_filters(torch.zeros(4, 2, 3, 3), 8)
    with pytest.raises(ValueError, match="cannot hold 2 RGB images"):
        inflate_rgb_filters(torch.zeros(4, 3, 3, 3), 5)


@pytest.mark.parametrize("arch,size", [("resnet18", 32), ("alexnet", 64), ("ribeiro", 32)])
@pytest.mark.parametrize("in_channels", [6, 8])
def test_output_is_b_by_6_and_takes_either_sign(arch, size, in_channels):
    torch.manual_seed(0)
    model = build(arch, in_channels, input_size=size).eval()
    with torch.no_grad():
        y = model(torch.rand(16, in_channels, 48, 48))  # resized to `size` inside
    assert y.shape == (16, 6) and torch.isfinite(y).all()
    assert (y < 0).any() and (y > 0).any()
    # No activation after the last linear layer.
    assert isinstance(list(model.backbone.modules())[-1], nn.Linear)


def test_label_destandardization_and_input_normalization():
    torch.manual_seed(0)
    model = build("ribeiro", 6, input_size=32, dropout=0.0).eval()
    x = torch.rand(3, 6, 32, 32)
    raw = model(x, standardized=True)
    model.set_statistics(input_mean=[0.0] * 6, input_std=[1.0] * 6, label_mean=[1, 2, 3, 4, 5, 6], label_std=[2.0] * 6)
    torch.testing.assert_close(model(x), raw * 2 + torch.arange(1.0, 7.0))
    with pytest.raises(ValueError, match="label_std must be > 0"):
        model.set_statistics(label_std=[0.0] * 6)
    with pytest.raises(ValueError, match="input_mean must be 6 finite numbers"):
        model.set_statistics(input_mean=[0.0] * 5)


@pytest.mark.parametrize("arch", ["alexnet", "resnet18", "ribeiro"])
def test_two_stage_transfer_copies_map_filters(arch):
    torch.manual_seed(1)
    size = 64 if arch == "alexnet" else 32
    stage1 = build(arch, 6, input_size=size, rgb_images=0)
    fused = build(arch, 12, input_size=size)
    before = first_conv(fused).weight.detach().clone()
    transfer_map_filters(stage1, fused)
    after = first_conv(fused).weight.detach()
    torch.testing.assert_close(after[:, 6:], first_conv(stage1).weight.detach(), rtol=0, atol=0)
    torch.testing.assert_close(after[:, :6], before[:, :6], rtol=0, atol=0)
    if first_conv(stage1).bias is not None:
        torch.testing.assert_close(first_conv(fused).bias, first_conv(stage1).bias, rtol=0, atol=0)
    with pytest.raises(ValueError, match="expected 6 image channels"):
        transfer_map_filters(stage1, build(arch, 8, input_size=size))


def test_ribeiro_is_glorot_initialized_and_refuses_pretrained(state_dicts):
    model = build("ribeiro", 8, input_size=64)
    for m in model.modules():
        if isinstance(m, (nn.Conv2d, nn.Linear)):
            fan_in = m.weight[0].numel()
            fan_out = m.weight.shape[0] * (m.weight[0, 0].numel() if m.weight.ndim > 2 else 1)
            bound = math.sqrt(6 / (fan_in + fan_out))
            assert m.weight.abs().max() <= bound and m.weight.abs().max() > 0.5 * bound
            assert (m.bias == 0).all()
    with pytest.raises(ValueError, match="from scratch"):
        build("ribeiro", 8, pretrained=state_dicts["resnet18"][0])


@pytest.mark.parametrize("arch,divisor", [("resnet18-half", 2), ("resnet18-quarter", 4)])
def test_narrow_resnet18_is_resnet18_at_a_fraction_of_the_channels(state_dicts, arch, divisor):
    narrow, full = build(arch, 8, input_size=64), build("resnet18", 8, input_size=64)
    widths = [m.out_channels for m in narrow.modules() if isinstance(m, nn.Conv2d)]
    assert widths == [m.out_channels // divisor for m in full.modules() if isinstance(m, nn.Conv2d)]
    assert narrow(torch.rand(2, 8, 64, 64)).shape == (2, 6)
    with pytest.raises(ValueError, match="no torchvision weights"):
        build(arch, 8, pretrained=state_dicts["resnet18"][0])
    with pytest.raises(ValueError, match="no dropout"):
        build(arch, 8, dropout=0.5)


def test_scratch_models_record_nothing_downloaded(monkeypatch):
    # torchvision's weight download must never be reached.
    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", lambda *a, **k: pytest.fail("download attempted"))
    for arch, size in (("resnet18", 32), ("alexnet", 64)):
        assert isinstance(build(arch, 8, input_size=size), FusionNet)


def test_bad_weights_files_give_clear_errors(tmp_path, state_dicts):
    with pytest.raises(FileNotFoundError, match="nothing is downloaded"):
        build("resnet18", 8, pretrained=tmp_path / "missing.pth")
    with pytest.raises(ValueError, match="not a torchvision alexnet state dict"):
        build("alexnet", 8, pretrained=state_dicts["resnet18"][0], input_size=64)
    corrupt = tmp_path / "corrupt.pth"
    corrupt.write_bytes(b"not a zip file at all")
    with pytest.raises(ValueError, match="not a readable weights-only state dict"):
        load_state_dict(corrupt)
    truncated = tmp_path / "truncated.pth"
    truncated.write_bytes(state_dicts["resnet18"][0].read_bytes()[:5000])
    with pytest.raises(ValueError, match="not a readable weights-only state dict"):
        load_state_dict(truncated)
    pickled = tmp_path / "pickled.pth"
    torch.save({"model": nn.Linear(2, 2)}, pickled)  # a pickled module, refused by weights_only
    with pytest.raises(ValueError, match="not a readable weights-only state dict"):
        load_state_dict(pickled)


def test_build_rejects_bad_arguments():
    with pytest.raises(ValueError, match="unknown arch"):
        build("vgg16", 8)
    with pytest.raises(ValueError, match="cannot hold 2 RGB images"):
        build("resnet18", 4)
    with pytest.raises(ValueError, match="input_size for alexnet must be an integer ≥ 63"):
        build("alexnet", 8, input_size=48)
    with pytest.raises(ValueError, match="no dropout"):
        build("resnet18", 8, dropout=0.5)
    assert set(ARCHS) == {"resnet18", "resnet18-half", "resnet18-quarter", "alexnet", "ribeiro"}


@pytest.mark.parametrize("n_in,n_out", [((1, 1), (6, 6)), ((13, 15), (6, 6)), ((7, 5), (3, 4)), ((6, 6), (6, 6))])
def test_static_adaptive_pool_equals_torch(n_in, n_out):
    x = torch.randn(2, 3, *n_in, dtype=torch.float64)
    torch.testing.assert_close(StaticAdaptiveAvgPool2d(n_in, n_out).double()(x), nn.AdaptiveAvgPool2d(n_out)(x))


def test_frozen_pools_keep_the_torchvision_output(state_dicts):
    # AlexNet at 64 px pools a 1×1 feature map to 6×6: the frozen pool replaces torchvision's exactly.
    path, sd = state_dicts["alexnet"]
    model = build("alexnet", 6, pretrained=path, input_size=64).eval()
    assert isinstance(model.backbone.avgpool, StaticAdaptiveAvgPool2d)
    ref = torchvision.models.alexnet(weights=None).eval()
    ref.load_state_dict(sd)
    with torch.no_grad():
        f = ref.features(torch.rand(2, 3, 64, 64))
        torch.testing.assert_close(model.backbone.avgpool(f), ref.avgpool(f))
