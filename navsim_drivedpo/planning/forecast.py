"""PDM-Closed's own observation: the current detections extrapolated at constant velocity, plus red lights.

NAVSIM v1.1 semantics (``PDMObservation.update`` as PDM-Closed calls it during metric caching):

* the objects of the *current* frame only (not the ground-truth future), dropping those whose centre is
  more than ``map_radius`` from the ego box centre; at most 50 vehicles, 25 pedestrians, 10 bicycles and 50
  static objects, nearest to the ego centre first (geometry order: static, then vehicles, pedestrians,
  bicycles, each sorted by distance, then red lights);
* an agent moves with its speed along its heading (or the reverse heading when its velocity points
  backwards), static objects stay; the boxes are translated, not rotated;
* forecasts every ``sample_res`` 10 Hz steps (0.2 s), step t using the forecast at 2 * (t // 2) steps;
* each red lane connector on the route (at the current step) is a static obstacle with its lane polygon;
* objects touching the ego box at t = 0 are "collided" and ignored (red lights only when the ego is
  entirely inside them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np
import shapely

from ..common.vehicle import HALF_LENGTH, HALF_WIDTH, REAR_AXLE_TO_CENTER
from ..scenes.metric_scene import AGENT_TYPES, NUM_OBS_STEPS, ZERO_PENALTY_TYPES, MetricScene
from ..scoring.ego_geometry import box_corners
from ..scoring.scene_context import STOPPED_SPEED, ObjectsAtSteps
from .paths import wrap_angle

MAX_AGENTS = {"VEHICLE": 50, "PEDESTRIAN": 25, "BICYCLE": 10}
MAX_STATIC = 50
RED_LIGHT = "red_light"


@dataclass
class PlannerObservation:
    """Forecast geometry. Objects o = 0..O-1 in NAVSIM geometry order, then red lights.

    tokens: object tokens then ``red_light_<connector id>``. is_red: (G,) bool. types: (G,) ('' for lights).
    corners: (O, S, 4, 2) object boxes per forecast sample s (time 0.1 * sample_res * s).
    polygons: list over samples of (G,) shapely polygons (objects then red lights).
    centroids: list over samples of (G, 2). speed: (O,) agent speed (0 static). heading: (O,) box heading.
    collided: (G,) ignored (touching the ego at t = 0). sample_res: 10 Hz steps per forecast sample.
    """

    tokens: List[str]
    is_red: np.ndarray
    types: List[str]
    sizes: np.ndarray
    corners: np.ndarray
    centers: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    velocity: np.ndarray
    polygons: List[np.ndarray]
    trees: List[shapely.STRtree]
    centroids: List[np.ndarray]
    collided: np.ndarray
    sample_res: int

    @property
    def num_objects(self) -> int:
        return len(self.corners)

    def sample_index(self, step: int) -> int:
        return int(step) // self.sample_res


def ego_box(rear_axle: np.ndarray) -> np.ndarray:
    """(..., 3) rear-axle poses -> (..., 4, 2) Pacifica box corners (FL, RL, RR, FR)."""
    h = rear_axle[..., 2]
    c = rear_axle[..., :2] + REAR_AXLE_TO_CENTER * np.stack([np.cos(h), np.sin(h)], axis=-1)
    return box_corners(c, h, np.full(h.shape, 2 * HALF_LENGTH), np.full(h.shape, 2 * HALF_WIDTH))


def _ring(corners: np.ndarray) -> np.ndarray:
    return shapely.polygons(np.concatenate([corners, corners[..., :1, :]], axis=-2))


def _select_objects(o, mask: np.ndarray, ego_center: np.ndarray, map_radius: float):
    """(sel (O,) object indices in NAVSIM geometry order, their step-0 box corners (O, 4, 2)): the masked
    objects within ``map_radius`` m of the ego centre, nearest first per category, capped per category."""
    idx = np.flatnonzero(mask)
    pose0 = o.poses[idx, 0]
    dist_ego = np.hypot(ego_center[0] - pose0[:, 0], ego_center[1] - pose0[:, 1]) if len(idx) else np.zeros(0)
    if map_radius:
        keep = ~(dist_ego > map_radius)
        idx, pose0 = idx[keep], pose0[keep]
    types = [o.types[i] for i in idx]
    corners0 = (
        box_corners(pose0[:, :2], pose0[:, 2], o.sizes[idx, 0], o.sizes[idx, 1]) if len(idx) else np.zeros((0, 4, 2))
    )
    # nearest-first per category (distance of the box centre to the ego centre)
    d = ((pose0[:, :2] - ego_center[None]) ** 2.0).sum(axis=-1) ** 0.5 if len(idx) else np.zeros(0)
    order: List[int] = []
    static = [k for k, t in enumerate(types) if t not in AGENT_TYPES]
    if static:
        srt = np.argsort(d[static])
        order += [static[k] for k in srt][:MAX_STATIC]
    for t_name, cap in MAX_AGENTS.items():
        members = [k for k, t in enumerate(types) if t == t_name]
        if members:
            srt = np.argsort(d[members])
            order += [members[k] for k in srt][:cap]
    sel = idx[order] if order else np.zeros(0, int)
    corners0 = corners0[order] if order else np.zeros((0, 4, 2))
    return sel, corners0


def _red_lights(scene: MetricScene, route_lane_ids: Sequence[str]):
    """(tokens ``red_light_<connector id>``, (R,) shapely lane polygons): the route lane connectors red at
    step 0."""
    route = set(route_lane_ids)
    red_tokens, red_polys = [], []
    lane_poly = {
        tok: ext
        for tok, layer, ext in zip(scene.map.tokens, scene.map.layers, scene.map.exteriors)
        if layer in ("LANE", "LANE_CONNECTOR")
    }
    reds = scene.red_light_lane_connectors[0] if scene.red_light_lane_connectors else []
    for lc in reds:
        lc = str(lc)
        if lc in route and lc in lane_poly:
            red_tokens.append(f"{RED_LIGHT}_{lc}")
            red_polys.append(shapely.Polygon(lane_poly[lc]))
    return red_tokens, np.array(red_polys, dtype=object)


def _forecast_samples(corners0, pose0, dxy, red_arr, n_samples: int, sample_res: int, interval: float):
    """Constant-velocity boxes per forecast sample s (time s * sample_res * interval s): corners (O, S, 4, 2),
    centres (O, S, 2), and per sample the polygons (objects then red lights), their STR-tree and centroids."""
    O = len(corners0)
    corners = np.zeros((O, n_samples, 4, 2))
    centers = np.zeros((O, n_samples, 2))
    polygons, trees, centroids = [], [], []
    for s in range(n_samples):
        dt = float(s * sample_res) * interval
        if O:
            corners[:, s] = corners0 + dt * dxy[:, None]
            centers[:, s] = pose0[:, :2] + dt * dxy
        polys = np.concatenate([_ring(corners[:, s]) if O else np.array([], dtype=object), red_arr]).astype(object)
        polygons.append(polys)
        trees.append(shapely.STRtree(polys, node_capacity=10))
        centroids.append(shapely.get_coordinates(shapely.centroid(polys)) if len(polys) else np.zeros((0, 2)))
    return corners, centers, polygons, trees, centroids


def _collided(polygons0: np.ndarray, ego_rear_axle: np.ndarray, num_objects: int) -> np.ndarray:
    """(G,) True for the geometries touching the ego box at t = 0 (red lights: only when the ego box lies
    entirely inside them)."""
    ego_poly = _ring(ego_box(ego_rear_axle))
    collided = np.zeros(len(polygons0), dtype=bool)
    if len(polygons0):
        touching = shapely.intersects(polygons0, ego_poly)
        collided = touching.copy()
        for g in range(num_objects, len(polygons0)):
            if touching[g]:
                collided[g] = bool(shapely.within(ego_poly, polygons0[g]))
    return collided


def build_observation(
    scene: MetricScene,
    ego_rear_axle: np.ndarray,
    route_lane_ids: Sequence[str],
    current_mask: Optional[np.ndarray] = None,
    map_radius: float = 100.0,
    num_steps: int = 51,
    sample_res: int = 2,
    interval: float = 0.1,
) -> PlannerObservation:
    """Forecast of the scene's current objects (``current_mask`` (O,) selects the current-frame tracks;
    default: those present at step 0) and of the red route lane connectors at step 0."""
    o = scene.objects
    mask = o.present[:, 0].copy() if current_mask is None else np.asarray(current_mask, bool) & o.present[:, 0]
    ego_heading = ego_rear_axle[2]
    ego_center = ego_rear_axle[:2] + REAR_AXLE_TO_CENTER * np.array([np.cos(ego_heading), np.sin(ego_heading)])
    sel, corners0 = _select_objects(o, mask, ego_center, map_radius)
    types = [o.types[i] for i in sel]
    pose0 = o.poses[sel, 0] if len(sel) else np.zeros((0, 3))
    vel = o.velocities[sel, 0] if len(sel) else np.zeros((0, 2))
    is_agent = np.array([t in AGENT_TYPES for t in types], dtype=bool)
    speed = np.where(is_agent, np.hypot(vel[:, 0], vel[:, 1]), 0.0) if len(sel) else np.zeros(0)
    forward = np.abs(wrap_angle(pose0[:, 2] - np.arctan2(vel[:, 1], vel[:, 0]))) < np.pi / 2
    track_heading = np.where(forward, pose0[:, 2], wrap_angle(pose0[:, 2] + np.pi))
    dxy = np.stack([np.cos(track_heading) * speed, np.sin(track_heading) * speed], axis=-1)
    dxy[~is_agent] = 0.0
    red_tokens, red_arr = _red_lights(scene, route_lane_ids)

    n_samples = (num_steps - 1) // sample_res + 1
    O = len(sel)
    corners, centers, polygons, trees, centroids = _forecast_samples(
        corners0, pose0, dxy, red_arr, n_samples, sample_res, interval
    )
    tokens = [o.tokens[i] for i in sel] + red_tokens
    collided = _collided(polygons[0], ego_rear_axle, O)
    return PlannerObservation(
        tokens,
        np.array([False] * O + [True] * len(red_tokens)),
        types + [""] * len(red_tokens),
        o.sizes[sel] if O else np.zeros((0, 3)),
        corners,
        centers,
        pose0[:, 2].copy(),
        speed,
        vel.copy(),
        polygons,
        trees,
        centroids,
        collided,
        sample_res,
    )


def scoring_objects(obs: PlannerObservation, num_steps: int = NUM_OBS_STEPS) -> ObjectsAtSteps:
    """The forecast objects on the 51-step grid for the PDM scorer (red lights and collided objects left
    out: NAVSIM's scorer ignores both)."""
    keep = np.flatnonzero(~obs.collided[: obs.num_objects])
    steps = np.minimum(np.arange(num_steps) // obs.sample_res, obs.corners.shape[1] - 1)
    corners = obs.corners[keep][:, steps]
    centers = obs.centers[keep][:, steps]
    heading = np.broadcast_to(obs.heading[keep, None], (len(keep), num_steps))
    types = [obs.types[i] for i in keep]
    is_agent = np.array([t in AGENT_TYPES for t in types], dtype=bool)
    v = obs.velocity[keep]
    stopped = ~is_agent | (np.hypot(v[:, 0], v[:, 1]) <= STOPPED_SPEED) if len(keep) else np.zeros(0, bool)
    penalty = np.array([0.0 if t in ZERO_PENALTY_TYPES else 0.5 for t in types])
    sizes = obs.sizes[keep]
    return ObjectsAtSteps(
        [obs.tokens[i] for i in keep],
        corners,
        centers,
        np.ones((len(keep), num_steps), bool),
        np.hypot(sizes[:, 0], sizes[:, 1]) / 2.0,
        stopped,
        penalty,
        np.cos(heading),
        np.sin(heading),
        sizes[:, 0] / 2.0,
        sizes[:, 1] / 2.0,
    )
