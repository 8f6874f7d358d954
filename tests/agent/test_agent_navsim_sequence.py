"""DriveDPOAgent driven through NAVSIM v1.1's call sequence on synthetic scenes (light config, 64 anchors)."""

import logging

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from navsim_drivedpo.anchors import load_vocabulary
from navsim_drivedpo.common.dataclasses import Trajectory


def _dataset(agent, records):
    """What NAVSIM's Dataset + DataLoader do: per-sample builder dicts, default collate."""
    fbs, tbs = agent.get_feature_builders(), agent.get_target_builders()
    names = [b.get_unique_name() for b in fbs + tbs]
    assert len(set(names)) == len(names)
    items = []
    for r in records:
        ai = r.scene.get_agent_input()
        feats, targs = {}, {}
        for b in fbs:
            feats.update(b.compute_features(ai))
        for b in tbs:
            targs.update(b.compute_targets(r.scene))
        assert all(isinstance(v, torch.Tensor) for v in {**feats, **targs}.values())
        items.append((feats, targs))
    return default_collate(items)


def test_sensor_config(light_agent):
    sc = light_agent().get_sensor_config()
    assert sc.lidar_pc == [3]
    assert sc.cam_f0 is False and sc.cam_b0 is False  # light config: LiDAR only
    sc = light_agent(config={"preset": "light", "use_camera": True}).get_sensor_config()
    assert sc.cam_f0 == sc.cam_l0 == sc.cam_r0 == [3] and sc.cam_l1 is False and sc.cam_b0 is False


@pytest.mark.parametrize("loss", ["distill", "dpo", "score"])
@pytest.mark.slow
def test_training_step(light_agent, records, loss):
    agent = light_agent(loss=loss)
    assert agent.name() == "DriveDPOAgent"
    features, targets = _dataset(agent, records)
    b = len(records)
    assert features["lidar_feature"].shape == (b, 1, 64, 64) and features["status_feature"].shape == (b, 8)
    assert targets["trajectory"].shape == (b, 8, 3) and targets["anchor_trajectory"].shape == (b, 40, 3)
    assert targets["score_pdms"].shape == (b, 64)
    agent.train()
    opt = agent.get_optimizers()
    assert isinstance(opt, torch.optim.AdamW) and opt.param_groups[0]["lr"] == pytest.approx(1e-4)
    pred = agent.forward(features)
    assert pred["logits"].shape == (b, 64) and pred["log_probs"].shape == (b, 64)
    assert pred["anchor_index"].shape == (b,) and pred["trajectory"].shape == (b, 40, 3)
    value = agent.compute_loss(features, targets, pred)
    assert value.ndim == 0 and torch.isfinite(value)
    opt.zero_grad()
    value.backward()
    grads = [p.grad for p in agent.trainable_parameters()]
    assert any(g is not None and g.abs().sum() > 0 for g in grads)
    opt.step()
    assert agent.last_loss_terms
    if loss == "dpo":
        assert agent.reference_policy is not None and not agent.reference_policy.training
        assert all(p.grad is None and not p.requires_grad for p in agent.reference_policy.parameters())
        ref_ids = {id(p) for p in agent.reference_policy.parameters()}
        assert not any(id(p) in ref_ids for g in opt.param_groups for p in g["params"])
        # the reference is the pre-step policy; refresh makes them equal again
        x = agent.policy(features)["logits"]
        assert not torch.allclose(x, agent.reference_policy(features)["logits"])
        agent.refresh_reference()
        agent.eval()
        torch.testing.assert_close(agent.policy(features)["logits"], agent.reference_policy(features)["logits"])
        assert agent.get_training_callbacks() == [] or len(agent.get_training_callbacks()) == 1
    if loss == "score":
        assert set(k for k in pred if k.startswith("score_logit_")) == {
            f"score_logit_{k}" for k in ("nc", "dac", "ep", "ttc", "c")
        }


def test_compute_trajectory_is_the_argmax_anchor(light_agent, records, vocab_path):
    vocab = load_vocabulary(vocab_path)
    agent = light_agent()
    agent.initialize()  # checkpoint_path None: nothing loaded
    ai = records[0].scene.get_agent_input()
    traj = agent.compute_trajectory(ai)
    assert isinstance(traj, Trajectory)
    assert traj.poses.shape == (40, 3) and traj.trajectory_sampling.num_poses == 40
    assert traj.trajectory_sampling.interval_length == pytest.approx(0.1)
    assert traj.trajectory_sampling.time_horizon == pytest.approx(4.0)
    feats = {}
    for bld in agent.get_feature_builders():
        feats.update(bld.compute_features(ai))
    with torch.no_grad():
        pred = agent.forward({k: v[None] for k, v in feats.items()})
    idx = int(pred["logits"][0].argmax())
    np.testing.assert_array_equal(traj.poses, vocab[idx])
    # NAVSIM's default 8-pose sampling: the anchor's own 2 Hz poses
    agent8 = light_agent(trajectory_sampling={"time_horizon": 4, "interval_length": 0.5})
    agent8.load_state_dict(agent.state_dict())
    t8 = agent8.compute_trajectory(ai)
    assert t8.poses.shape == (8, 3) and t8.trajectory_sampling.num_poses == 8
    np.testing.assert_allclose(t8.poses, vocab[idx, 4::5], atol=1e-12)
    with torch.no_grad():
        assert agent8.forward({k: v[None] for k, v in feats.items()})["trajectory"].shape == (1, 8, 3)
    with pytest.raises(ValueError, match="horizon"):
        light_agent(trajectory_sampling={"time_horizon": 5, "interval_length": 0.5})


def test_missing_scores_and_bad_loss(light_agent, caplog):
    agent = light_agent(score_source=None)
    with pytest.raises(ValueError, match="pdms_cache_path"):
        agent.get_target_builders()
    with pytest.raises(ValueError, match="loss must be one of"):
        light_agent(loss="ppo")
    with caplog.at_level(logging.INFO, logger="navsim_drivedpo.agent.drivedpo_agent"):
        agent.initialize()
    assert "checkpoint_path is None" in caplog.text


def test_imitation_on_all_anchor_poses(light_agent, records):
    agent = light_agent(imitation_poses="anchors")
    features, targets = _dataset(agent, records)
    value = agent.compute_loss(features, targets, agent.forward(features))
    assert torch.isfinite(value)
    with pytest.raises(ValueError, match="poses"):
        agent.compute_loss(features, {**targets, "anchor_trajectory": targets["trajectory"]}, agent.forward(features))
