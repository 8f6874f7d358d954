"""``PDMClosedAgent``: the privileged PDM-Closed baseline (it reads the metric scene: map, route, objects).

Not a sensor agent: NAVSIM ranks PDM-Closed as a privileged upper reference. It is a
:class:`~.protocol.MetricSceneAgent` (``input_kind = "metric_scene"``): ``compute_trajectory(agent_input,
metric_scene)`` returns the plan as a ``Trajectory`` of 40 ego-frame rear-axle poses (x, y, heading) at
0.1 .. 4.0 s; ``plan_poses(metric_scene)`` gives the same poses as an array.  NAVSIM's ``requires_scene``
is True (its submission script refuses the agent, as it should).
"""

from __future__ import annotations

from typing import Any, ClassVar, Optional

import numpy as np

from ..scenes.metric_scene import MetricScene
from ..planning.pdm_closed import PDMClosedConfig, plan_pdm_closed, to_ego_frame
from .protocol import InputKind

NUM_POSES = 40
INTERVAL_S = 0.1


class PDMClosedAgent:
    """PDM-Closed as an agent over MetricScenes (NAVSIM v1.1 metric-caching configuration by default)."""

    requires_scene = True  # NAVSIM's flag: privileged
    input_kind: ClassVar[InputKind] = "metric_scene"
    INTERVAL_S = INTERVAL_S

    def __init__(self, config: Optional[PDMClosedConfig] = None, speed_limit_mps: Optional[float] = None):
        self.config = config or PDMClosedConfig()
        self.speed_limit_mps = speed_limit_mps

    def name(self) -> str:
        return "pdm_closed"

    def initialize(self) -> None:
        """Nothing to load."""

    def get_sensor_config(self) -> Any:
        from ..common.dataclasses import SensorConfig

        return SensorConfig.build_no_sensors()

    def plan(self, scene: MetricScene) -> np.ndarray:
        """(51, 8) global plan (see ``plan_pdm_closed``)."""
        return plan_pdm_closed(scene, self.config, speed_limit_mps=self.speed_limit_mps)

    def plan_poses(self, scene: MetricScene) -> np.ndarray:
        """(40, 3) ego-frame poses at 0.1 .. 4.0 s."""
        return to_ego_frame(self.plan(scene), scene.ego.rear_axle, NUM_POSES)

    def compute_trajectory(self, agent_input: Any, metric_scene: Optional[MetricScene] = None) -> Any:
        """The MetricSceneAgent call ``compute_trajectory(agent_input, metric_scene)``: the plan as a
        ``Trajectory`` (NAVSIM's class when importable; ``agent_input`` is not used). The poses as an array:
        :meth:`plan_poses`."""
        if not isinstance(metric_scene, MetricScene):
            raise TypeError(
                "PDMClosedAgent.compute_trajectory(agent_input, metric_scene): the MetricScene is required, got "
                f"{type(metric_scene).__name__} (the poses of a MetricScene alone: plan_poses(metric_scene))"
            )
        return self.compute_navsim_trajectory(metric_scene)

    def compute_navsim_trajectory(self, scene: MetricScene):
        """The plan of ``scene`` as a NAVSIM-shaped ``Trajectory`` (NAVSIM's class when importable)."""
        from ..common.dataclasses import Trajectory, TrajectorySampling

        return Trajectory(self.plan_poses(scene), TrajectorySampling(num_poses=NUM_POSES, interval_length=INTERVAL_S))
