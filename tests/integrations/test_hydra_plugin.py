"""The Hydra search-path plugin (hydra_plugins/drivedpo_searchpath): with this package installed, Hydra finds the
shipped agent YAMLs as the config group ``agent``, the way NAVSIM's scripts select an agent
(``agent=drivedpo_agent``). Skipped where hydra-core is not installed."""

import os

import pytest
import yaml

hydra = pytest.importorskip("hydra")

from hydra import compose, initialize_config_dir  # noqa: E402
from hydra.core.plugins import Plugins  # noqa: E402
from hydra.plugins.search_path_plugin import SearchPathPlugin  # noqa: E402

from navsim_drivedpo.agent import shipped_agent_yaml  # noqa: E402


def _navsim_like_config_dir(tmp_path):
    """A primary config shaped like NAVSIM's default_training.yaml: a defaults list whose ``agent`` group
    default is one of the checkout's own agents (NAVSIM's tree knows nothing of ours)."""
    (tmp_path / "agent").mkdir()
    (tmp_path / "agent" / "ego_status_mlp_agent.yaml").write_text("_target_: some.Agent\nlr: 1.0e-4\n")
    (tmp_path / "default_training.yaml").write_text(
        "defaults:\n  - agent: ego_status_mlp_agent\n  - _self_\n\nsplit: trainval\n"
    )
    return str(tmp_path)


def test_plugin_is_discovered():
    names = [p.__name__ for p in Plugins.instance().discover(SearchPathPlugin)]
    assert "DriveDPOSearchPathPlugin" in names


@pytest.mark.parametrize("name", ["drivedpo_agent", "drivedpo_agent_light"])
def test_agent_group_resolves_to_the_shipped_yaml(tmp_path, name):
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=_navsim_like_config_dir(tmp_path), version_base=None):
        cfg = compose("default_training", overrides=[f"agent={name}"])
        own = compose("default_training")
    with open(shipped_agent_yaml(name)) as fh:
        assert OmegaConf.to_container(cfg.agent) == yaml.safe_load(fh)
    assert own.agent._target_ == "some.Agent"  # the checkout's own default is untouched


def test_overrides_reach_the_agent(tmp_path, vocab_path):
    """NAVSIM-style overrides on the composed node, then Hydra's own instantiate (not our loader)."""
    from hydra.utils import instantiate

    with initialize_config_dir(config_dir=_navsim_like_config_dir(tmp_path), version_base=None):
        cfg = compose(
            "default_training",
            overrides=[
                "agent=drivedpo_agent_light",
                f"agent.vocabulary_path={vocab_path}",
                "agent.trajectory_sampling.interval_length=0.1",
                "agent.loss=dpo",
            ],
        )
    agent = instantiate(cfg.agent)
    assert type(agent).__name__ == "DriveDPOAgent" and agent.loss_name == "dpo"
    assert (agent.output_sampling.num_poses, agent.output_sampling.interval_length) == (40, 0.1)
    assert os.path.samefile(agent.vocabulary_path, vocab_path)


@pytest.fixture
def vocab_path(tmp_path):
    import numpy as np

    from navsim_drivedpo.anchors import save_vocabulary

    t = np.arange(1, 41, dtype=np.float64) / 10.0
    v = np.stack([np.stack([s * t, 0.1 * s * t**2, 0.01 * s * t], -1) for s in np.linspace(1.0, 8.0, 16)])
    p = tmp_path / "vocab16.npy"
    save_vocabulary(str(p), v)
    return str(p)
