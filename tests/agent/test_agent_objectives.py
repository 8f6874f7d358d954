"""The objectives behind DriveDPOAgent (loss: distill | dpo | score), the grouped constructor, and checkpoints
written before the objectives existed (tests/fixtures/agent_checkpoints, saved by the pre-objective agent)."""

import inspect
import os

import numpy as np
import pytest
import torch

from navsim_drivedpo.agent import DriveDPOAgent
from navsim_drivedpo.agent.objectives import (
    DistillationObjective,
    LossAnchors,
    Objective,
    SafetyDPOObjective,
    ScoreLearningObjective,
)
from navsim_drivedpo.agent.settings import AgentSettings

FIXTURES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "fixtures", "agent_checkpoints")
#: the tiny config the fixtures were written with
TINY = {
    "preset": "light",
    "d_model": 16,
    "d_ffn": 32,
    "anchor_mlp_hidden": 16,
    "head_hidden": 16,
    "decoder_heads": 2,
    "lidar_width_mult": 0.0625,
    "lidar_height": 32,
    "lidar_width": 32,
    "fourier_bands": 2,
    "lidar_vert_anchors": 2,
    "lidar_horz_anchors": 2,
}


@pytest.mark.parametrize(
    "loss, cls", [("distill", DistillationObjective), ("dpo", SafetyDPOObjective), ("score", ScoreLearningObjective)]
)
def test_objective_per_loss(light_agent, records, loss, cls):
    agent = light_agent(loss=loss)
    assert type(agent.objective) is cls and agent.objective.name == loss == agent.loss_name
    assert isinstance(agent.objective, Objective)
    assert isinstance(agent.objective.loss_anchors, LossAnchors) and agent.objective.loss_anchors.num_anchors == 64
    # the owned modules are registered under the checkpoint names of format v1
    prefixes = {k.split(".")[0] for k in agent.state_dict()}
    assert (
        prefixes == {"policy", "reference_policy"}
        if loss == "dpo"
        else prefixes == ({"policy", "score_heads"} if loss == "score" else {"policy"})
    )
    if loss == "dpo":
        assert agent.reference_policy is agent.objective.reference
        assert agent.objective.rng_state() is not None and len(agent.get_training_callbacks()) in (0, 1)
    else:
        assert agent.objective.reference is None and agent.objective.rng_state() is None
        assert getattr(agent, "reference_policy", None) is None
        with pytest.raises(RuntimeError, match="no reference policy"):
            agent.refresh_reference()
        assert agent.get_training_callbacks() == []
    if loss == "score":
        assert agent.score_heads is agent.objective.heads
        assert {id(p) for p in agent.objective.heads.parameters()} <= {id(p) for p in agent.trainable_parameters()}


def test_dpo_generator_state_round_trip(light_agent, records):
    """rng_state / set_rng_state (the trainer's resumable state): the same pairs after a restore."""
    from torch.utils.data import default_collate

    from navsim_drivedpo.agent.inference import scene_features

    agent = light_agent(loss="dpo")
    items = []
    for r in records:
        targs = {}
        for b in agent.get_target_builders():
            targs.update(b.compute_targets(r.scene))
        items.append((scene_features(agent, r.scene.get_agent_input()), targs))
    features, targets = default_collate(items)
    state = agent.objective.rng_state()
    agent.compute_loss(features, targets, agent.forward(features))
    first = agent.last_dpo_pairs
    assert first is not None and agent.objective.rng_state() is not None
    agent.objective.set_rng_state(state)
    agent.compute_loss(features, targets, agent.forward(features))
    assert agent.last_dpo_pairs == first
    agent.objective.set_rng_state(None)  # ignored


def test_constructor_groups_the_yaml_keys(light_agent):
    params = inspect.signature(DriveDPOAgent.__init__).parameters
    assert set(params) - {"self"} == set(inspect.signature(AgentSettings.from_arguments).parameters) - {"cls"}
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for n, p in params.items() if n not in ("self", "config"))
    agent = light_agent(loss="dpo", lr=3e-4, safety_dpo={"beta": 0.3}, distillation={"w1": 0.2})
    s = agent.settings
    assert s.optimizer.lr == pytest.approx(3e-4) and s.objective.safety_dpo.beta == pytest.approx(0.3)
    assert s.objective.safety_dpo.distillation.w1 == pytest.approx(
        0.2
    )  # the DPO's distillation term = the distillation block
    assert agent.objective.config is s.objective.safety_dpo
    with pytest.raises(ValueError, match="imitation_poses"):
        light_agent(imitation_poses="all")


# The fixtures were written with torch 2.13 on 2 threads. The thread count (OMP_NUM_THREADS=1) and the torch
# release (NAVSIM v1.1's 2.0.1) change the rounding of some kernels: measured up to 2.5e-7 absolute on these logits,
# while a wrongly loaded tensor changes them by orders of magnitude more.
TOL = {"rtol": 1e-5, "atol": 1e-5}


def _expected():
    return torch.load(os.path.join(FIXTURES, "tiny_expected.pt"), weights_only=True)


@pytest.mark.parametrize("loss", ["distill", "dpo", "score"])
def test_pre_objective_checkpoints_load(loss):
    """Checkpoints written by the agent before the objectives existed: same keys, same outputs."""
    exp = _expected()
    path = os.path.join(FIXTURES, f"tiny_{loss}.pt")
    agent = DriveDPOAgent.from_checkpoint(path, score_head_hidden=8)
    assert sorted(agent.state_dict()) == exp[loss]["keys"]
    agent.eval()
    with torch.no_grad():
        pred = agent(exp["features"])
    torch.testing.assert_close(pred["logits"], exp[loss]["logits"], **TOL)
    assert torch.equal(pred["anchor_index"], exp[loss]["anchor_index"])
    if loss == "dpo":  # the reference was loaded from reference_policy.*, not copied from the policy
        with torch.no_grad():
            torch.testing.assert_close(
                agent.objective.reference(exp["features"])["logits"], exp[loss]["reference_logits"], **TOL
            )
        assert not torch.allclose(exp[loss]["reference_logits"], exp[loss]["logits"])
    if loss == "score":
        torch.testing.assert_close(pred["score_logit_nc"], exp[loss]["score_logit_nc"], **TOL)
    # and the round trip through today's save keeps the format-v1 keys
    obj = torch.load(path, weights_only=True)
    assert obj["format"] == "drivedpo-agent" and obj["version"] == 1 and obj["loss"] == loss


@pytest.mark.slow
def test_dpo_checkpoint_into_distill_and_init_from_dpo(tmp_path):
    """A DPO checkpoint scores with a distill agent (reference keys ignored); as init_checkpoint_path of a DPO
    agent the reference becomes the loaded policy."""
    exp = _expected()
    path = os.path.join(FIXTURES, "tiny_dpo.pt")
    vocab = torch.load(path, weights_only=True)["state_dict"]["policy.anchor_tokenizer.vocabulary"].double().numpy()
    distill = DriveDPOAgent(config=TINY, vocabulary=vocab, checkpoint_path=path)
    distill.initialize()
    with torch.no_grad():
        torch.testing.assert_close(distill.eval()(exp["features"])["logits"], exp["dpo"]["logits"], **TOL)
    dpo = DriveDPOAgent(config=TINY, vocabulary=vocab, loss="dpo", init_checkpoint_path=path)
    with torch.no_grad():
        torch.testing.assert_close(dpo.objective.reference(exp["features"])["logits"], exp["dpo"]["logits"], **TOL)
    np.testing.assert_array_equal(dpo.vocabulary, vocab)
