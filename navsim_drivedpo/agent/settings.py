"""The constructor arguments of :class:`~.drivedpo_agent.DriveDPOAgent`, grouped and validated.

The YAML keys of ``agent_configs/drivedpo_agent*.yaml`` stay flat (NAVSIM's Hydra ``instantiate``
passes them as keyword arguments); :meth:`AgentSettings.from_arguments` groups them:

================ =========================================================================================
group            YAML keys
================ =========================================================================================
``model``        ``config`` (a DriveDPOModelConfig, a dict with optional ``preset``, or a preset name)
``vocabulary``   ``vocabulary_path``, ``vocabulary`` (an array instead), ``use_checkpoint_vocabulary``
``checkpoints``  ``checkpoint_path`` (loaded by ``initialize``), ``init_checkpoint_path`` (constructor)
``inputs``       ``missing_camera``, ``trajectory_sampling`` (output sampling)
``objective``    ``loss``, ``distillation``, ``safety_dpo``, ``score_learning``, ``dpo_seed``,
                 ``score_head_hidden``, ``imitation_poses``, ``pdms_cache_path``, ``score_source``
``optimizer``    ``lr``, ``weight_decay``
================ =========================================================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional, Tuple

import numpy as np
from torch import Tensor

from ..anchors.vocabulary import load_vocabulary, resolve_vocabulary_path, validate_vocabulary
from ..common.dataclasses import TrajectorySampling
from ..losses import DistillationConfig, SafetyDPOConfig, ScoreLearningConfig
from ..model import DriveDPOModelConfig
from .objectives import LOSSES, ScoreData

__all__ = [
    "AgentSettings",
    "VocabularySettings",
    "CheckpointSettings",
    "InputSettings",
    "ObjectiveSettings",
    "OptimizerSettings",
    "model_config_from",
    "sampling_from",
]

IMITATION_POSES = ("navsim", "anchors")


def model_config_from(config: Any) -> DriveDPOModelConfig:
    """A :class:`DriveDPOModelConfig` from None (paper default), a config, ``"light"`` / ``"default"``, or a
    dict of fields with an optional ``preset: light | default`` (the other keys override the preset)."""
    if config is None:
        return DriveDPOModelConfig()
    if isinstance(config, DriveDPOModelConfig):
        return config
    if isinstance(config, str):
        config = {"preset": config}
    if isinstance(config, Mapping):
        values = {k: v for k, v in dict(config).items() if k not in ("_target_", "_convert_")}
        preset = str(values.pop("preset", "default")).lower()
        known = set(DriveDPOModelConfig.__dataclass_fields__)
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"config: unknown DriveDPOModelConfig fields {unknown}")
        if preset == "light":
            return DriveDPOModelConfig.light(**values)
        if preset in ("default", "paper"):
            return DriveDPOModelConfig(**values)
        raise ValueError(f"config.preset must be 'default' or 'light', got {preset!r}")
    raise TypeError(f"config: expected a DriveDPOModelConfig, a dict or a preset name, got {type(config).__name__}")


def sampling_from(value: Any):
    """None, a ``{time_horizon, interval_length, num_poses}`` dict or a TrajectorySampling -> a sampling or None."""
    if value is None:
        return None
    if isinstance(value, Mapping):
        kw = {k: v for k, v in value.items() if k not in ("_target_", "_convert_") and v is not None}
        return TrajectorySampling(**kw)
    if hasattr(value, "num_poses") and hasattr(value, "interval_length"):
        return value
    raise TypeError(f"trajectory_sampling: expected None, a dict or a TrajectorySampling, got {type(value).__name__}")


def _mapping(value: Any, name: str) -> Dict[str, Any]:
    if value is None:
        return {}
    if isinstance(value, Mapping):
        return {k: v for k, v in value.items() if k not in ("_target_", "_convert_")}
    raise TypeError(f"{name}: expected a mapping of config fields, got {type(value).__name__}")


@dataclass(frozen=True)
class VocabularySettings:
    """``path`` (None = the shipped default or ``$DRIVEDPO_VOCABULARY``) or an in-memory ``array``;
    ``adopt_from_checkpoint``: a loaded checkpoint's other vocabulary replaces the configured one."""

    path: Optional[str] = None
    array: Any = None
    adopt_from_checkpoint: bool = False

    def load(self) -> Tuple[np.ndarray, Optional[str]]:
        """``(validated (N, T, 3) float64 vocabulary, resolved path or None)``."""
        if self.array is not None:
            a = self.array.detach().cpu().numpy() if isinstance(self.array, Tensor) else self.array
            return validate_vocabulary(a), None
        path = resolve_vocabulary_path(self.path)
        return load_vocabulary(path), path


