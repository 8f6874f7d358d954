"""NAVSIM base classes when NAVSIM v1.1 is importable, local stand-ins with the same methods otherwise.

Follows :mod:`navsim_drivedpo.common.dataclasses`: NAVSIM is used only when its dataclasses were
imported (``USING_NAVSIM``; ``DRIVEDPO_NO_NAVSIM=1`` forces the stand-ins). NAVSIM being absent falls
back silently; an installed NAVSIM whose agent / builder modules fail to import raises ``NavsimImportError``.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any, Dict, List

from torch import Tensor, nn

from ..common.dataclasses import USING_NAVSIM, navsim_import_failed, navsim_not_installed

__all__ = [
    "AbstractFeatureBuilder",
    "AbstractTargetBuilder",
    "AbstractAgent",
    "USING_NAVSIM_AGENT",
    "lightning_callback_base",
]


class _AbstractFeatureBuilder:
    """NAVSIM v1.1 ``AbstractFeatureBuilder``: features from an AgentInput (no ground truth)."""

    def __init__(self) -> None:
        pass

    @abstractmethod
    def get_unique_name(self) -> str:
        """Unique name of the created feature (the dataset-cache file name)."""

    @abstractmethod
    def compute_features(self, agent_input) -> Dict[str, Tensor]:
        """Per-sample, unbatched tensors."""


class _AbstractTargetBuilder:
    """NAVSIM v1.1 ``AbstractTargetBuilder``: targets from a full Scene."""

    def __init__(self) -> None:
        pass

    @abstractmethod
    def get_unique_name(self) -> str:
        """Unique name of the created target (the dataset-cache file name)."""

    @abstractmethod
    def compute_targets(self, scene) -> Dict[str, Tensor]:
        """Per-sample, unbatched tensors."""


class _AbstractAgent(nn.Module):
    """Stand-in for NAVSIM v1.1 ``navsim.agents.abstract_agent.AbstractAgent`` (same methods)."""

    def __init__(self, requires_scene: bool = False):
        super().__init__()
        self.requires_scene = requires_scene

    def name(self) -> str:  # pragma: no cover - overridden
        raise NotImplementedError

    def get_sensor_config(self):  # pragma: no cover - overridden
        raise NotImplementedError

    def initialize(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def forward(self, features: Dict[str, Tensor]) -> Dict[str, Tensor]:  # pragma: no cover - overridden
        raise NotImplementedError

    def get_feature_builders(self) -> List:  # pragma: no cover - overridden
        raise NotImplementedError("No feature builders. Agent does not support training.")

    def get_target_builders(self) -> List:  # pragma: no cover - overridden
        raise NotImplementedError("No target builders. Agent does not support training.")

    def compute_trajectory(self, agent_input):  # pragma: no cover - overridden
        raise NotImplementedError

    def compute_loss(self, features, targets, predictions) -> Tensor:  # pragma: no cover - overridden
        raise NotImplementedError("No loss. Agent does not support training.")

    def get_optimizers(self):  # pragma: no cover - overridden
        raise NotImplementedError("No optimizers. Agent does not support training.")

    def get_training_callbacks(self) -> List:
        return []


AbstractFeatureBuilder = _AbstractFeatureBuilder
AbstractTargetBuilder = _AbstractTargetBuilder
AbstractAgent = _AbstractAgent
USING_NAVSIM_AGENT = False

if USING_NAVSIM:  # NAVSIM's dataclasses imported, so NAVSIM is installed: a failure here is a broken install
    try:
        from navsim.planning.training.abstract_feature_target_builder import (  # type: ignore
            AbstractFeatureBuilder as _NFB,
            AbstractTargetBuilder as _NTB,
        )

        AbstractFeatureBuilder, AbstractTargetBuilder = _NFB, _NTB
    except Exception as e:
        if not navsim_not_installed(e):
            raise navsim_import_failed("navsim.planning.training.abstract_feature_target_builder", e) from e
    try:
        from navsim.agents.abstract_agent import AbstractAgent as _NA  # type: ignore

        AbstractAgent = _NA
        USING_NAVSIM_AGENT = True
    except Exception as e:
        if not navsim_not_installed(e):
            raise navsim_import_failed("navsim.agents.abstract_agent", e) from e


def init_abstract_agent(agent: Any, trajectory_sampling: Any = None, requires_scene: bool = False) -> None:
    """Call the ``AbstractAgent`` constructor of whichever NAVSIM is installed.

    NAVSIM v1.1's takes ``requires_scene`` only; NAVSIM v2's (tags v2.0 … v2.2) also requires
    ``trajectory_sampling`` (kept as ``_trajectory_sampling``, the sampling of the agent's output): it is passed
    when the installed constructor has that parameter (default: 8 poses at 0.5 s, NAVSIM's; agents set the real
    one with :func:`set_output_sampling` once they know it)."""
    import inspect

    base = AbstractAgent.__init__
    try:
        params = inspect.signature(base).parameters
    except (TypeError, ValueError):  # pragma: no cover - C-level __init__
        params = {}
    if "trajectory_sampling" in params:
        if trajectory_sampling is None:
            from ..common.dataclasses import TrajectorySampling

            trajectory_sampling = TrajectorySampling(num_poses=8, interval_length=0.5)
        base(agent, trajectory_sampling=trajectory_sampling, requires_scene=requires_scene)
    else:
        base(agent, requires_scene=requires_scene)


def set_output_sampling(agent: Any, trajectory_sampling: Any) -> None:
    """Record the agent's output sampling where NAVSIM v2's ``AbstractAgent`` keeps it (harmless for v1.1)."""
    agent._trajectory_sampling = trajectory_sampling


def lightning_callback_base():
    """``pytorch_lightning.Callback`` (or ``lightning.pytorch.Callback``), or None when neither imports."""
    for mod in ("pytorch_lightning", "lightning.pytorch"):
        try:
            m = __import__(mod, fromlist=["Callback"])
            return m.Callback
        except Exception:
            continue
    return None
