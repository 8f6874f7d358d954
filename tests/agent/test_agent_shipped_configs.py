"""The agent YAMLs shipped as package data: where they are, NAVSIM v1.1's output sampling (8 poses at 0.5 s) by
default, the anchors' own 40 poses at 0.1 s as an override, and the checkout's agent_configs/ links."""

import os

import numpy as np
import pytest
import torch

from navsim_drivedpo.agent import agent_from_yaml, shipped_agent_yaml
from navsim_drivedpo.agent.config_loading import SHIPPED_AGENT_DIR
from navsim_drivedpo.anchors import load_vocabulary

import navsim_drivedpo

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
NAMES = ("drivedpo_agent", "drivedpo_agent_light")


def test_shipped_yamls_are_package_data():
    pkg = os.path.dirname(os.path.abspath(navsim_drivedpo.__file__))
    assert os.path.realpath(SHIPPED_AGENT_DIR) == os.path.join(os.path.realpath(pkg), "agent", "configs", "agent")
    for name in NAMES:
        p = shipped_agent_yaml(name)
        assert p == shipped_agent_yaml(name + ".yaml") and os.path.isfile(p)
        assert os.path.dirname(p) == SHIPPED_AGENT_DIR
    assert os.path.basename(shipped_agent_yaml()) == "drivedpo_agent_light.yaml"


@pytest.mark.parametrize("bad", ["nope", "../agent/configs/agent/drivedpo_agent", "drivedpo_agent.yml"])
def test_unknown_shipped_name_lists_the_shipped_ones(bad):
    with pytest.raises(ValueError, match=r"no shipped agent config .*shipped: drivedpo_agent, drivedpo_agent_light"):
        shipped_agent_yaml(bad)


def test_checkout_agent_configs_are_the_shipped_files():
    d = os.path.join(ROOT, "agent_configs")
    if not os.path.isdir(d) or os.path.realpath(ROOT) not in os.path.realpath(SHIPPED_AGENT_DIR):
        pytest.skip("not a source checkout (installed package)")
    for name in NAMES:
        assert os.path.samefile(os.path.join(d, name + ".yaml"), shipped_agent_yaml(name))


@pytest.mark.parametrize("name", NAMES)
def test_shipped_default_is_navsim_sampling(name, vocab_path):
    """8 poses at 0.5 s out of compute_trajectory / forward: the selected anchor's poses at 0.5, 1.0, ... 4.0 s."""
    agent = agent_from_yaml(shipped_agent_yaml(name), vocabulary_path=vocab_path)
    s = agent.output_sampling
    assert (s.num_poses, s.interval_length, s.time_horizon) == (8, 0.5, 4)
    assert (agent.anchor_sampling.num_poses, agent.anchor_sampling.interval_length) == (40, 0.1)
    vocab = load_vocabulary(vocab_path)
    for i in (0, 17, 63):
        traj = agent.trajectory_of(i)
        assert traj.poses.shape == (8, 3) and traj.trajectory_sampling.num_poses == 8
        np.testing.assert_allclose(traj.poses, vocab[i, 4::5], atol=1e-9)  # the 2 Hz poses of the anchor


def test_forward_trajectory_has_the_output_sampling(vocab_path, records):
    from navsim_drivedpo.agent.inference import policy_outputs

    agent = agent_from_yaml(shipped_agent_yaml("drivedpo_agent_light"), vocabulary_path=vocab_path)
    agent.eval()
    po = policy_outputs(agent, records[0].scene.get_agent_input())
    assert po.trajectory.poses.shape == (8, 3) and po.predictions["trajectory"].shape[1:] == (8, 3)
    with torch.no_grad():
        t = agent.compute_trajectory(records[0].scene.get_agent_input())
    np.testing.assert_allclose(t.poses, po.trajectory.poses)


@pytest.mark.parametrize(
    "override",
    [
        {"trajectory_sampling": None},
        {"trajectory_sampling": {"interval_length": 0.1}},
        {"trajectory_sampling.interval_length": 0.1},
    ],
)
def test_anchor_sampling_option(override, vocab_path):
    """40 x 0.1 s: `trajectory_sampling: null` (the anchors' own) or interval_length 0.1 (merged into the node)."""
    agent = agent_from_yaml(shipped_agent_yaml("drivedpo_agent_light"), vocabulary_path=vocab_path, **override)
    assert (agent.output_sampling.num_poses, agent.output_sampling.interval_length) == (40, 0.1)
    np.testing.assert_array_equal(agent.trajectory_of(5).poses, load_vocabulary(vocab_path)[5])
