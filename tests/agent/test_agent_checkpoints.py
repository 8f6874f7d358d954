"""Checkpoint round trips (our format, Lightning-style 'agent.' keys), YAML instantiation."""

import logging
import os

import numpy as np
import pytest
import torch

from navsim_drivedpo.agent import DriveDPOAgent, agent_from_yaml, load_agent_yaml, read_state_dict
from navsim_drivedpo.anchors import save_vocabulary
from navsim_drivedpo.common.errors import VocabularyMismatchError

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
LIGHT_YAML = os.path.join(ROOT, "agent_configs", "drivedpo_agent_light.yaml")
DEFAULT_YAML = os.path.join(ROOT, "agent_configs", "drivedpo_agent.yaml")


def _features(agent, records):
    out = []
    for r in records:
        f = {}
        for b in agent.get_feature_builders():
            f.update(b.compute_features(r.scene.get_agent_input()))
        out.append(f)
    return {k: torch.stack([f[k] for f in out]) for k in out[0]}


def _trained(light_agent, records, **kw):
    """An agent whose weights differ from a fresh one (one optimiser step)."""
    agent = light_agent(**kw)
    torch.manual_seed(123)
    for p in agent.trainable_parameters():
        p.data.add_(0.01 * torch.randn_like(p))
    return agent


@pytest.mark.slow
def test_own_format_round_trip(light_agent, records, tmp_path):
    src = _trained(light_agent, records)
    src.eval()
    feats = _features(src, records)
    with torch.no_grad():
        ref = src.forward(feats)["logits"]
    path = tmp_path / "agent.pt"
    src.save_checkpoint(str(path))
    obj = torch.load(str(path), weights_only=True)
    assert obj["format"] == "drivedpo-agent" and obj["vocabulary_sha256"] == src.vocabulary_sha256
    assert obj["config"]["d_model"] == 64 and obj["loss"] == "distill"
    dst = light_agent(checkpoint_path=str(path))
    with torch.no_grad():
        assert not torch.allclose(dst.eval().forward(feats)["logits"], ref)
    dst.initialize()
    with torch.no_grad():
        torch.testing.assert_close(dst.eval().forward(feats)["logits"], ref, rtol=0, atol=0)
    again = DriveDPOAgent.from_checkpoint(str(path), score_source=None)
    with torch.no_grad():
        torch.testing.assert_close(again.eval().forward(feats)["logits"], ref, rtol=0, atol=0)
    np.testing.assert_array_equal(again.vocabulary.astype(np.float32), src.vocabulary.astype(np.float32))


@pytest.mark.slow
def test_lightning_checkpoint_with_agent_prefix(light_agent, records, tmp_path):
    src = _trained(light_agent, records)
    src.eval()
    feats = _features(src, records)
    with torch.no_grad():
        ref = src.forward(feats)["logits"]
    lightning = {
        "epoch": 3,
        "global_step": 120,
        "pytorch-lightning_version": "2.2.1",
        "state_dict": {"agent." + k: v for k, v in src.state_dict().items()},
        "loops": {"fit_loop": {"state_dict": {}}},
        "optimizer_states": [],
        "lr_schedulers": [],
    }
    path = tmp_path / "epoch=3.ckpt"
    torch.save(lightning, str(path))
    sd, meta = read_state_dict(str(path))
    assert meta == {} and not any(k.startswith("agent.") for k in sd)
    dst = light_agent(checkpoint_path=str(path))
    dst.initialize()
    with torch.no_grad():
        torch.testing.assert_close(dst.eval().forward(feats)["logits"], ref, rtol=0, atol=0)
    # a DPO agent loads a distill checkpoint: the reference becomes a copy of the loaded policy
    dpo = light_agent(loss="dpo", checkpoint_path=str(path))
    dpo.initialize()
    with torch.no_grad():
        torch.testing.assert_close(dpo.reference_policy(feats)["logits"], ref, rtol=0, atol=0)
    # ... and the stage-2 training start: init_checkpoint_path, loaded in the constructor
    dpo2 = light_agent(loss="dpo", init_checkpoint_path=str(path))
    with torch.no_grad():
        torch.testing.assert_close(dpo2.eval().policy(feats)["logits"], ref, rtol=0, atol=0)
        torch.testing.assert_close(dpo2.reference_policy(feats)["logits"], ref, rtol=0, atol=0)


