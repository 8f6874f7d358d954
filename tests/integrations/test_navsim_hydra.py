"""NAVSIM v1.1's own Hydra configs select our agent through the search-path plugin, with the overrides of
docs/navsim.md; Hydra's instantiate builds a real NAVSIM ``AbstractAgent``. Needs NAVSIM v1.1 + nuplan-devkit
importable with the real classes (``DRIVEDPO_NAVSIM_ROOT=... DRIVEDPO_NUPLAN_ROOT=...``, see README) and
hydra-core; skipped otherwise."""

import pytest

pytest.importorskip("hydra")

from navsim_drivedpo.common.dataclasses import USING_NAVSIM  # noqa: E402

pytestmark = [
    pytest.mark.navsim,
    pytest.mark.skipif(not USING_NAVSIM, reason="NAVSIM v1.1 not importable (set DRIVEDPO_NAVSIM_ROOT, see README)"),
]

CKPT = "/runs/drivedpo_stage1/lightning_logs/version_0/checkpoints/epoch=29-step=2580.ckpt"


def _compose(module, name, overrides):
    from hydra import compose, initialize_config_module

    with initialize_config_module(module, version_base=None):
        return compose(name, overrides=overrides)


def test_checkpoint_paths_with_equals_need_quotes():
    from hydra.errors import OverrideParseException

    ov = ["agent=drivedpo_agent_light", "train_test_split=navtrain"]
    with pytest.raises(OverrideParseException):
        _compose(
            "navsim.planning.script.config.training", "default_training", ov + [f"agent.init_checkpoint_path={CKPT}"]
        )
    cfg = _compose(
        "navsim.planning.script.config.training", "default_training", ov + [f'agent.init_checkpoint_path="{CKPT}"']
    )
    assert cfg.agent.init_checkpoint_path == CKPT and cfg.agent.loss == "distill"


def test_navsim_training_config_builds_a_navsim_agent(tmp_path):
    from hydra.utils import instantiate
    from navsim.agents.abstract_agent import AbstractAgent

    cfg = _compose(
        "navsim.planning.script.config.training",
        "default_training",
        [
            "agent=drivedpo_agent_light",
            "train_test_split=navtrain",
            "agent.loss=dpo",
            f"agent.pdms_cache_path={tmp_path}",
        ],
    )
    agent = instantiate(cfg.agent)
    assert isinstance(agent, AbstractAgent) and agent.loss_name == "dpo"
    assert (agent.output_sampling.num_poses, agent.output_sampling.interval_length) == (8, 0.5)
    assert type(agent.output_sampling).__module__ == "nuplan.planning.simulation.trajectory.trajectory_sampling"


@pytest.mark.parametrize(
    "name", ["default_run_pdm_score", "default_run_create_submission_pickle"], ids=["pdm_score", "submission"]
)
def test_navsim_scoring_configs_select_the_agent(name):
    cfg = _compose(
        "navsim.planning.script.config.pdm_scoring",
        name,
        ["agent=drivedpo_agent", "train_test_split=navtest", f'agent.checkpoint_path="{CKPT}"'],
    )
    assert cfg.agent._target_ == "navsim_drivedpo.agent.DriveDPOAgent" and cfg.agent.checkpoint_path == CKPT
    assert dict(cfg.agent.trajectory_sampling) == {"time_horizon": 4, "interval_length": 0.5}
