"""One agent package behind typed protocols (input_kind), and the one features -> model -> trajectory helper."""

import numpy as np
import pytest
import torch

from navsim_drivedpo.agent.baselines import ConstantVelocityAgent, HumanAgent
from navsim_drivedpo.agent.inference import PolicyOutput, policy_outputs, scene_features
from navsim_drivedpo.agent.pdm_closed_agent import PDMClosedAgent
from navsim_drivedpo.agent.protocol import (
    INPUT_KINDS,
    MetricSceneAgent,
    SceneAgent,
    SensorAgent,
    fallback_input_kind_of,
    input_kind_of,
    is_privileged,
)


def test_every_agent_declares_its_input(light_agent):
    agents = {
        "agent_input": [light_agent(), ConstantVelocityAgent()],
        "scene": [HumanAgent()],
        "metric_scene": [PDMClosedAgent()],
    }
    protocol = {"agent_input": SensorAgent, "scene": SceneAgent, "metric_scene": MetricSceneAgent}
    for kind, items in agents.items():
        for a in items:
            assert input_kind_of(a) == kind and kind in INPUT_KINDS
            assert isinstance(a, protocol[kind])
            assert a.requires_scene is (kind != "agent_input")  # NAVSIM's flag stays, consistent
            assert is_privileged(a) is (kind != "agent_input")
            a.initialize()
            assert isinstance(a.name(), str) and a.get_sensor_config() is not None
    assert fallback_input_kind_of(HumanAgent()) == "metric_scene" and fallback_input_kind_of(PDMClosedAgent()) is None


def test_agents_written_against_navsim_alone():
    class Navsim:  # only NAVSIM's attribute
        requires_scene = True

    class Plain:
        pass

    assert input_kind_of(Navsim()) == "scene" and input_kind_of(Plain()) == "agent_input"

    class Bad:
        input_kind = "lidar"

    with pytest.raises(ValueError, match="input_kind"):
        input_kind_of(Bad())


def test_pdm_closed_is_a_metric_scene_agent(records):
    metric = records[0].metric
    agent = PDMClosedAgent()
    traj = agent.compute_trajectory(None, metric)
    assert traj.poses.shape == (40, 3) and traj.trajectory_sampling.interval_length == pytest.approx(0.1)
    np.testing.assert_array_equal(traj.poses, agent.plan_poses(metric))
    with pytest.raises(TypeError, match="MetricScene is required"):  # one return type: no one-argument form
        agent.compute_trajectory(metric)


def test_policy_outputs_is_compute_trajectory(light_agent, records):
    agent = light_agent(trajectory_sampling={"time_horizon": 4, "interval_length": 0.5})
    ai = records[1].scene.get_agent_input()
    agent.train()
    out = policy_outputs(agent, ai)
    assert isinstance(out, PolicyOutput) and agent.training  # mode restored
    traj, probs, index = out.trajectory, out.probabilities, out.index
    assert probs.shape == (64,) and probs.dtype == np.float64 and probs.sum() == pytest.approx(1.0)
    assert index == int(np.argmax(out.logits))
    np.testing.assert_array_equal(traj.poses, agent.compute_trajectory(ai).poses)
    assert traj.poses.shape == (8, 3) and not agent.training  # compute_trajectory leaves eval, like NAVSIM's
    np.testing.assert_allclose(traj.poses, agent.vocabulary[index, 4::5], atol=1e-12)
    # features instead of the AgentInput give the same
    same = policy_outputs(agent, scene_features(agent, ai))
    assert same.index == index and np.array_equal(same.probabilities, probs)
    # the score-learning agent selects by its own score, not the policy argmax
    score = light_agent(loss="score")
    s = policy_outputs(score, ai)
    assert s.index == int(s.predictions["anchor_index"][0]) and "score_logit_nc" in s.predictions


def test_policy_outputs_generic_agent():
    """A NAVSIM-style agent without a vocabulary: its forward's trajectory, NAVSIM's default sampling."""

    class Builder:
        def compute_features(self, agent_input):
            return {"x": torch.ones(2)}

    class Agent(torch.nn.Module):
        def get_feature_builders(self):
            return [Builder()]

        def forward(self, features):
            return {"trajectory": torch.zeros(features["x"].shape[0], 8, 3)}

    out = policy_outputs(Agent(), object())
    assert out.index is None and out.probabilities is None and out.trajectory.poses.shape == (8, 3)
