"""DriveDPO as a NAVSIM v1.1 agent: feature / target builders, the agent, YAML loading, bench.

Public API::

    DriveDPOAgent(config=..., vocabulary_path=..., checkpoint_path=None, pdms_cache_path=None,
                  lr=1e-4, loss="distill" | "dpo" | "score", trajectory_sampling=None, ...)
    agent_from_yaml(path, **overrides)          the same agent from a YAML (NAVSIM's Hydra format)
    shipped_agent_yaml(name)                    path of a shipped YAML (drivedpo_agent, drivedpo_agent_light)
    CameraFeatureBuilder, LidarFeatureBuilder, StatusFeatureBuilder, build_feature_builders
    TrajectoryTargetBuilder, ScoreTargetBuilder, SCORE_KEYS
    ScoreHeads                                  per-metric heads of the score-learning baseline
    save_agent_checkpoint, read_state_dict      checkpoint helpers (weights_only=True)
    DistillationObjective, SafetyDPOObjective, ScoreLearningObjective   the objectives behind ``loss``
    policy_outputs(agent, agent_input | features) -> PolicyOutput(trajectory, probabilities, index, ...)
    SensorAgent, SceneAgent, MetricSceneAgent, input_kind_of            what counts as an agent (protocol)
    ConstantVelocityAgent, HumanAgent, PDMClosedAgent                   the baselines
"""

from ..common.lazy import lazy_exports
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the same names, for type checkers and the layer test
    from .checkpoint import read_checkpoint, read_state_dict, save_agent_checkpoint, strip_prefix
    from .config_loading import agent_from_yaml, instantiate, load_agent_yaml, shipped_agent_yaml
    from .drivedpo_agent import LOSSES, DriveDPOAgent, model_config_from
    from .features import (
        CameraFeatureBuilder,
        LidarFeatureBuilder,
        StatusFeatureBuilder,
        build_feature_builders,
        lidar_histogram,
        stitch_front_cameras,
    )
    from .score_heads import ScoreHeads
    from .targets import SCORE_KEYS, ScoreTargetBuilder, TrajectoryTargetBuilder
    from .objectives import DistillationObjective, Objective, SafetyDPOObjective, ScoreLearningObjective
    from .inference import PolicyOutput, policy_outputs, scene_features
    from .protocol import InputKind, MetricSceneAgent, SceneAgent, SensorAgent, input_kind_of
    from .baselines import ConstantVelocityAgent, HumanAgent
    from .pdm_closed_agent import PDMClosedAgent

#: public name -> module that defines it, imported on first access (:func:`__getattr__`)
_LAZY = {
    "read_checkpoint": ".checkpoint",
    "read_state_dict": ".checkpoint",
    "save_agent_checkpoint": ".checkpoint",
    "strip_prefix": ".checkpoint",
    "agent_from_yaml": ".config_loading",
    "instantiate": ".config_loading",
    "load_agent_yaml": ".config_loading",
    "shipped_agent_yaml": ".config_loading",
    "LOSSES": ".drivedpo_agent",
    "DriveDPOAgent": ".drivedpo_agent",
    "model_config_from": ".drivedpo_agent",
    "CameraFeatureBuilder": ".features",
    "LidarFeatureBuilder": ".features",
    "StatusFeatureBuilder": ".features",
    "build_feature_builders": ".features",
    "lidar_histogram": ".features",
    "stitch_front_cameras": ".features",
    "ScoreHeads": ".score_heads",
    "SCORE_KEYS": ".targets",
    "ScoreTargetBuilder": ".targets",
    "TrajectoryTargetBuilder": ".targets",
    "Objective": ".objectives",
    "DistillationObjective": ".objectives",
    "SafetyDPOObjective": ".objectives",
    "ScoreLearningObjective": ".objectives",
    "PolicyOutput": ".inference",
    "policy_outputs": ".inference",
    "scene_features": ".inference",
    "InputKind": ".protocol",
    "SensorAgent": ".protocol",
    "SceneAgent": ".protocol",
    "MetricSceneAgent": ".protocol",
    "input_kind_of": ".protocol",
    "ConstantVelocityAgent": ".baselines",
    "HumanAgent": ".baselines",
    "PDMClosedAgent": ".pdm_closed_agent",
}


__all__ = [
    "LOSSES",
    "SCORE_KEYS",
    "CameraFeatureBuilder",
    "DriveDPOAgent",
    "LidarFeatureBuilder",
    "ScoreHeads",
    "ScoreTargetBuilder",
    "StatusFeatureBuilder",
    "TrajectoryTargetBuilder",
    "agent_from_yaml",
    "build_feature_builders",
    "instantiate",
    "lidar_histogram",
    "load_agent_yaml",
    "shipped_agent_yaml",
    "model_config_from",
    "read_checkpoint",
    "read_state_dict",
    "save_agent_checkpoint",
    "stitch_front_cameras",
    "strip_prefix",
    "Objective",
    "DistillationObjective",
    "SafetyDPOObjective",
    "ScoreLearningObjective",
    "PolicyOutput",
    "policy_outputs",
    "scene_features",
    "InputKind",
    "SensorAgent",
    "SceneAgent",
    "MetricSceneAgent",
    "input_kind_of",
    "ConstantVelocityAgent",
    "HumanAgent",
    "PDMClosedAgent",
]


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())  # PEP 562 (common/lazy.py)
