"""Build NAVSIM v1.1 metric-cache objects from a ``pdm-scene/1`` JSON scene.

Reference tooling only: it imports the *real* NAVSIM v1.1 / nuPlan code from checkouts given at run time
(see ``setup_reference_paths``) and is never imported by the ``navsim_drivedpo`` package. Nothing of NAVSIM
or nuPlan is copied here; where a NAVSIM function needs a real nuPlan scenario or map, a minimal stand-in
object is passed to the *real* function instead, and every place that re-states NAVSIM logic names the
function it mirrors.

Objects produced (exactly what ``navsim.evaluate.pdm_score.pdm_score`` consumes, as ``MetricCache``):

* ``ego_state``         ``EgoState.build_from_rear_axle`` as in ``NavSimScenario.get_ego_state_at_iteration``
                        (velocity / acceleration cast to float32 like ``Scene._build_ego_status``).
* ``trajectory``        ``InterpolatedTrajectory`` of ``state_array_to_ego_states`` (NAVSIM's own helper,
                        as ``PDMGenerator.generate_trajectory`` does) at ``start_us + i * int(interval*1e6)``.
* ``observation``       ``MetricCacheProcessor._interpolate_gt_observation`` itself (the real NAVSIM method),
                        called with a stand-in scenario whose ``get_tracked_objects_at_iteration`` returns the
                        JSON frames as ``DetectionsTracks``.
* ``centerline``        ``PDMPath([StateSE2, ...])``.
* ``route_lane_ids``    ``route.lane_ids``.
* ``drivable_area_map`` ``PDMDrivableMap.from_simulation`` itself (the real NAVSIM classmethod), called with a
                        stand-in map API that mirrors ``NuPlanMap.get_proximal_map_objects``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

SCENE_FORMAT = "pdm-scene/1"


def setup_reference_paths(navsim_root: Optional[str], nuplan_root: Optional[str]) -> None:
    """Put the NAVSIM and nuPlan checkouts (folders holding ``navsim/`` and ``nuplan/``) on ``sys.path``."""
    for root, pkg in ((navsim_root, "navsim"), (nuplan_root, "nuplan")):
        if root is None:
            continue
        root = os.path.abspath(root)
        if not os.path.isdir(os.path.join(root, pkg)):
            raise FileNotFoundError(f"{root} does not contain a '{pkg}/' package folder")
        if root not in sys.path:
            sys.path.insert(0, root)
    # shapely >= 2.1 deprecates shapely.vectorized.contains, which PDMDrivableMap uses (harmless).
    warnings.filterwarnings("ignore", message=".*shapely.vectorized.*")
    warnings.filterwarnings("ignore", category=DeprecationWarning, module="shapely")


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_scene(path: str | os.PathLike) -> Dict[str, Any]:
    with open(path, "r") as f:
        scene = json.load(f)
    if scene.get("format") != SCENE_FORMAT:
        raise ValueError(f"{path}: format is {scene.get('format')!r}, expected {SCENE_FORMAT!r}")
    return scene


# ----------------------------------------------------------------------------------------------------------
# vehicle / ego
# ----------------------------------------------------------------------------------------------------------


def vehicle_parameters_from_json(scene: Dict[str, Any]):
    from nuplan.common.actor_state.vehicle_parameters import VehicleParameters, get_pacifica_parameters

    pacifica = get_pacifica_parameters()
    veh = scene.get("vehicle")
    if veh is None:
        return pacifica
    fields = ["width", "front_length", "rear_length", "wheel_base", "cog_position_from_rear_axle", "height"]
    same = all(math.isclose(float(veh[k]), float(getattr(pacifica, k)), rel_tol=0, abs_tol=1e-12) for k in fields)
    if same:
        return pacifica  # bit-identical to NAVSIM (width = 1.1485 * 2.0)
    warnings.warn(f"scene {scene.get('name')}: vehicle differs from get_pacifica_parameters(); using JSON values")
    return VehicleParameters(
        width=float(veh["width"]),
        front_length=float(veh["front_length"]),
        rear_length=float(veh["rear_length"]),
        cog_position_from_rear_axle=float(veh["cog_position_from_rear_axle"]),
        wheel_base=float(veh["wheel_base"]),
        vehicle_name=str(veh.get("vehicle_name", "custom")),
        vehicle_type=str(veh.get("vehicle_type", "custom")),
        height=float(veh["height"]) if veh.get("height") is not None else None,
    )


def ego_status_dtype(scene: Dict[str, Any]):
    """The ``EgoStatus`` velocity / acceleration dtype of the scene: float32 as ``Scene._build_ego_status`` stores a log
    frame's, float64 where the ``navsim_v2`` block says ``ego_status_dtype: "float64"`` (an ``EgoStatus`` NAVSIM
    unpickles as it was stored, ``Scene.load_from_disk``)."""
    block = scene.get("navsim_v2") or {}
    return np.float64 if block.get("ego_status_dtype") == "float64" else np.float32


def build_ego_state(scene: Dict[str, Any], vehicle_parameters=None):
    """Mirrors ``NavSimScenario.get_ego_state_at_iteration`` + ``Scene._build_ego_status``:
    pose float64, velocity/acceleration stored as float32 (``EgoStatus``; float64 with ``ego_status_dtype``),
    steering 0 (NAVSIM always uses 0). Optional JSON angular fields are passed when non-zero (NAVSIM itself never
    sets them)."""
    from nuplan.common.actor_state.ego_state import EgoState
    from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D, TimePoint

    if vehicle_parameters is None:
        vehicle_parameters = vehicle_parameters_from_json(scene)
    ego = scene["ego"]
    ra = ego["rear_axle"]
    ego_pose = np.array([ra["x"], ra["y"], ra["heading"]], dtype=np.float64)
    dt = ego_status_dtype(scene)
    ego_velocity = np.array([ego["velocity"]["x"], ego["velocity"]["y"]], dtype=dt)
    ego_acceleration = np.array([ego["acceleration"]["x"], ego["acceleration"]["y"]], dtype=dt)
    kwargs = {}
    for key, arg in (
        ("angular_velocity", "angular_vel"),
        ("angular_acceleration", "angular_accel"),
        ("tire_steering_rate", "tire_steering_rate"),
    ):
        value = float(ego.get(key, 0.0) or 0.0)
        if value != 0.0:
            kwargs[arg] = value
    return EgoState.build_from_rear_axle(
        StateSE2(*ego_pose),
        tire_steering_angle=float(ego.get("tire_steering_angle", 0.0) or 0.0),
        vehicle_parameters=vehicle_parameters,
        time_point=TimePoint(int(ego["time_us"])),
        rear_axle_velocity_2d=StateVector2D(*ego_velocity),
        rear_axle_acceleration_2d=StateVector2D(*ego_acceleration),
        **kwargs,
    )


# ----------------------------------------------------------------------------------------------------------
# reference trajectory
# ----------------------------------------------------------------------------------------------------------


def build_reference_trajectory(scene: Dict[str, Any], ego_state, vehicle_parameters):
    """PDM-Closed's output as NAVSIM caches it: ``PDMGenerator.generate_trajectory`` turns an (N, 11) state
    array into EgoStates with ``state_array_to_ego_states`` at time points ``start + i * TimePoint(int(dt*1e6))``
    (``PDMGenerator._initialize_time_points``) and wraps them in ``InterpolatedTrajectory``."""
    from nuplan.common.actor_state.state_representation import TimePoint
    from nuplan.planning.simulation.trajectory.interpolated_trajectory import InterpolatedTrajectory
    from navsim.planning.simulation.planner.pdm_planner.utils.pdm_array_representation import state_array_to_ego_states
    from navsim.planning.simulation.planner.pdm_planner.utils.pdm_enums import StateIndex

    ref = scene["reference_trajectory"]
    columns = ref.get("columns", ["x", "y", "heading", "vx", "vy", "ax", "ay", "tire_steering_angle"])
    rows = np.asarray(ref["states"], dtype=np.float64)
    if rows.ndim != 2 or rows.shape[0] < 41:
        raise ValueError("reference_trajectory.states must hold >= 41 states")
    col = {name: i for i, name in enumerate(columns)}
    states = np.zeros((rows.shape[0], StateIndex.size()), dtype=np.float64)
    mapping = {
        "x": StateIndex.X,
        "y": StateIndex.Y,
        "heading": StateIndex.HEADING,
        "vx": StateIndex.VELOCITY_X,
        "vy": StateIndex.VELOCITY_Y,
        "ax": StateIndex.ACCELERATION_X,
        "ay": StateIndex.ACCELERATION_Y,
        "tire_steering_angle": StateIndex.STEERING_ANGLE,
    }
    for name, idx in mapping.items():
        if name in col:
            states[:, idx] = rows[:, col[name]]
    step_us = int(float(ref.get("interval_s", 0.1)) * 1e6)
    time_points: List[TimePoint] = []
    current = TimePoint(ego_state.time_point.time_us)
    for i in range(rows.shape[0]):
        time_points.append(TimePoint(current.time_us))
        current = current + TimePoint(step_us)
    ego_states = state_array_to_ego_states(states, time_points, vehicle_parameters)
    return InterpolatedTrajectory(ego_states)


# ----------------------------------------------------------------------------------------------------------
# observation
# ----------------------------------------------------------------------------------------------------------

AGENT_TYPE_NAMES = ("VEHICLE", "PEDESTRIAN", "BICYCLE")


def _frame_to_detections(objects: Sequence[Dict[str, Any]], time_us: int):
    """Mirrors ``navsim_scenario_utils.annotations_to_detection_tracks`` for boxes that are already global:
    ``OrientedBox(StateSE2(x, y, normalize_angle(heading)), length, width, height)``; AGENT_TYPES become
    ``Agent`` with the (global) velocity, everything else ``StaticObject``; metadata
    ``SceneObjectMetadata(time_us, token=..., track_id=None, track_token=token)``."""
    from nuplan.common.actor_state.agent import Agent
    from nuplan.common.actor_state.oriented_box import OrientedBox
    from nuplan.common.actor_state.scene_object import SceneObjectMetadata
    from nuplan.common.actor_state.state_representation import StateSE2, StateVector2D
    from nuplan.common.actor_state.static_object import StaticObject
    from nuplan.common.actor_state.tracked_objects import TrackedObjects
    from nuplan.common.actor_state.tracked_objects_types import AGENT_TYPES, TrackedObjectType
    from nuplan.planning.simulation.observation.observation_type import DetectionsTracks
    from navsim.planning.scenario_builder.navsim_scenario_utils import normalize_angle

    tracks = []
    for obj in objects:
        track_type = TrackedObjectType[str(obj["type"]).upper()]
        box = OrientedBox(
            StateSE2(float(obj["x"]), float(obj["y"]), normalize_angle(float(obj["heading"]))),
            float(obj["length"]),
            float(obj["width"]),
            float(obj.get("height", 1.5)),
        )
        metadata = SceneObjectMetadata(
            int(time_us),
            token=str(obj.get("instance_token", obj["token"])),
            track_id=None,
            track_token=str(obj["token"]),
        )
        if track_type in AGENT_TYPES:
            tracks.append(
                Agent(
                    tracked_object_type=track_type,
                    oriented_box=box,
                    velocity=StateVector2D(float(obj.get("vx", 0.0)), float(obj.get("vy", 0.0))),
                    metadata=metadata,
                )
            )
        else:
            tracks.append(StaticObject(tracked_object_type=track_type, oriented_box=box, metadata=metadata))
    return DetectionsTracks(TrackedObjects(tracks))


class _JsonScenario:
    """The slice of ``AbstractScenario`` that ``MetricCacheProcessor._interpolate_gt_observation`` touches:
    ``database_interval`` and ``get_tracked_objects_at_iteration``."""

    def __init__(self, scene: Dict[str, Any]):
        tracked = scene["tracked_objects"]
        self._interval = float(tracked.get("interval_s", 0.1))
        self._frames = tracked["frames"]
        self._time_us = int(scene["ego"]["time_us"])

    @property
    def database_interval(self) -> float:
        return self._interval

    def get_tracked_objects_at_iteration(self, iteration: int, future_trajectory_sampling=None):
        iteration = int(iteration)
        if not 0 <= iteration < len(self._frames):
            raise IndexError(f"tracked_objects has {len(self._frames)} frames, iteration {iteration} requested")
        time_us = self._time_us + int(round(iteration * self._interval * 1e6))
        return _frame_to_detections(self._frames[iteration], time_us)


class _ProcessorAttrs:
    """The attributes of ``MetricCacheProcessor`` that ``_interpolate_gt_observation`` reads (set as in its
    ``__init__``); avoids building a PDMClosedPlanner."""

    def __init__(self, map_radius: float = 100):
        from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

        self._future_sampling = TrajectorySampling(num_poses=50, interval_length=0.1)
        self._proposal_sampling = TrajectorySampling(num_poses=40, interval_length=0.1)
        self._map_radius = map_radius


def build_observation(scene: Dict[str, Any]):
    """Runs NAVSIM's own ``MetricCacheProcessor._interpolate_gt_observation`` on the JSON frames."""
    from navsim.planning.metric_caching.metric_cache_processor import MetricCacheProcessor

    return MetricCacheProcessor._interpolate_gt_observation(_ProcessorAttrs(), _JsonScenario(scene))