def test_bad_checkpoints(light_agent, tmp_path, vocab_path, caplog):
    src = light_agent()
    # keys that do not match (a score-learning checkpoint into a distill agent)
    score = light_agent(loss="score")
    p = tmp_path / "score.pt"
    score.save_checkpoint(str(p))
    with pytest.raises(ValueError, match="unexpected"):
        light_agent(checkpoint_path=str(p)).initialize()
    # another architecture
    other = light_agent(config={"preset": "light", "d_model": 32, "decoder_heads": 4})
    p2 = tmp_path / "other.pt"
    other.save_checkpoint(str(p2))
    with pytest.raises(ValueError, match="model config"):
        light_agent(checkpoint_path=str(p2)).initialize()
    # pickled objects are refused (weights_only=True)
    p3 = tmp_path / "pickled.pt"
    torch.save({"state_dict": src.state_dict(), "extra": logging.getLogger("x")}, str(p3))
    with pytest.raises(ValueError, match="weights_only"):
        light_agent(checkpoint_path=str(p3)).initialize()
    with pytest.raises(FileNotFoundError):
        light_agent(checkpoint_path=str(tmp_path / "none.pt")).initialize()
    # a checkpoint of another vocabulary: refused (both hashes and files named) or adopted
    p4 = tmp_path / "src.pt"
    src.save_checkpoint(str(p4))
    v2 = tmp_path / "v2.npy"
    save_vocabulary(str(v2), np.load(vocab_path)[:32] * 1.1)
    keep = light_agent(vocabulary_path=str(v2), checkpoint_path=str(p4), score_source=None)
    with pytest.raises(VocabularyMismatchError, match="another anchor vocabulary") as e:
        keep.initialize()
    assert str(p4) in str(e.value) and str(v2) in str(e.value) and src.vocabulary_sha256 in str(e.value)
    assert keep.num_anchors == 32
    adopt = light_agent(
        vocabulary_path=str(v2), checkpoint_path=str(p4), use_checkpoint_vocabulary=True, score_source=None
    )
    adopt.initialize()
    assert adopt.num_anchors == 64 and adopt.vocabulary_sha256 == src.vocabulary_sha256


def test_agent_from_light_yaml(vocab_path, records, monkeypatch):
    agent = agent_from_yaml(
        LIGHT_YAML, vocabulary_path=vocab_path, loss="dpo", **{"safety_dpo.beta": 0.2, "config": {"d_model": 32}}
    )
    assert isinstance(agent, DriveDPOAgent)
    assert agent.model_config.d_model == 32 and agent.model_config.use_camera is True
    assert agent.model_config.lidar_height == 64 and agent.num_anchors == 64
    assert agent.loss_name == "dpo" and agent.safety_dpo_config.beta == pytest.approx(0.2)
    assert agent.settings.optimizer.lr == pytest.approx(1e-4) and agent.settings.checkpoints.path is None
    assert agent.safety_dpo_config.distillation.w1 == pytest.approx(0.1)
    traj = agent.compute_trajectory(records[0].scene.get_agent_input())
    assert traj.poses.shape == (8, 3)  # NAVSIM v1.1's sampling (the YAML's trajectory_sampling), from 40-pose anchors
    # the shipped default vocabulary when vocabulary_path is null
    default = agent_from_yaml(LIGHT_YAML)
    assert default.num_anchors == 256 and default.vocabulary_path.endswith("drivedpo_synthetic_256.npy")
    # ${oc.env:...} interpolation (Hydra syntax) without Hydra
    monkeypatch.setenv("DRIVEDPO_TEST_VOCAB", vocab_path)
    node = load_agent_yaml(
        LIGHT_YAML, vocabulary_path="${oc.env:DRIVEDPO_TEST_VOCAB}", checkpoint_path="${oc.env:DRIVEDPO_UNSET_VAR,null}"
    )
    assert node["vocabulary_path"] == "${oc.env:DRIVEDPO_TEST_VOCAB}"  # overrides are taken literally
    p = os.path.join(os.path.dirname(vocab_path), "agent.yaml")
    with open(LIGHT_YAML) as fh:
        text = fh.read().replace("vocabulary_path: null", "vocabulary_path: ${oc.env:DRIVEDPO_TEST_VOCAB}")
    with open(p, "w") as fh:
        fh.write(text.replace("checkpoint_path: null", "checkpoint_path: ${oc.env:DRIVEDPO_UNSET_VAR,null}"))
    node = load_agent_yaml(p)
    assert node["vocabulary_path"] == vocab_path and node["checkpoint_path"] is None
    with open(p, "w") as fh:
        fh.write(text.replace("lr: 1.0e-4", "lr: ${optimizer.lr}"))
    with pytest.raises(ValueError, match="needs Hydra"):
        load_agent_yaml(p)


def test_default_yaml_keys_match_the_constructor():
    import inspect

    node = load_agent_yaml(DEFAULT_YAML)
    assert node["_target_"] == "navsim_drivedpo.agent.DriveDPOAgent" and node["_convert_"] == "all"
    params = set(inspect.signature(DriveDPOAgent.__init__).parameters)
    assert set(node) - {"_target_", "_convert_"} <= params
    assert node["config"]["preset"] == "default" and node["config"]["use_camera"] is True
    light = load_agent_yaml(LIGHT_YAML)
    assert set(light) == set(node)
    assert isinstance(node["lr"], float)  # 1.0e-4, not the YAML 1.1 string '1e-4'
