"""ResNet layout (torchvision-compatible), weight loading and stem adaptation."""

import pytest
import torch

from navsim_drivedpo.model.resnet import (
    ResNetWeightsError,
    adapt_conv1_weight,
    load_resnet_weights,
    resnet18,
    resnet34,
    resnet_output_size,
)


@pytest.fixture(scope="module")
def r34():
    return resnet34()


def test_torchvision_layout_and_parameter_counts(r34):
    # torchvision: resnet34 21,797,672 params / 218 state-dict entries; resnet18 11,689,512 params
    assert sum(p.numel() for p in r34.parameters()) == 21_797_672
    assert sum(p.numel() for p in resnet18().parameters()) == 11_689_512
    sd = r34.state_dict()
    assert len(sd) == 218
    assert list(sd)[:6] == [
        "conv1.weight",
        "bn1.weight",
        "bn1.bias",
        "bn1.running_mean",
        "bn1.running_var",
        "bn1.num_batches_tracked",
    ]
    assert tuple(sd["conv1.weight"].shape) == (64, 3, 7, 7)
    assert tuple(sd["layer1.2.conv2.weight"].shape) == (64, 64, 3, 3)
    assert tuple(sd["layer2.0.downsample.0.weight"].shape) == (128, 64, 1, 1)
    assert "layer2.0.downsample.1.running_var" in sd
    assert "layer3.5.bn2.weight" in sd and "layer3.6.bn2.weight" not in sd
    assert not any(k.startswith("layer1.0.downsample") for k in sd)
    assert tuple(sd["fc.weight"].shape) == (1000, 512) and tuple(sd["fc.bias"].shape) == (1000,)


@pytest.mark.slow
def test_state_dict_round_trip_strict(tmp_path, r34):
    path = tmp_path / "resnet34-torchvision.pth"
    torch.save(r34.state_dict(), path)
    fresh = resnet34()
    report = load_resnet_weights(fresh, str(path))
    assert report == {"dropped": [], "adapted": [], "kept_from_model": []}
    for k, v in r34.state_dict().items():
        assert torch.equal(v, fresh.state_dict()[k]), k
    # plain torch strict load works too (same layout)
    fresh.load_state_dict(torch.load(path, weights_only=True), strict=True)


def test_wrapped_prefixed_timm_style_into_feature_extractor(tmp_path, r34):
    sd = {"module." + k: v for k, v in r34.state_dict().items() if not k.endswith("num_batches_tracked")}
    path = tmp_path / "timm_resnet34.pth"
    torch.save({"state_dict": sd, "epoch": 3}, path)
    feat = resnet34(num_classes=0, in_channels=2)
    report = load_resnet_weights(feat, str(path))
    assert report["dropped"] == ["fc.weight", "fc.bias"]
    assert report["adapted"] == ["conv1.weight"]
    assert len(report["kept_from_model"]) == 36  # every BN's num_batches_tracked
    assert torch.equal(feat.layer4[2].conv2.weight, r34.layer4[2].conv2.weight)
    expected = r34.conv1.weight.sum(1, keepdim=True).repeat(1, 2, 1, 1) / 2
    assert torch.allclose(feat.conv1.weight, expected)


def test_explicit_prefix(tmp_path):
    net = resnet18(num_classes=0)
    path = tmp_path / "transfuser.ckpt"
    torch.save({"state_dict": {"agent._backbone.image_encoder." + k: v for k, v in net.state_dict().items()}}, path)
    load_resnet_weights(resnet18(num_classes=0), str(path), prefix="agent._backbone.image_encoder.")
    with pytest.raises(ResNetWeightsError, match="prefix"):
        load_resnet_weights(resnet18(num_classes=0), str(path), prefix="nope.")


def test_corrupted_key_gives_clear_error(tmp_path, r34):
    sd = dict(r34.state_dict())
    sd["layer3.1.conv_one.weight"] = sd.pop("layer3.1.conv1.weight")
    path = tmp_path / "broken_resnet34.pth"
    torch.save(sd, path)
    with pytest.raises(ResNetWeightsError) as err:
        load_resnet_weights(resnet34(), str(path))
    msg = str(err.value)
    assert str(path) in msg and "layer3.1.conv1.weight" in msg and "missing" in msg


def test_unexpected_key_and_shape_mismatch(tmp_path):
    net = resnet18()
    sd = dict(net.state_dict())
    sd["extra.weight"] = torch.zeros(1)
    p1 = tmp_path / "extra.pth"
    torch.save(sd, p1)
    with pytest.raises(ResNetWeightsError, match=r"extra\.weight.*unexpected"):
        load_resnet_weights(resnet18(), str(p1))
    p2 = tmp_path / "r18.pth"
    torch.save(net.state_dict(), p2)
    with pytest.raises(ResNetWeightsError, match=r"r18\.pth.*conv1\.weight.*shape"):
        load_resnet_weights(resnet18(width_mult=0.5), str(p2))
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        load_resnet_weights(resnet18(), str(tmp_path / "missing.pth"))


def test_adapted_stem_preserves_grey_response():
    w = torch.randn(8, 3, 7, 7)
    grey = torch.rand(1, 1, 16, 16)
    ref = torch.nn.functional.conv2d(grey.repeat(1, 3, 1, 1), w)
    for c in (1, 2):
        out = torch.nn.functional.conv2d(grey.repeat(1, c, 1, 1), adapt_conv1_weight(w, c))
        assert torch.allclose(out, ref, atol=1e-5)


def test_width_mult_stride_and_output_size():
    net = resnet18(num_classes=0, width_mult=0.25, stem_maxpool=False, in_channels=1)
    assert net.stage_channels == (16, 32, 64, 128) and net.stage_strides == (2, 4, 8, 16)
    feats = net.forward_features(torch.rand(1, 1, 64, 60))
    assert [tuple(f.shape[-2:]) for f in feats] == [(32, 30), (16, 15), (8, 8), (4, 4)]
    assert resnet_output_size(64, stem_maxpool=False) == 4
    assert resnet_output_size(60, stem_maxpool=False) == 4
    assert resnet_output_size(256) == 8 and resnet_output_size(1024) == 32
    with pytest.raises(RuntimeError):
        net(torch.rand(1, 1, 32, 32))