@dataclass(frozen=True)
class CheckpointSettings:
    """``path``: loaded by ``initialize()`` (scoring / submission); ``init_path``: loaded by the constructor
    (training start; the DPO reference is a copy of the loaded policy)."""

    path: Optional[str] = None
    init_path: Optional[str] = None


@dataclass(frozen=True)
class InputSettings:
    """``missing_camera``: ``zeros`` | ``omit`` | ``error``; ``trajectory_sampling``: output sampling (None = the
    anchors')."""

    missing_camera: str = "zeros"
    trajectory_sampling: Any = None


@dataclass(frozen=True)
class ObjectiveSettings:
    """What :func:`~.objectives.build_objective` needs."""

    loss: str = "distill"
    distillation: DistillationConfig = field(default_factory=DistillationConfig)
    safety_dpo: SafetyDPOConfig = field(default_factory=SafetyDPOConfig)
    score_learning: ScoreLearningConfig = field(default_factory=ScoreLearningConfig)
    dpo_seed: Optional[int] = 0
    score_head_hidden: int = 64
    imitation_poses: str = "navsim"
    scores: ScoreData = field(default_factory=ScoreData)

    def __post_init__(self) -> None:
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.imitation_poses not in IMITATION_POSES:
            raise ValueError(f"imitation_poses must be 'navsim' or 'anchors', got {self.imitation_poses!r}")


@dataclass(frozen=True)
class OptimizerSettings:
    """AdamW learning rate and weight decay."""

    lr: float = 1e-4
    weight_decay: float = 0.0


@dataclass(frozen=True)
class AgentSettings:
    """All constructor arguments of the agent, grouped (see the module docstring)."""

    model: DriveDPOModelConfig
    vocabulary: VocabularySettings
    checkpoints: CheckpointSettings
    inputs: InputSettings
    objective: ObjectiveSettings
    optimizer: OptimizerSettings

    @classmethod
    def from_arguments(
        cls,
        *,
        config: Any = None,
        vocabulary_path: Optional[str] = None,
        checkpoint_path: Optional[str] = None,
        pdms_cache_path: Optional[str] = None,
        lr: float = 1e-4,
        loss: str = "distill",
        trajectory_sampling: Any = None,
        weight_decay: float = 0.0,
        distillation: Optional[Mapping[str, Any]] = None,
        safety_dpo: Optional[Mapping[str, Any]] = None,
        score_learning: Optional[Mapping[str, Any]] = None,
        score_head_hidden: int = 64,
        dpo_seed: Optional[int] = 0,
        init_checkpoint_path: Optional[str] = None,
        use_checkpoint_vocabulary: bool = False,
        missing_camera: str = "zeros",
        imitation_poses: str = "navsim",
        score_source: Any = None,
        vocabulary: Any = None,
    ) -> "AgentSettings":
        """Group and validate the flat YAML keys (the agent constructor's keyword arguments)."""
        for name, ckpt in (("checkpoint_path", checkpoint_path), ("init_checkpoint_path", init_checkpoint_path)):
            if ckpt is not None and (not isinstance(ckpt, str) or not ckpt.strip()):
                raise ValueError(
                    f"{name}: {ckpt!r} is not a checkpoint path (null = no weights; an empty path would silently "
                    "start from random weights)"
                )
        distill = DistillationConfig(**_mapping(distillation, "distillation"))
        dpo_kw = _mapping(safety_dpo, "safety_dpo")
        dpo_kw.setdefault("distillation", distill)  # the DPO's distillation term defaults to the distillation block
        return cls(
            model=model_config_from(config),
            vocabulary=VocabularySettings(vocabulary_path, vocabulary, bool(use_checkpoint_vocabulary)),
            checkpoints=CheckpointSettings(checkpoint_path, init_checkpoint_path),
            inputs=InputSettings(missing_camera, sampling_from(trajectory_sampling)),
            objective=ObjectiveSettings(
                loss=loss,
                distillation=distill,
                safety_dpo=SafetyDPOConfig(**dpo_kw),
                score_learning=ScoreLearningConfig(**_mapping(score_learning, "score_learning")),
                dpo_seed=dpo_seed,
                score_head_hidden=int(score_head_hidden),
                imitation_poses=imitation_poses,
                scores=ScoreData(pdms_cache_path, score_source),
            ),
            optimizer=OptimizerSettings(float(lr), float(weight_decay)),
        )
