"""DriveDPOPolicy: outputs, anchor-token sharing, gradients, light-config smoke test."""

import pytest
import torch

from navsim_drivedpo.model import (
    DriveDPOModelConfig,
    DriveDPOPolicy,
    count_parameters,
    light_config,
    make_synthetic_vocabulary,
)


def test_output_shapes_and_probabilities(small_cfg, small_vocab, make_feats):
    model = DriveDPOPolicy(small_cfg, small_vocab).eval()
    with torch.no_grad():
        out = model(make_feats(small_cfg, 3))
    assert set(out) == {"logits", "log_probs", "probs", "anchor_index", "trajectory"}
    assert out["logits"].shape == (3, 256) and out["log_probs"].shape == (3, 256)
    assert out["probs"].shape == (3, 256)
    assert out["anchor_index"].shape == (3,) and out["anchor_index"].dtype == torch.int64
    assert out["trajectory"].shape == (3, 8, 3)
    assert torch.allclose(out["probs"].sum(-1), torch.ones(3), atol=1e-5)
    assert torch.allclose(out["log_probs"], torch.log_softmax(out["logits"], -1))
    assert torch.isfinite(out["logits"]).all()


def test_argmax_trajectory_is_vocabulary_entry(small_cfg, small_vocab, make_feats):
    model = DriveDPOPolicy(small_cfg, small_vocab).eval()
    with torch.no_grad():
        out = model(make_feats(small_cfg, 4))
    idx = out["logits"].argmax(-1)
    assert torch.equal(out["anchor_index"], idx)
    assert torch.equal(out["trajectory"], small_vocab[idx])
    assert torch.equal(model.vocabulary, small_vocab)


@pytest.mark.slow
def test_anchor_tokens_computed_once_and_shared(small_cfg, small_vocab, make_feats):
    model = DriveDPOPolicy(small_cfg, small_vocab).eval()
    calls, queries = [], []
    model.anchor_tokenizer.register_forward_hook(lambda m, i, o: calls.append(o.shape))
    model.decoder.register_forward_pre_hook(lambda m, args: queries.append(args[0]))
    with torch.no_grad():
        model(make_feats(small_cfg, 3))
        assert calls == [torch.Size([256, small_cfg.d_model])]
        model(make_feats(small_cfg, 2))
    assert len(calls) == 2
    q = queries[0]
    assert q.shape == (3, 256, small_cfg.d_model)
    assert torch.equal(q[0], q[1]) and torch.equal(q[0], q[2])
    with torch.no_grad():
        assert torch.equal(q[0], model.anchor_tokens())


@pytest.mark.slow
def test_gradients_reach_every_trainable_parameter(make_feats):
    cfg = light_config(num_anchors=64, use_camera=True)  # camera path too: exercises the fusion convs
    model = DriveDPOPolicy(cfg).train()
    out = model(make_feats(cfg, 2))
    target = torch.tensor([3, 17])
    loss = -out["log_probs"].gather(1, target[:, None]).mean()
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert not missing, missing
    zero = [n for n, p in model.named_parameters() if p.requires_grad and not p.grad.abs().sum() > 0]
    assert not zero, zero
    assert all(torch.isfinite(p.grad).all() for p in model.parameters())
    assert not model.vocabulary.requires_grad


def test_light_forward_backward_batch2_n1024(make_feats):
    cfg = light_config(num_anchors=1024)
    model = DriveDPOPolicy(cfg).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    feats = make_feats(cfg, 2)
    out = model(feats)
    assert out["logits"].shape == (2, 1024)
    loss = -out["log_probs"][:, :8].mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
    assert torch.isfinite(loss)


def test_lidar_only_ignores_camera_and_resamples_inputs(small_cfg, small_vocab, make_feats):
    model = DriveDPOPolicy(small_cfg, small_vocab).eval()
    assert model.backbone.image_encoder is None
    full = make_feats(small_cfg, 2, lidar_hw=(256, 256))  # NAVSIM-size BEV into the 64x64 light config
    with torch.no_grad():
        out = model(full)
        full["camera_feature"] = torch.rand(2, 3, 256, 1024)
        out2 = model(full)
    assert torch.equal(out["logits"], out2["logits"])
    assert model.backbone.num_scene_tokens == 16


def test_camera_required_when_enabled(make_feats):
    cfg = light_config(num_anchors=16, use_camera=True)
    model = DriveDPOPolicy(cfg).eval()
    feats = make_feats(cfg, 1)
    del feats["camera_feature"]
    with pytest.raises(KeyError, match="camera_feature"):
        model(feats)
    with pytest.raises(ValueError, match="status_feature"):
        model({"lidar_feature": torch.rand(1, 1, 64, 64), "status_feature": torch.rand(1, 7)})


def test_decoder_self_attention_optional(make_feats):
    off = DriveDPOPolicy(light_config(num_anchors=32))
    assert not any("self_attn" in n for n, _ in off.named_parameters())
    cfg = light_config(num_anchors=32, decoder_self_attention=True)
    on = DriveDPOPolicy(cfg).eval()
    assert any("decoder.layers.0.self_attn" in n for n, _ in on.named_parameters())
    with torch.no_grad():
        out = on(make_feats(cfg, 2))
    assert out["logits"].shape == (2, 32)


def test_checkpoint_round_trip_carries_vocabulary(small_cfg, small_vocab, tmp_path, make_feats):
    model = DriveDPOPolicy(small_cfg, small_vocab).eval()
    path = tmp_path / "policy.pt"
    torch.save(model.state_dict(), path)
    other = DriveDPOPolicy(small_cfg.replace(num_anchors=40)).eval()  # placeholder vocabulary, other N
    other.load_state_dict(torch.load(path, weights_only=True), strict=True)
    assert torch.equal(other.vocabulary, small_vocab)
    feats = make_feats(small_cfg, 2)
    with torch.no_grad():
        assert torch.allclose(model(feats)["logits"], other(feats)["logits"], atol=1e-6)
    other.set_vocabulary(make_synthetic_vocabulary(100, 8))
    with torch.no_grad():
        assert other(feats)["logits"].shape == (2, 100)


def test_config_defaults_and_light():
    d = DriveDPOModelConfig()
    assert (d.num_anchors, d.fourier_bands, d.d_model, d.decoder_layers, d.decoder_heads) == (8192, 10, 256, 3, 8)
    assert (d.camera_height, d.camera_width, d.lidar_height, d.lidar_width, d.lidar_range_m) == (
        256,
        1024,
        256,
        256,
        32.0,
    )
    assert d.image_arch == d.lidar_arch == "resnet34" and d.use_camera and not d.decoder_self_attention
    assert d.image_backbone_weights is None and d.lidar_backbone_weights is None
    lt = DriveDPOModelConfig.light()
    assert not lt.use_camera and (lt.lidar_height, lt.lidar_width, lt.d_model, lt.decoder_layers) == (64, 64, 64, 1)
    assert DriveDPOModelConfig.from_dict(lt.to_dict()) == lt
    assert light_config(fusion_stages=[4, 2]).fusion_stages == (2, 4)
    with pytest.raises(ValueError):
        DriveDPOModelConfig(image_arch="resnet50")
    with pytest.raises(ValueError):
        DriveDPOModelConfig.from_dict({"bogus": 1})
    assert 0.5e6 < count_parameters(DriveDPOPolicy(light_config(num_anchors=8))) < 2e6
