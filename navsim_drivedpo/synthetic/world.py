"""The local-frame world a scenario family builds, and the motion primitives families share.

Local frame: ego rear axle at (0, 0) with heading 0 at t = 0; metres, radians. Time grid: 10 Hz from
-1.5 s to 5.0 s (``T10``, 66 steps); NAVSIM frames are every 5th step (14 frames, 4 history + 10 future).
A family can also build its world on a longer grid (:class:`TimeGrid`, :func:`extended_grid`: -2.0 .. 9.0 s for
the two-stage frames, ``generator.generate_two_stage``); every world quantity is computed step by step forward
from the same draws, so on the steps both grids share the values are bit-identical (checked by the generator).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import shapely

from ..scenes.map_builder import RawMapObject
from .roads import RefPath

T10 = np.round(np.arange(-15, 51) * 0.1, 10)  # (66,) seconds
I0 = 15  # index of t = 0 in T10
FRAME_IDX = np.arange(0, 66, 5)  # (14,) indices of the 2 Hz frames, t = -1.5 .. 5.0 s
EGO_FRONT = 4.049  # rear axle -> front bumper [m] (Pacifica)
EGO_REAR = 1.127
EGO_HALF_W = 1.1485
EGO_D = 1.461  # rear axle -> box centre


@dataclass(frozen=True)
class TimeGrid:
    """A 10 Hz time grid: ``t`` (N,) seconds (``round(k * 0.1, 10)`` for integer k, so shared steps of two grids
    are equal floats) and ``i0``, the index of t = 0."""

    t: np.ndarray
    i0: int

    @property
    def n(self) -> int:
        return len(self.t)


#: the suite's grid (T10, -1.5 .. 5.0 s)
DEFAULT_GRID = TimeGrid(T10, I0)


def extended_grid(t_from: float = -2.0, t_to: float = 9.0) -> TimeGrid:
    """The 10 Hz grid from ``t_from`` to ``t_to`` seconds (both multiples of 0.1 s, t_from <= -1.5, t_to >= 5.0):
    the default -2.0 .. 9.0 s covers a previous frame (t = -0.5 s, history from -2.0 s) and second-stage frames
    at 4.0 s with their 5 s observation horizon (to 9.0 s)."""
    k0, k1 = int(round(t_from * 10)), int(round(t_to * 10))
    if k0 > -15 or k1 < 50:
        raise ValueError(f"extended_grid: [{t_from}, {t_to}] s must contain [-1.5, 5.0] s")
    return TimeGrid(np.round(np.arange(k0, k1 + 1) * 0.1, 10), -k0)


@dataclass
class Actor:
    """A tracked object: box-CENTER poses (66, 3) in the local frame and presence (66,)."""

    token: str
    type: str  # one of metric_scene.OBJECT_TYPES
    size: Tuple[float, float, float]  # length, width, height [m]
    poses: np.ndarray
    present: np.ndarray

    @staticmethod
    def along(token: str, type_: str, size, path: RefPath, s_center: np.ndarray, lateral=0.0) -> "Actor":
        n = len(np.asarray(s_center))
        return Actor(token, type_, tuple(size), path.pose(s_center, lateral), np.ones(n, bool))

    @staticmethod
    def static(token: str, type_: str, size, pose, n: int = len(T10)) -> "Actor":
        return Actor(token, type_, tuple(size), np.tile(np.asarray(pose, float), (n, 1)), np.ones(n, bool))


#: speed limit of a synthetic lane in its lane graph [m/s] (nuPlan's maps carry one per lane; NAVSIM's IDM agents
#: drive towards it, 10 m/s where a lane has none, which slowed down faster logged traffic). 15 m/s is PDM-Closed's
#: fallback target velocity (planning/pdm_closed.py), which plans the scene's stored reference without a map limit:
#: one limit for the reference and the reactive agents, and a NAVSIM map built from the lane graph makes NAVSIM's
#: PDM-Closed plan with the same. No synthetic vehicle is faster (<= 15 m/s).
DEFAULT_SPEED_LIMIT_MPS = 15.0


@dataclass
class LocalWorld:
    """Everything a family produces (local frame). Per-step arrays are on ``grid`` (T10 by default)."""

    family: str
    map_objects: List[RawMapObject]
    route_roadblock_ids: List[str]
    route_path: RefPath  # centreline of the route the human follows (PDM-Closed-like centreline)
    ego_poses: np.ndarray  # (N, 3) rear-axle poses on ``grid`` (66 on T10)
    actors: List[Actor]
    red_lane_connectors: Optional[List[List[str]]] = None  # per grid step; None = none red at any step
    all_lane_connectors: List[str] = field(default_factory=list)
    promises: Dict = field(default_factory=dict)  # family-specific facts the tests check
    paint: List[np.ndarray] = field(default_factory=list)  # extra white ground paint rings (K, 2), sensors only
    #: lane / lane-connector token -> (B, 2) local baseline (lane midline in driving direction, B >= 3)
    lane_baselines: Dict[str, np.ndarray] = field(default_factory=dict)
    #: lane token -> speed limit [m/s] where a family sets its own; every other lane gets
    #: :data:`DEFAULT_SPEED_LIMIT_MPS` in the lane graph
    speed_limits: Dict[str, float] = field(default_factory=dict)
    #: per grid step, the lateral offset [m] (left positive) from ``route_path`` of the lane the human drives in
    #: (None = 0: the route path itself); frames after t = 0 (two-stage) take their centreline and driving
    #: command from that lane, as NAVSIM's PDM-Closed starts from the ego's lane
    route_lateral: Optional[np.ndarray] = None
    grid: TimeGrid = DEFAULT_GRID

    def __post_init__(self) -> None:
        if self.red_lane_connectors is None:
            self.red_lane_connectors = [[] for _ in self.grid.t]

    def route_lane_ids(self) -> List[str]:
        rb = set(self.route_roadblock_ids)
        return [o.token for o in self.map_objects if o.layer in ("LANE", "LANE_CONNECTOR") and o.roadblock_id in rb]


# --------------------------------------------------------------------------------------------- motion
def idm_follow(
    v0: float,
    v_desired: float,
    leaders: Sequence[Tuple[np.ndarray, float]],
    stop_s: Optional[np.ndarray] = None,
    a_max: float = 1.5,
    b: float = 2.5,
    s_min: float = 2.5,
    headway: float = 1.2,
    a_min: float = -7.0,
    grid: TimeGrid = DEFAULT_GRID,
) -> np.ndarray:
    """Ego rear-axle arc length s(t) on ``grid`` (s = 0 at t = 0, constant speed v0 before), following leaders.

    leaders: (s_rear(t) on the grid [m] of the leader's REAR bumper along the ego path, leader speed proxy unused).
    stop_s: optional (N,) arc length of a virtual stop obstacle (np.inf where none) for the FRONT bumper.
    """
    T10, I0 = grid.t, grid.i0
    n = len(T10)
    s = np.zeros(n)
    v = np.zeros(n)
    s[: I0 + 1] = T10[: I0 + 1] * v0
    v[: I0 + 1] = v0
    for k in range(I0, n - 1):
        front = s[k] + EGO_FRONT
        gap, dv = np.inf, 0.0
        for s_rear, _ in leaders:
            g = s_rear[k] - front
            if -EGO_FRONT - 5.0 < g < gap:
                vl = (s_rear[min(k + 1, n - 1)] - s_rear[k]) / 0.1
                gap, dv = g, v[k] - vl
        if stop_s is not None and np.isfinite(stop_s[k]):
            g = stop_s[k] - front
            if g > -1.0 and g < gap:
                gap, dv = g, v[k]
        s_star = s_min + max(0.0, v[k] * headway + v[k] * dv / (2 * np.sqrt(a_max * b)))
        acc = a_max * (1 - (v[k] / max(v_desired, 0.1)) ** 4)
        if np.isfinite(gap):
            acc -= a_max * (s_star / max(gap, 0.1)) ** 2
        acc = float(np.clip(acc, a_min, a_max))
        v[k + 1] = max(0.0, v[k] + acc * 0.1)
        s[k + 1] = s[k] + 0.5 * (v[k] + v[k + 1]) * 0.1
    return s


def braking_profile(s_at0: float, v0: float, t_brake: float, decel: float, t_grid: np.ndarray = T10) -> np.ndarray:
    """Arc length on ``t_grid`` of an object at constant speed v0 that brakes at t_brake with ``decel`` to a stop."""
    s = np.empty(len(t_grid))
    for i, t in enumerate(t_grid):
        if t <= t_brake:
            s[i] = s_at0 + v0 * t
        else:
            tau = min(t - t_brake, v0 / decel)
            s[i] = s_at0 + v0 * t_brake + v0 * tau - 0.5 * decel * tau**2
    return s


def quintic_blend(t: np.ndarray, t_start: float, duration: float) -> np.ndarray:
    """Smooth 0 -> 1 step (minimum-jerk) between t_start and t_start + duration."""
    u = np.clip((t - t_start) / duration, 0.0, 1.0)
    return 10 * u**3 - 15 * u**4 + 6 * u**5


# --------------------------------------------------------------------------------------------- checks
def ego_polygons(poses: np.ndarray) -> np.ndarray:
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    cx, cy = poses[:, 0] + EGO_D * c, poses[:, 1] + EGO_D * s
    hl, hw = (EGO_FRONT + EGO_REAR) / 2, EGO_HALF_W
    pts = []
    for lon, lat in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)):
        pts.append(np.stack([cx + lon * c - lat * s, cy + lon * s + lat * c], -1))
    return shapely.polygons(np.stack(pts, 1))


def box_polygons(poses: np.ndarray, length: float, width: float) -> np.ndarray:
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    pts = []
    for lon, lat in (
        (length / 2, width / 2),
        (-length / 2, width / 2),
        (-length / 2, -width / 2),
        (length / 2, -width / 2),
    ):
        pts.append(np.stack([poses[:, 0] + lon * c - lat * s, poses[:, 1] + lon * s + lat * c], -1))
    return shapely.polygons(np.stack(pts, 1))


def human_is_safe(world: LocalWorld, margin: float = 0.3) -> bool:
    """The human (ego) box, inflated by ``margin``, touches no actor box during 0..5 s, and all its corners
    stay on drivable roadblocks / intersections (the same 51 steps on any grid, so a longer grid accepts the same
    draws)."""
    w = slice(world.grid.i0, world.grid.i0 + 51)
    ego = shapely.buffer(ego_polygons(world.ego_poses[w]), margin, join_style="mitre")
    for a in world.actors:
        boxes = box_polygons(a.poses[w], a.size[0], a.size[1])
        hit = shapely.intersects(ego, boxes) & a.present[w]
        if hit.any():
            return False
    drivable = shapely.union_all(
        [
            shapely.Polygon(o.exterior)
            for o in world.map_objects
            if o.layer in ("ROADBLOCK", "INTERSECTION", "CARPARK_AREA")
        ]
    )
    drivable = shapely.buffer(drivable, 1e-6)  # shared edges between roadblocks
    corners = shapely.get_coordinates(ego_polygons(world.ego_poses[w]))
    return bool(np.all(shapely.contains_xy(drivable, corners[:, 0], corners[:, 1])))
