"""Build a NAVSIM v2.2 ``MetricCache`` from a pdm-scene/1 JSON scene with an optional ``navsim_v2`` block.

Reference tooling only: imports the *real* NAVSIM v2.2 / nuPlan from checkouts given at run time and is never
imported by the ``navsim_drivedpo`` package. It reuses the v1.1 builders of ``../navsim_from_json.py`` (ego
state, reference trajectory, drivable-area map, centerline, the JSON -> ``DetectionsTracks`` stand-in) and adds
what v2.2's metric cache holds beyond v1.1, each through NAVSIM's own code where NAVSIM has it:

* ``observation``: ``MetricCacheProcessor._interpolate_gt_observation`` (v2.2: returns 41 ``DetectionsTracks``
  over the 4 s proposal horizon), ``MetricCacheProcessor._interpolate_traffic_light_status`` on a stand-in
  scenario with NAVSIM's ``database_interval`` 0.5 s whose ``get_traffic_light_status_at_iteration(i)`` yields
  ``TrafficLightStatusData(RED, id, t)`` for the ids listed red at JSON step 5 i, and
  ``MetricCacheProcessor._build_pdm_observation`` with a route-lane dictionary of the JSON's route lanes;
* ``past_human_trajectory``: ``InterpolatedTrajectory`` of EgoStates built like
  ``navsim_scenario_utils.ego_status_to_ego_state`` (float32 velocity / acceleration, float64 with
  ``ego_status_dtype``, steering 0) from ``navsim_v2.ego_history``, the current frame appended from ``ego`` when the
  history leaves it out (None when the block has no history: NAVSIM then leaves HC at 1);
* ``human_trajectory``: ``Trajectory(poses, TrajectorySampling(time_horizon=4, interval_length=0.5))`` from
  ``navsim_v2.human_trajectory``; ``scene_type`` ORIGINAL / SYNTHETIC from ``navsim_v2.scene_type``.
"""

from __future__ import annotations

import os
import sys
from typing import Any, Dict, List

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import navsim_from_json as nfj  # noqa: E402

setup_reference_paths = nfj.setup_reference_paths
file_sha256 = nfj.file_sha256
load_scene = nfj.load_scene


class _ProcessorAttrsV2:
    """The attributes of v2.2's ``MetricCacheProcessor`` its helper methods read (set as in its ``__init__``)."""

    def __init__(self, map_radius: float = 100):
        from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

        self._proposal_sampling = TrajectorySampling(num_poses=40, interval_length=0.1)
        self._map_radius = map_radius


class _TrafficLightScenario:
    """Stand-in scenario for ``_interpolate_traffic_light_status``: NAVSIM's 2 Hz frames (database_interval
    0.5 s); iteration i = the JSON red list at 10 Hz step 5 i."""

    def __init__(self, scene: Dict[str, Any]):
        tl = scene.get("traffic_lights") or {}
        self._red = tl.get("red_lane_connector_ids") or []
        self._time_us = int(scene["ego"]["time_us"])

    @property
    def database_interval(self) -> float:
        return 0.5

    def get_traffic_light_status_at_iteration(self, iteration: int):
        from nuplan.common.actor_state.state_representation import TimePoint
        from nuplan.common.maps.maps_datatypes import TrafficLightStatusData, TrafficLightStatusType

        k = 5 * int(iteration)
        ids = self._red[k] if k < len(self._red) else []
        for lane_connector_id in ids:
            yield TrafficLightStatusData(
                TrafficLightStatusType.RED, str(lane_connector_id), TimePoint(self._time_us + 500000 * int(iteration))
            )


def route_lane_dict(scene: Dict[str, Any]):
    """``MetricCacheProcessor._load_route_dicts``'s lane dictionary: the route roadblocks' interior lanes (here
    the JSON's ``route.lane_ids``, looked up among its LANE / LANE_CONNECTOR polygons, not radius-filtered)."""
    from shapely.geometry import Polygon

    lanes = {}
    for entry in scene["map"]["polygons"]:
        if str(entry["layer"]).upper() in ("LANE", "LANE_CONNECTOR"):
            lanes.setdefault(str(entry["token"]), entry)
    out = {}
    for lane_id in scene["route"]["lane_ids"]:
        e = lanes.get(str(lane_id))
        if e is not None:
            out[str(lane_id)] = nfj._MapObject(str(lane_id), Polygon(e["exterior"], holes=e.get("holes") or None))
    return out


