"""Per-scene data prepared once for scoring many candidates (docs/pdms.md §13 "per scene, once").

Holds the start state, the reference poses, the drivable-area polygons (prepared shapely geometries,
layer index sets, bounding boxes), the object boxes of every 10 Hz step with their frozen first-appearance
attributes, and the centreline. Coordinates are global float64.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List

import numpy as np
import shapely

from ..scenes.metric_scene import DRIVABLE_LAYERS, LANE_LAYERS, NUM_OBS_STEPS, ZERO_PENALTY_TYPES, MetricScene
from ..simulation.backend import Stage
from ..simulation.pdm_simulator import initial_state_array
from ..simulation.trajectory_interpolation import ego_start_pose, reference_to_global_states
from .ego_geometry import box_corners

STOPPED_SPEED = 0.05  # m/s, NC stopped ego / stopped track (inclusive)
RASTER_HALF_SIZE = 96.0  # m
_RASTER_LOCK = threading.Lock()  # one raster build per context when threads share it


@dataclass
class ObjectsAtSteps:
    """Object boxes on the 51-step grid. corners (O, 51, 4, 2); present (O, 51); radius (O,) circumradius."""

    tokens: List[str]
    corners: np.ndarray
    centers: np.ndarray  # (O, 51, 2)
    present: np.ndarray
    radius: np.ndarray
    stopped: np.ndarray  # (O,) frozen at first appearance (non-agents count as stopped)
    penalty: np.ndarray  # (O,) NC value of an at-fault collision: 0.0 for agents/ego types, 0.5 otherwise
    cos: np.ndarray  # (O, 51) heading cosines
    sin: np.ndarray  # (O, 51)
    half_length: np.ndarray  # (O,)
    half_width: np.ndarray  # (O,)


@dataclass
class ScoringContext:
    token: str
    start_us: int
    start_state: np.ndarray  # (11,)
    reference_poses: np.ndarray  # (41, 3)
    polygons: np.ndarray  # (P,) prepared shapely polygons
    poly_bounds: np.ndarray  # (P, 4) xmin, ymin, xmax, ymax
    drivable_idx: np.ndarray
    lane_idx: np.ndarray
    route_lane_idx: np.ndarray
    intersection_idx: np.ndarray
    objects: ObjectsAtSteps
    centerline: object  # shapely LineString
    ego_center: np.ndarray = None  # (2,) box centre at t = 0
    #: the scene's MapRaster once built (:meth:`map_raster`), else None; shared by contexts that differ only
    #: in their objects (``dataclasses.replace(ctx, objects=...)``)
    raster: object = field(default=None, repr=False)
    #: data a metric derives once from the map or the centreline (never from the objects: contexts that differ
    #: only in their objects share this dict), by key (:meth:`cached`)
    derived: Dict[str, Any] = field(default_factory=dict, repr=False)

    def track_geometry(self, obj: np.ndarray, step: np.ndarray):
        """Shapely box polygons (nuPlan OrientedBox.geometry) and their GEOS centroids (K, 2) for the
        (object, step) pairs given; built once per distinct pair."""
        key = obj.astype(np.int64) * 64 + step
        uniq, inv = np.unique(key, return_inverse=True)
        polys = shapely.polygons(self.objects.corners[uniq // 64, uniq % 64])
        cents = shapely.get_coordinates(shapely.centroid(polys))
        return polys[inv], cents[inv]

    def cached(self, key: str, build: Callable[[], Any]) -> Any:
        """``build()`` once per context and key (e.g. v2's lane-keeping segment grid), then the stored value.
        Two threads filling the same key at once both build it and one result is kept (same value)."""
        value = self.derived.get(key)
        if value is None:
            value = self.derived.setdefault(key, build())
        return value

    @property
    def centerline_xy(self) -> np.ndarray:
        """(K, 2) float64 vertices of the centreline LineString (the compiled progress kernel's input)."""
        return self.cached(
            "centerline_xy", lambda: np.ascontiguousarray(shapely.get_coordinates(self.centerline), dtype=np.float64)
        )

    def map_raster(self, backend: str = "numpy"):
        """MapRaster over ego centre +- RASTER_HALF_SIZE m (built on first use, cached; ``backend`` "numba"
        builds it with the compiled point-in-polygon, the same raster). Points outside it (candidates that go
        further) are tested directly, so the raster only affects speed."""
        if self.raster is None:
            with _RASTER_LOCK:
                if self.raster is None:
                    from .polygon_raster import MapRaster

                    cx, cy = self.ego_center
                    h = RASTER_HALF_SIZE
                    self.raster = MapRaster(self.polygons, (cx - h, cy - h, cx + h, cy + h), backend=backend)
        return self.raster

    def progress(self, coords: np.ndarray, backend: str = "numpy") -> np.ndarray:
        """(P,) raw progress [m] along the centreline of proposals' box coordinates ``coords`` (P, T, 5, 2):
        arc length of the last box centre's projection minus the first's, clipped at 0 (NAVSIM's
        ``ego_progress`` before normalisation)."""
        return PROGRESS(backend).progress(self, coords)

    @staticmethod
    def build(scene: MetricScene) -> "ScoringContext":
        _check_scene(scene)
        start = ego_start_pose(scene.ego.rear_axle)
        start_state = initial_state_array(start, scene.ego.velocity, scene.ego.acceleration)
        ref = reference_to_global_states(scene.reference[:, :3], scene.ego.time_us)
        polys = np.array([shapely.Polygon(e) for e in scene.map.exteriors], dtype=object)
        if len(polys):
            shapely.prepare(polys)
            bounds = shapely.bounds(polys)
        else:
            bounds = np.zeros((0, 4))
        layers = np.array(scene.map.layers, dtype=object)
        drivable = np.flatnonzero(np.isin(layers, DRIVABLE_LAYERS)) if len(layers) else np.zeros(0, int)
        lanes = np.flatnonzero(np.isin(layers, LANE_LAYERS)) if len(layers) else np.zeros(0, int)
        route = set(scene.route_lane_ids)
        route_lanes = np.array([i for i in lanes if scene.map.tokens[i] in route], dtype=np.int64)
        inter = np.flatnonzero(layers == "INTERSECTION") if len(layers) else np.zeros(0, int)
        o = scene.objects
        O = len(o)
        corners = (
            box_corners(
                o.poses[..., :2],
                o.poses[..., 2],
                np.broadcast_to(o.sizes[:, None, 0], (O, NUM_OBS_STEPS)),
                np.broadcast_to(o.sizes[:, None, 1], (O, NUM_OBS_STEPS)),
            )
            if O
            else np.zeros((0, NUM_OBS_STEPS, 4, 2))
        )
        first = o.first_step() if O else np.zeros(0, int)
        is_agent = o.is_agent if O else np.zeros(0, bool)
        v_first = o.velocities[np.arange(O), first] if O else np.zeros((0, 2))
        stopped = ~is_agent | (np.hypot(v_first[:, 0], v_first[:, 1]) <= STOPPED_SPEED)
        penalty = np.array([0.0 if t in ZERO_PENALTY_TYPES else 0.5 for t in o.types])
        objects = ObjectsAtSteps(
            list(o.tokens),
            corners,
            o.poses[..., :2].copy(),
            o.present.copy(),
            np.hypot(o.sizes[:, 0], o.sizes[:, 1]) / 2.0 if O else np.zeros(0),
            stopped,
            penalty,
            np.cos(o.poses[..., 2]),
            np.sin(o.poses[..., 2]),
            o.sizes[:, 0] / 2.0,
            o.sizes[:, 1] / 2.0,
        )
        return ScoringContext(
            scene.token,
            int(scene.ego.time_us),
            start_state,
            ref,
            polys,
            bounds,
            drivable,
            lanes,
            route_lanes,
            inter,
            objects,
            shapely.LineString(scene.centerline[:, :2]),
            start[:2] + 1.461 * np.array([np.cos(start[2]), np.sin(start[2])]),
        )


class _NumpyProgress:
    @staticmethod
    def progress(ctx: ScoringContext, coords: np.ndarray) -> np.ndarray:
        """:meth:`ScoringContext.progress` by ``shapely.line_locate_point`` (the reference)."""
        first = coords[:, 0, 4]
        if np.all(first == first[0]):  # every proposal starts from the same simulated state
            start = np.full(len(coords), shapely.line_locate_point(ctx.centerline, shapely.Point(first[0])))
        else:
            start = shapely.line_locate_point(ctx.centerline, shapely.points(first))
        end = shapely.line_locate_point(ctx.centerline, shapely.points(coords[:, -1, 4]))
        return np.clip(end - start, 0.0, None)


class _CompiledProgress:
    @staticmethod
    def progress(ctx: ScoringContext, coords: np.ndarray) -> np.ndarray:
        """:meth:`ScoringContext.progress` by the compiled projection (:func:`.kernels.locate_points`, shapely's
        ``line_locate_point`` bit for bit)."""
        from .kernels import locate_points

        first = coords[:, 0, 4]
        line = ctx.centerline_xy
        end_x, end_y = np.ascontiguousarray(coords[:, -1, 4, 0]), np.ascontiguousarray(coords[:, -1, 4, 1])
        end = locate_points(line, end_x, end_y)
        if np.all(first == first[0]):
            start = locate_points(line, first[:1, 0].copy(), first[:1, 1].copy())
        else:
            start = locate_points(line, np.ascontiguousarray(first[:, 0]), np.ascontiguousarray(first[:, 1]))
        return np.clip(end - start, 0.0, None)


#: raw progress along the centreline, numpy and compiled
PROGRESS = Stage("progress", numpy=_NumpyProgress, numba=_CompiledProgress)


def _check_scene(scene: MetricScene) -> None:
    """Scene-level input checks: degenerate map polygons, short observation, non-finite geometry."""
    for i, ext in enumerate(scene.map.exteriors):
        ext = np.asarray(ext)
        if ext.ndim != 2 or ext.shape[1] != 2 or len(ext) < 3:
            raise ValueError(
                f"scene {scene.token}: map polygon '{scene.map.tokens[i]}' needs >= 3 (x, y) points, has shape "
                f"{ext.shape}"
            )
        if not np.all(np.isfinite(ext)):
            raise ValueError(f"scene {scene.token}: map polygon '{scene.map.tokens[i]}' has non-finite coordinates")
        p = shapely.Polygon(ext)
        if not (p.area > 0.0):
            raise ValueError(f"scene {scene.token}: map polygon '{scene.map.tokens[i]}' is degenerate (zero area)")
    if scene.objects.present.shape[1] < NUM_OBS_STEPS:
        raise ValueError(
            f"scene {scene.token}: observation has {scene.objects.present.shape[1]} steps; the TTC look-ahead needs "
            f"{NUM_OBS_STEPS} (0..5.0 s)"
        )
    if len(scene.reference) < 41:
        raise ValueError(
            f"scene {scene.token}: reference trajectory has {len(scene.reference)} states; needs >= 41 (4 s at 10 Hz)"
        )
    for name, arr in (
        ("ego.rear_axle", scene.ego.rear_axle),
        ("ego.velocity", scene.ego.velocity),
        ("ego.acceleration", scene.ego.acceleration),
        ("reference", scene.reference),
        ("centerline", scene.centerline),
    ):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"scene {scene.token}: {name} has non-finite values")
    if len(scene.centerline) < 2:
        raise ValueError(f"scene {scene.token}: centerline needs >= 2 poses")