# ----------------------------------------------------------------------------------------------------------
# drivable-area map
# ----------------------------------------------------------------------------------------------------------


class _MapObject:
    """Minimal nuPlan map object: ``id``, ``polygon`` and (for roadblocks / connectors) ``interior_edges``."""

    def __init__(self, token: str, polygon, interior_edges: Optional[List["_MapObject"]] = None):
        self.id = token
        self.polygon = polygon
        self.interior_edges = interior_edges if interior_edges is not None else []


class _JsonMapApi:
    """Stand-in for ``NuPlanMap`` providing ``get_proximal_map_objects``, mirroring
    ``NuPlanMap.get_proximal_map_objects`` / ``_get_proximity_map_object``: ``patch = box(x-r, y-r, x+r, y+r)``
    and, per layer, the objects whose geometry ``intersects`` the patch, in table (here: JSON) order.
    Interior edges mirror ``NuPlanRoadBlock.interior_edges`` / ``NuPlanRoadBlockConnector.interior_edges``:
    all lanes / lane connectors whose parent is the block, in table order, *not* filtered by the patch."""

    def __init__(self, polygons_json: Sequence[Dict[str, Any]]):
        from nuplan.common.maps.maps_datatypes import SemanticMapLayer
        from shapely.geometry import Polygon

        self._layers: Dict[Any, List[_MapObject]] = defaultdict(list)
        children: Dict[str, List[_MapObject]] = defaultdict(list)
        for entry in polygons_json:
            layer_name = str(entry["layer"]).upper()
            try:
                layer = SemanticMapLayer[layer_name]
            except KeyError:
                continue  # unknown layer names are ignored
            poly = Polygon(entry["exterior"], holes=entry.get("holes") or None)
            obj = _MapObject(str(entry["token"]), poly)
            self._layers[layer].append(obj)
            if layer in (SemanticMapLayer.LANE, SemanticMapLayer.LANE_CONNECTOR) and entry.get("roadblock_id"):
                children[str(entry["roadblock_id"])].append(obj)
        for layer in (SemanticMapLayer.ROADBLOCK, SemanticMapLayer.ROADBLOCK_CONNECTOR):
            for block in self._layers[layer]:
                block.interior_edges = list(children.get(block.id, []))

    def get_proximal_map_objects(self, point, radius: float, layers):
        import shapely.geometry as geom

        patch = geom.box(point.x - radius, point.y - radius, point.x + radius, point.y + radius)
        object_map: Dict[Any, List[_MapObject]] = defaultdict(list)
        for layer in layers:
            object_map[layer] = [obj for obj in self._layers.get(layer, []) if obj.polygon.intersects(patch)]
        return object_map


