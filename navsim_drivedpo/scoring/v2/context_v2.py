"""NAVSIM v2.2's per-scene preparation for EPDMS (docs/pdms_v2.md): the log-replay scene, red-light steps and
ego history, and :class:`V2Context`, the v1.1 scoring context of the log-replay scene with the v2 extras.

Log replay (NAVSIM's ``LogReplayTrafficAgents``): objects whose box touches the ego box at t = 0 are removed for
all steps. Red lights: lane connectors listed red whose id is an on-route lane, with the status of the 2 Hz frame
held for its 0.5 s. History: the past ego states NAVSIM pads the candidates with for history comfort.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Dict, List, Optional

import numpy as np
import shapely

from ...common.vehicle import HALF_LENGTH, HALF_WIDTH, REAR_AXLE_TO_CENTER, footprint_round_trip
from ...scenes.metric_scene import LANE_LAYERS, MetricScene, TrackedObjects
from ...simulation.trajectory_interpolation import interp_linear, principal_value
from ..ego_geometry import box_corners
from ..scene_context import ScoringContext

NUM_STEPS = 41  # v2.2 observation and proposal: 0..4.0 s
TL_HOLD = 5  # traffic-light status of the 2 Hz frame, held for 5 steps of 0.1 s
HISTORY_STEP_US = 100000


def ego_box_at_start(scene: MetricScene) -> np.ndarray:
    """(4, 2) corners of ``metric_cache.ego_state.car_footprint.oriented_box`` (centre 1.461 m ahead of the
    footprint rear axle)."""
    x, y = footprint_round_trip(float(scene.ego.rear_axle[0]), float(scene.ego.rear_axle[1]), scene.ego.rear_axle[2])
    h = float(scene.ego.rear_axle[2])
    center = np.array([x + REAR_AXLE_TO_CENTER * np.cos(h), y + REAR_AXLE_TO_CENTER * np.sin(h)])
    return box_corners(center, np.array(h), np.array(2.0 * HALF_LENGTH), np.array(2.0 * HALF_WIDTH))


def log_replay_scene(scene: MetricScene) -> MetricScene:
    """The scene as NAVSIM v2.2's ``LogReplayTrafficAgents.simulate_environment`` hands it to the scorer:
    objects whose box intersects (touching counts) the initial ego box at step 0 are dropped from every step.
    Returns ``scene`` itself when nothing is dropped."""
    o = scene.objects
    if len(o) == 0:
        return scene
    at0 = np.flatnonzero(o.present[:, 0])
    if len(at0) == 0:
        return scene
    ego = shapely.Polygon(ego_box_at_start(scene))
    corners = box_corners(o.poses[at0, 0, :2], o.poses[at0, 0, 2], o.sizes[at0, 0], o.sizes[at0, 1])
    hit = shapely.intersects(ego, shapely.polygons(corners))
    if not hit.any():
        return scene
    keep = np.ones(len(o), dtype=bool)
    keep[at0[hit]] = False
    idx = np.flatnonzero(keep)
    objects = TrackedObjects(
        [o.tokens[i] for i in idx],
        [o.types[i] for i in idx],
        o.present[idx],
        o.poses[idx],
        o.velocities[idx],
        o.sizes[idx],
    )
    return dataclasses.replace(scene, objects=objects)


def red_light_steps(scene: MetricScene) -> Dict[int, np.ndarray]:
    """{map polygon index: steps (0..40) at which it is a red light}, NAVSIM v2.2's traffic-light
    occupancy: lane connectors listed red whose id is an on-route lane, with the status of the 2 Hz frame
    (step 5 * (t // 5)) held for its 0.5 s."""
    route = set(scene.route_lane_ids)
    index = {}
    for i, (tok, layer) in enumerate(zip(scene.map.tokens, scene.map.layers)):
        if layer in LANE_LAYERS and tok in route and tok not in index:
            index[tok] = i
    steps: Dict[int, List[int]] = {}
    red = scene.red_light_lane_connectors
    for t in range(NUM_STEPS):
        k = TL_HOLD * (t // TL_HOLD)
        for tok in red[k] if k < len(red) else []:
            i = index.get(str(tok))
            if i is not None and (not steps.get(i) or steps[i][-1] != t):
                steps.setdefault(i, []).append(t)
    return {i: np.array(s, dtype=np.int64) for i, s in steps.items()}


def history_states(scene: MetricScene) -> Optional[np.ndarray]:
    """(H, 11) ego-history states NAVSIM v2.2 pads the candidates with for HC, or None (no history).

    ``InterpolatedTrajectory`` of the past EgoStates (footprint rear axles, float32 velocities), sampled at
    ``arange(start, end, 0.1 s)[:-1]`` (both the end and the last 0.1 s step before it are left out, as NAVSIM
    does), rebuilt as EgoStates (footprint round trip), steering / angular channels 0."""
    v2 = scene.v2
    if v2 is None or len(v2.ego_history) < 2:
        return None
    h = v2.ego_history
    t = h[:, 0].astype(np.int64)
    q = np.arange(t[0], t[-1], HISTORY_STEP_US, dtype=np.int64)
    q = np.clip(q, t[0], t[-1])[:-1]
    if len(q) == 0:
        return np.zeros((0, 11))
    kx, ky = footprint_round_trip(h[:, 1], h[:, 2], h[:, 3])
    lin = np.stack([kx, ky, h[:, 4], h[:, 5], h[:, 6], h[:, 7]])  # (6, K)
    vals = interp_linear(t, lin, q)  # (6, Q)
    hi = principal_value(interp_linear(t, np.unwrap(h[:, 3]), q))
    xr, yr = footprint_round_trip(vals[0], vals[1], hi)
    out = np.zeros((len(q), 11))
    out[:, 0], out[:, 1], out[:, 2] = xr, yr, hi
    out[:, 3:7] = vals[2:6].T
    return out


@dataclass
class V2Context:
    """Per-scene data for v2 scoring: the v1.1 ScoringContext of the log-replay scene plus the v2 extras."""

    ctx: ScoringContext
    red: Dict[int, np.ndarray]
    history: Optional[np.ndarray]
    dropped: List[str]

    @staticmethod
    def build(scene: MetricScene) -> "V2Context":
        replay = log_replay_scene(scene)
        dropped = sorted(set(scene.objects.tokens) - set(replay.objects.tokens))
        return V2Context(ScoringContext.build(replay), red_light_steps(scene), history_states(scene), dropped)
