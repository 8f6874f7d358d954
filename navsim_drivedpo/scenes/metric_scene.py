"""The scoring world ("metric scene"): everything NAVSIM v1.1's PDM score reads from a metric cache.

All coordinates are GLOBAL (metres, radians) unless a field says otherwise; float64 throughout, because
UTM coordinates (1e5..1e6 m) do not survive float32. Times are integer microseconds. The 10 Hz
observation grid has ``NUM_OBS_STEPS = 51`` steps at t = 0.0, 0.1, ..., 5.0 s after ``ego.time_us``.
See docs/scene_model.md for the field table, and docs/pdms.md §2, §6, §7 for the NAVSIM semantics.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

import numpy as np

NUM_OBS_STEPS = 51  # 10 Hz observation, 0..5.0 s
OBS_INTERVAL_S = 0.1

# Map layers kept in the drivable-area map, in NAVSIM's PDMDrivableMap order of insertion.
MAP_LAYERS = ("ROADBLOCK", "LANE", "LANE_CONNECTOR", "INTERSECTION", "CARPARK_AREA")
DRIVABLE_LAYERS = ("ROADBLOCK", "INTERSECTION", "CARPARK_AREA")  # DRIVABLE_AREA never occurs in v1.1 caches
LANE_LAYERS = ("LANE", "LANE_CONNECTOR")

AGENT_TYPES = ("VEHICLE", "PEDESTRIAN", "BICYCLE")  # nuPlan Agent types (box + velocity)
STATIC_TYPES = ("TRAFFIC_CONE", "BARRIER", "CZONE_SIGN", "GENERIC_OBJECT")
OBJECT_TYPES = AGENT_TYPES + STATIC_TYPES
# NC penalty 0.0 for these types (nuPlan AGENT_TYPES incl. EGO), 0.5 otherwise.
ZERO_PENALTY_TYPES = ("VEHICLE", "PEDESTRIAN", "BICYCLE", "EGO")

REFERENCE_COLUMNS = ("x", "y", "heading", "vx", "vy", "ax", "ay", "tire_steering_angle")


@dataclass
class EgoState:
    """Initial ego state at the current frame (nuPlan ``EgoState.build_from_rear_axle``, Pacifica).

    time_us: frame timestamp [us].
    rear_axle: (3,) global rear-axle pose (x [m], y [m], heading [rad]).
    velocity: (2,) rear-axle velocity in the EGO frame [m/s]; NAVSIM stores it as float32 (values are
        float32-representable; kept here as float64 holding those values).
    acceleration: (2,) rear-axle acceleration in the EGO frame [m/s^2], float32-representable.
    """

    time_us: int
    rear_axle: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


@dataclass
class MapPolygons:
    """The drivable-area map: polygons in NAVSIM ``PDMDrivableMap`` order (roadblocks, lanes, lane
    connectors, intersections, car parks), already restricted to the square of half-side ``radius``
    around the ego centre.

    tokens: (P,) map-object ids. layers: (P,) one of MAP_LAYERS. roadblock_ids: (P,) the parent
    roadblock / roadblock-connector id of a lane / lane connector ('' otherwise).
    exteriors: list of P arrays (K_i, 2), global exterior rings (not closed: first != last point).
    """

    tokens: List[str]
    layers: List[str]
    roadblock_ids: List[str]
    exteriors: List[np.ndarray]

    def __len__(self) -> int:
        return len(self.tokens)

    def indices(self, layers) -> np.ndarray:
        layers = set(layers)
        return np.array([i for i, l in enumerate(self.layers) if l in layers], dtype=np.int64)


@dataclass
class TrackedObjects:
    """Ground-truth tracks on the 10 Hz observation grid (51 steps, 0..5 s), as NAVSIM's PDMObservation.

    tokens: (O,) track tokens, in NAVSIM's first-seen order. types: (O,) one of OBJECT_TYPES.
    present: (O, 51) bool, whether the track is in ``observation[t]``.
    poses: (O, 51, 3) global box-CENTER pose (x, y, heading); undefined (0) where not present.
    velocities: (O, 51, 2) global velocity [m/s] (0 for static types); 0 where not present.
    sizes: (O, 3) length, width, height [m] from the track's first appearance.
    """

    tokens: List[str]
    types: List[str]
    present: np.ndarray
    poses: np.ndarray
    velocities: np.ndarray
    sizes: np.ndarray

    def __len__(self) -> int:
        return len(self.tokens)

    @property
    def is_agent(self) -> np.ndarray:
        """(O,) True for nuPlan ``Agent`` types (VEHICLE, PEDESTRIAN, BICYCLE)."""
        return np.array([t in AGENT_TYPES for t in self.types], dtype=bool)

    def first_step(self) -> np.ndarray:
        """(O,) first 10 Hz step at which each track is present (NAVSIM ``unique_objects``)."""
        return np.argmax(self.present, axis=1)

    @staticmethod
    def empty() -> "TrackedObjects":
        return TrackedObjects(
            [],
            [],
            np.zeros((0, NUM_OBS_STEPS), bool),
            np.zeros((0, NUM_OBS_STEPS, 3)),
            np.zeros((0, NUM_OBS_STEPS, 2)),
            np.zeros((0, 3)),
        )


@dataclass
class MetricScene:
    """Everything the PDM scorer needs for one scene (one NAVSIM metric-cache entry).

    token: current-frame token. log_name: log (or synthetic family/seed) name.
    ego: initial EgoState. map: drivable-area MapPolygons. map_radius: [m] square half-side.
    route_lane_ids: ids of lanes and lane connectors of the on-route roadblocks.
    route_roadblock_ids: the route roadblocks (informational).
    centerline: (M, 3) global PDM-Closed centerline poses (x, y, heading), M >= 2.
    objects: TrackedObjects on the 10 Hz grid.
    red_light_lane_connectors: 51 lists of lane-connector ids that are red at each 10 Hz step (shapes the
        PDM-Closed reference only; v1.1 scoring ignores them).
    reference: (R, 8) PDM-Closed reference states at 10 Hz from ego.time_us, columns REFERENCE_COLUMNS,
        global; R >= 41 (NAVSIM stores 51). reference_origin: "pdm_closed", "expert" or "navsim".
    human_trajectory: (8, 3) human future rear-axle poses at 0.5 s .. 4.0 s in the EGO frame.
    family: scenario family name ('' for imported scenes). extra: free-form JSON metadata.
    v2: optional NAVSIM v2 block (:class:`.v2_block.V2Block`: ego history, human trajectory, previous
        frame) for the extended PDM score; None for v1.1-only scenes.
    """

    token: str
    log_name: str
    ego: EgoState
    map: MapPolygons
    route_lane_ids: List[str]
    route_roadblock_ids: List[str]
    centerline: np.ndarray
    objects: TrackedObjects
    red_light_lane_connectors: List[List[str]]
    reference: np.ndarray
    reference_origin: str
    human_trajectory: np.ndarray
    map_radius: float = 100.0
    family: str = ""
    extra: Dict = field(default_factory=dict)
    v2: Optional[Any] = None