def build_drivable_area_map(scene: Dict[str, Any], ego_state):
    """Runs NAVSIM's own ``PDMDrivableMap.from_simulation`` (around ``ego_state.center``) on the JSON map."""
    from navsim.planning.simulation.planner.pdm_planner.observation.pdm_occupancy_map import PDMDrivableMap

    radius = float(scene["map"].get("radius", 100.0))
    return PDMDrivableMap.from_simulation(_JsonMapApi(scene["map"]["polygons"]), ego_state, map_radius=radius)


# ----------------------------------------------------------------------------------------------------------
# centerline + assembly
# ----------------------------------------------------------------------------------------------------------


def build_centerline(scene: Dict[str, Any]):
    from nuplan.common.actor_state.state_representation import StateSE2
    from navsim.planning.simulation.planner.pdm_planner.utils.pdm_path import PDMPath

    pts = [StateSE2(float(p[0]), float(p[1]), float(p[2])) for p in scene["centerline"]]
    if len(pts) < 2:
        raise ValueError("centerline needs >= 2 points")
    return PDMPath(pts)


def scene_and_path(scene_or_path):
    """(scene dict, path) of a pdm-scene/1 file or an already loaded scene (its path then ``<name>.json``), as the
    metric caches of v1.1 and v2 (v2/navsim_v2_from_json.py) record it."""
    if isinstance(scene_or_path, (str, os.PathLike)):
        path = Path(scene_or_path)
        return load_scene(path), path
    return scene_or_path, Path(f"{scene_or_path.get('name', 'scene')}.json")