def build_observation_v2(scene: Dict[str, Any]):
    from navsim.planning.metric_caching.metric_cache_processor import MetricCacheProcessor

    attrs = _ProcessorAttrsV2(float(scene["map"].get("radius", 100.0)))
    tracks = MetricCacheProcessor._interpolate_gt_observation(attrs, nfj._JsonScenario(scene))
    tl = MetricCacheProcessor._interpolate_traffic_light_status(attrs, _TrafficLightScenario(scene))
    obs = MetricCacheProcessor._build_pdm_observation(attrs, tracks, tl, route_lane_dict(scene))
    return obs, tracks


def build_past_trajectory(scene: Dict[str, Any], vehicle_parameters):
    from nuplan.common.actor_state.ego_state import EgoState
    from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D, TimePoint
    from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory

    rows = list(((scene.get("navsim_v2") or {}).get("ego_history") or {}).get("states") or [])
    ego = scene["ego"]
    if rows and int(rows[-1][0]) < int(ego["time_us"]):  # past frames only: NAVSIM's past trajectory ends with now
        ra, v, a = ego["rear_axle"], ego["velocity"], ego["acceleration"]
        rows.append([int(ego["time_us"]), ra["x"], ra["y"], ra["heading"], v["x"], v["y"], a["x"], a["y"]])
    if len(rows) < 2:
        return None
    dt = nfj.ego_status_dtype(scene)
    states = []
    for r in rows:
        vel = np.array(r[4:6], dtype=dt)
        acc = np.array(r[6:8], dtype=dt)
        states.append(
            EgoState.build_from_rear_axle(
                StateSE2(float(r[1]), float(r[2]), float(r[3])),
                tire_steering_angle=0.0,
                vehicle_parameters=vehicle_parameters,
                time_point=TimePoint(int(r[0])),
                rear_axle_velocity_2d=StateVector2D(*vel),
                rear_axle_acceleration_2d=StateVector2D(*acc),
            )
        )
    return InterpolatedTrajectory(states)


def build_human_trajectory(scene: Dict[str, Any]):
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
    from navsim.common.dataclasses import Trajectory

    hum = (scene.get("navsim_v2") or {}).get("human_trajectory")
    if hum is None:
        return None
    poses = np.asarray(hum["poses"], dtype=np.float64)
    return Trajectory(poses=poses, trajectory_sampling=TrajectorySampling(time_horizon=4, interval_length=0.5))


def is_synthetic(scene: Dict[str, Any]) -> bool:
    """``navsim_v2.scene_type``; when absent, synthetic exactly when the block has no human trajectory (as the
    package's importer, scenes/v2_block.py: NAVSIM's metric caches hold one on every original frame)."""
    block = scene.get("navsim_v2") or {}
    default = "original" if block.get("human_trajectory") is not None else "synthetic"
    return block.get("scene_type", default) == "synthetic"


def build_metric_cache_v2(scene_or_path):
    """A real NAVSIM v2.2 ``MetricCache`` for a pdm-scene/1 scene (+ optional navsim_v2 block)."""
    from nuplan.common.actor_state.state_representation import TimePoint
    from navsim.common.enums import SceneFrameType
    from navsim.planning.metric_caching.metric_cache import MapParameters, MetricCache

    scene, path = nfj.scene_and_path(scene_or_path)
    vp = nfj.vehicle_parameters_from_json(scene)
    ego_state = nfj.build_ego_state(scene, vp)
    observation, tracks = build_observation_v2(scene)
    synthetic = is_synthetic(scene)
    return MetricCache(
        file_path=path,
        log_name=str(scene.get("log_name", scene.get("name", "log"))),
        timepoint=TimePoint(int(scene["ego"]["time_us"])),
        scene_type=SceneFrameType.SYNTHETIC if synthetic else SceneFrameType.ORIGINAL,
        trajectory=nfj.build_reference_trajectory(scene, ego_state, vp),
        human_trajectory=None if synthetic else build_human_trajectory(scene),
        past_human_trajectory=build_past_trajectory(scene, vp),
        ego_state=ego_state,
        observation=observation,
        centerline=nfj.build_centerline(scene),
        route_lane_ids=[str(t) for t in scene["route"]["lane_ids"]],
        drivable_area_map=nfj.build_drivable_area_map(scene, ego_state),
        past_detections_tracks=[],
        current_tracked_objects=[tracks[0]],
        future_tracked_objects=tracks[1:],
        map_parameters=MapParameters(map_root="", map_version="", map_name="json"),
    )


def previous_frame(scene: Dict[str, Any]):
    """(time_us, (41, 11) simulated states) of the JSON's previous frame, or None."""
    prev = (scene.get("navsim_v2") or {}).get("previous_frame")
    if prev is None:
        return None
    return int(prev["time_us"]), np.asarray(prev["simulated_states"], dtype=np.float64)


__all__: List[str] = [
    "setup_reference_paths",
    "file_sha256",
    "load_scene",
    "build_metric_cache_v2",
    "previous_frame",
    "is_synthetic",
]
