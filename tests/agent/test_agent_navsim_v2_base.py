"""The agents construct on NAVSIM v2's AbstractAgent too, whose constructor requires ``trajectory_sampling``."""

import torch

from navsim_drivedpo.agent import _navsim
from navsim_drivedpo.common.dataclasses import TrajectorySampling


class _V1Like(torch.nn.Module):  # NAVSIM v1.1: AbstractAgent(requires_scene=False)
    def __init__(self, requires_scene: bool = False):
        super().__init__()
        self.requires_scene = requires_scene


class _V2Like(torch.nn.Module):  # NAVSIM v2.x: AbstractAgent(trajectory_sampling, requires_scene=False)
    def __init__(self, trajectory_sampling, requires_scene: bool = False):
        super().__init__()
        self._trajectory_sampling = trajectory_sampling
        self.requires_scene = requires_scene


def test_init_abstract_agent_follows_the_installed_signature(monkeypatch):
    monkeypatch.setattr(_navsim, "AbstractAgent", _V2Like)
    a = _V2Like.__new__(_V2Like)
    _navsim.init_abstract_agent(a)
    s = a._trajectory_sampling
    assert int(s.num_poses) == 8 and abs(float(s.interval_length) - 0.5) < 1e-12 and a.requires_scene is False
    out = TrajectorySampling(num_poses=40, interval_length=0.1)
    _navsim.set_output_sampling(a, out)
    assert a._trajectory_sampling is out
    monkeypatch.setattr(_navsim, "AbstractAgent", _V1Like)
    b = _V1Like.__new__(_V1Like)
    _navsim.init_abstract_agent(b, requires_scene=True)
    assert b.requires_scene is True and not hasattr(b, "_trajectory_sampling")


def test_drivedpo_agent_records_its_output_sampling(light_agent):
    agent = light_agent()
    assert agent._trajectory_sampling is agent.output_sampling