def build_metric_cache(scene_or_path):
    """Return a real ``navsim.planning.metric_caching.metric_cache.MetricCache`` for a pdm-scene/1 scene."""
    from navsim.planning.metric_caching.metric_cache import MetricCache

    scene, path = scene_and_path(scene_or_path)
    vehicle_parameters = vehicle_parameters_from_json(scene)
    ego_state = build_ego_state(scene, vehicle_parameters)
    return MetricCache(
        file_path=path,
        trajectory=build_reference_trajectory(scene, ego_state, vehicle_parameters),
        ego_state=ego_state,
        observation=build_observation(scene),
        centerline=build_centerline(scene),
        route_lane_ids=[str(t) for t in scene["route"]["lane_ids"]],
        drivable_area_map=build_drivable_area_map(scene, ego_state),
    )


if __name__ == "__main__":  # tiny smoke entry: python navsim_from_json.py NAVSIM NUPLAN SCENE.json
    setup_reference_paths(sys.argv[1], sys.argv[2])
    mc = build_metric_cache(sys.argv[3])
    dm = mc.drivable_area_map
    print("ego rear axle", mc.ego_state.rear_axle, "t", mc.ego_state.time_point.time_us)
    print("drivable map", list(zip(dm.tokens, [t.name for t in dm.map_types])))
    print("observation unique objects", list(mc.observation.unique_objects.keys()))
    print("occupancy sizes", [len(mc.observation[i]) for i in range(51)])
