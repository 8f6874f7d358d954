"""Reactive IDM traffic as NAVSIM v2.2 runs it for one ego trajectory (``NavsimIDMTrafficAgents``).

NAVSIM v2.2's reactive policy (``traffic_agents_policies/navsim_IDM_traffic_agents.py`` ->
``observation/navsim_idm_agents.py`` -> nuPlan's ``observation/idm/*``), re-implemented step for step with
the same shapely operations (docs/pdms_v2_reactive.md §1-§3):

* IDM agents: the VEHICLEs of the current frame, in frame order, each on the lane (or, inside an
  INTERSECTION, the lane connector) whose polygon contains its box centre and whose baseline heading at the
  nearest point is closest (raw difference, not wrapped); snapped onto that baseline (dropped when more than
  ``snap_threshold`` away, or when the snapped box touches the initial ego box or an earlier agent);
  speed |v|, path = the lane's baseline (nuPlan's path builder drops its last point), target velocity the
  lane's speed limit or 10 m/s. The route is never extended and stop lines are never inserted: the metric
  cache has no ``traffic_light_status`` attribute, so NAVSIM passes None and ``plan_route`` is skipped.
* Step t = 1..40 (0.1 s): the ego occupancy is a Pacifica box CENTRED on the simulated rear axle of step
  t - 1 (``build_ego_state_from_simulated_ego_states`` hands the rear-axle pose to ``CarFootprint`` as its
  centre) with that step's speed and heading; agents whose box centre is > 100 m from that point are removed;
  then agent by agent (later agents see the earlier ones' new footprints): every occupancy geometry is
  simplified (1e-5, topology preserving), the agent's remaining path buffered by half its width (flat caps)
  is intersected with the occupancy; with another geometry on it, the lead is the nearest of the geometries
  on that corridor (ids that are substrings of the agent's token excluded, as nuPlan's ``not in`` does) at
  the nearest-points distance from the agent's own occupancy geometry, with its speed projected by the
  relative heading (the ego: |v| of the rear axle; another agent: its IDM speed; anything else: 0);
  otherwise the lead is the path end (gap = progress to go, rear length = half the agent's length).
  Forward-Euler IDM (acceleration clipped to [-2, 1] m/s^2, speed >= 0); the occupancy then holds the
  agent's projected footprint (box + path ahead for length/2 + v * 1.5 s, buffered).
* Observation of step t: every IDM agent at its progress; plus, open loop at their current-frame pose, the
  current-frame vehicles that are not IDM agents (never built, or removed by the radius) when they touch no
  IDM agent box of that step (nor a vehicle re-added before them) and are either stationary
  (|v| < 0.1 m/s) outside every LANE / INTERSECTION polygon, or more than ``snap_threshold`` from the
  baseline of their starting lane.

Everything else of the scorer's observation (step 0 = the current frame as is, non-vehicle objects = log
replay) is assembled by :func:`reactive_objects`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np
import shapely
from shapely import STRtree
from shapely.geometry import LineString, Polygon
from shapely.ops import nearest_points

from ..common.vehicle import HALF_LENGTH, HALF_WIDTH
from ..scenes.metric_scene import NUM_OBS_STEPS, TrackedObjects
from .idm_map import Baseline, LaneMap, Path, box_polygon, principal_value

__all__ = [
    "NUM_SIM_STEPS",
    "STEP_S",
    "Baseline",
    "IDMAgent",
    "IDMConfig",
    "IDMRollout",
    "LaneMap",
    "Path",
    "box_polygon",
    "current_vehicles",
    "ego_free_mask",
    "principal_value",
    "reactive_objects",
    "simulate_idm",
]

NUM_SIM_STEPS = 40  # 40 poses at 0.1 s after the current frame
STEP_S = 0.1


@dataclass(frozen=True)
class IDMConfig:
    """``config/common/traffic_agents_policy/navsim_IDM_traffic_agents.yaml`` (v2.2)."""

    target_velocity: float = 10.0
    min_gap_to_lead_agent: float = 1.0
    headway_time: float = 1.5
    accel_max: float = 1.0
    decel_max: float = 2.0
    minimum_path_length: float = 20.0  # only read by plan_route, which NAVSIM never calls here
    radius: float = 100.0
    add_open_loop_parked_vehicles: bool = True
    snap_threshold: float = 3.0
    heading_estimation_distance: float = 0.5  # nuPlan NuPlanPolylineMapObject default


class IDMAgent:
    """nuPlan ``IDMAgent`` on one lane (no route planning)."""

    def __init__(self, token, lane, box_lw, speed, progress, target_velocity, speed_limit, cfg: IDMConfig, path):
        self.token = token
        self.lane = lane
        self.length, self.width = float(box_lw[0]), float(box_lw[1])
        self.progress = progress
        self.velocity = speed
        self.target_velocity = target_velocity
        self.speed_limit = speed_limit
        self.cfg = cfg
        self.path = path
        self._pose_at = None
        self._pose = None

    def bounded_progress(self) -> float:
        return max(self.path.start, min(self.progress, self.path.end))

    def _clamp(self, p: float) -> float:
        return max(self.path.start, min(p, self.path.end))

    def pose(self) -> np.ndarray:
        p = self.bounded_progress()
        if self._pose_at != p:  # cached until the progress changes (nuPlan caches the Agent the same way)
            self._pose = self.path.states_at([p])[0, 1:4]
            self._pose_at = p
        return self._pose

    def polygon(self) -> Polygon:
        x, y, h = self.pose()
        return box_polygon(x, y, h, self.length, self.width)

    def path_to_go(self) -> LineString:
        return LineString(self.path.trim_up_to(self.bounded_progress())[:, 1:3])

    def progress_to_go(self) -> float:
        return self.path.end - self.progress

    def projected_footprint(self):
        start = self._clamp(self.progress - self.length / 2)
        end = self._clamp(self.progress + self.length / 2 + self.velocity * self.cfg.headway_time)
        line = LineString(self.path.trim(start, end)[:, 1:3])
        return shapely.union_all([line.buffer(self.width / 2, cap_style="flat"), self.polygon()])

    def propagate(self, lead_progress: float, lead_velocity: float, length_rear: float, tspan: float) -> None:
        if self.speed_limit is not None and self.speed_limit > 0.0:
            self.target_velocity = self.speed_limit
        c = self.cfg
        v = self.velocity
        s_star = (
            c.min_gap_to_lead_agent
            + v * c.headway_time
            + (v * (v - lead_velocity)) / (2 * math.sqrt(c.accel_max * c.decel_max))
        )
        s_alpha = max(lead_progress - 0 - length_rear, c.min_gap_to_lead_agent)
        v_dot = c.accel_max * (1 - (v / self.target_velocity) ** 4 - (s_star / s_alpha) ** 2)
        self.progress += 0 + tspan * v
        self.velocity = max(v + tspan * min(max(-c.decel_max, v_dot), c.accel_max), 0)


@dataclass
class IDMRollout:
    """Vehicle observation of steps 1..40. tokens: current-frame vehicles in frame order; present (V, 41) and
    poses (V, 41, 3) box-centre poses, velocities (V, 41, 2) global (step 0 = current frame); idm: which
    vehicles became IDM agents; parked: (V, 41) open-loop re-added."""

    tokens: List[str]
    present: np.ndarray
    poses: np.ndarray
    velocities: np.ndarray
    idm: np.ndarray
    parked: np.ndarray


def _validated_inputs(vehicle_tokens, vehicle_poses, vehicle_sizes, vehicle_velocities, ego_states):
    """(poses (V, 3), sizes (V, >= 2), velocities (V, 2), ego_states or None, the ego's speed at step 0 in m/s)."""
    V = len(vehicle_tokens)
    poses = np.asarray(vehicle_poses, dtype=np.float64).reshape(V, 3)
    sizes = np.asarray(vehicle_sizes, dtype=np.float64)
    sizes = sizes.reshape(V, sizes.shape[-1] if sizes.ndim == 2 else -1)  # (0, 3) stays (0, 3): no vehicles
    vels = np.asarray(vehicle_velocities, dtype=np.float64).reshape(V, 2)
    if ego_states is not None:
        ego_states = np.asarray(ego_states, dtype=np.float64)
        speed0 = float(np.hypot(ego_states[0, 3], ego_states[0, 4]))
    else:
        speed0 = np.nan  # only read for NaN agent velocities, which the ego-free world does not support
        if np.isnan(vels).any():
            raise ValueError("ego-free IDM world: NaN vehicle velocities need the ego's speed")
    return poses, sizes, vels, ego_states, speed0


def _build_agents(vehicle_tokens, poses, sizes, vels, speed0, initial_ego_box, lane_map: LaneMap, cfg: IDMConfig):
    """nuPlan ``build_idm_agents_on_map_rails``: (agents by token in frame order, their occupancy geometries,
    every vehicle's starting segment (lane index, progress) or (None, None))."""
    init_occ: Dict[str, object] = {"ego": Polygon(np.asarray(initial_ego_box, dtype=np.float64))}
    occupancy: Dict[str, object] = {}
    agents: Dict[str, IDMAgent] = {}
    start_seg: List[Tuple[Optional[int], Optional[float]]] = []
    target = cfg.target_velocity
    for i, tok in enumerate(vehicle_tokens):
        x, y, h = poses[i]
        lane, progress = lane_map.starting_segment(x, y, h)
        start_seg.append((lane, progress))
        if tok in agents or lane is None:
            continue
        base = lane_map.baselines[lane]
        sx, sy, sh = base.nearest_pose(x, y)
        if np.hypot(sx - x, sy - y) > cfg.snap_threshold:
            continue
        box = box_polygon(sx, sy, sh, sizes[i, 0], sizes[i, 1])
        if any(g.intersects(box) for g in init_occ.values()):
            continue
        init_occ[tok] = box
        occupancy[tok] = box
        vx, vy = vels[i]
        speed = speed0 if (np.isnan(vx) or np.isnan(vy)) else float(np.hypot(vx, vy))
        limit = lane_map.graph.speed_limit(lane)
        # nuPlan reassigns its target_velocity argument here: a speed limit carries over to later agents
        target = limit or target
        agents[tok] = IDMAgent(tok, lane, sizes[i, :2], speed, progress, target, limit, cfg, Path(base.discrete))
    return agents, occupancy, start_seg


@dataclass
class _ParkedStatics:
    """The static parts of the parked-vehicle test (current-frame pose, never changes), per vehicle (V,):
    stationary (|v| < 0.1 m/s), in_lanes (inside a LANE / INTERSECTION polygon), lateral (m from the starting
    lane's baseline, NaN without one), boxes0 (current-frame box polygons)."""

    stationary: np.ndarray
    in_lanes: np.ndarray
    lateral: np.ndarray
    boxes0: list


def _parked_statics(poses, sizes, vels, start_seg, lane_map: LaneMap) -> _ParkedStatics:
    V = len(poses)
    stationary = np.hypot(vels[:, 0], vels[:, 1]) < 0.1
    in_lanes = np.array([lane_map.in_lane(x, y) or lane_map.in_intersection(x, y) for x, y, _ in poses], bool)
    lateral = np.full(V, np.nan)
    for i, (lane, _) in enumerate(start_seg):
        if lane is not None:
            sx, sy, _ = lane_map.baselines[lane].nearest_pose(poses[i, 0], poses[i, 1])
            lateral[i] = np.hypot(sx - poses[i, 0], sy - poses[i, 1])
    boxes0 = [box_polygon(poses[i, 0], poses[i, 1], poses[i, 2], sizes[i, 0], sizes[i, 1]) for i in range(V)]
    return _ParkedStatics(stationary, in_lanes, lateral, boxes0)


def _filter_out_of_range(agents, occupancy, ex, ey, radius: float) -> None:
    """nuPlan ``_filter_agents_out_of_range``: drop the agents whose box centre is > radius m from (ex, ey)."""
    centers = np.array([a.pose()[:2] for a in agents.values()])
    dist = np.sqrt(((centers - np.array([ex, ey])) ** 2).sum(axis=1))
    for tok in np.array(list(agents.keys()))[np.flatnonzero(dist > radius)]:
        occupancy.pop(tok)
        agents.pop(tok)


def _lead_of(tok, agent: IDMAgent, hits, agents, ego, record) -> Tuple[float, float]:
    """(gap in m, lead speed projected on the agent's heading in m/s): the nearest of the geometries ``hits``
    on the agent's corridor (``get_nearest_entry_to`` of that map). ego: (heading, vx, vy) of step t - 1."""
    others = {k: g for k, g in hits.items() if k not in tok}
    geoms = list(others.values())
    tree = STRtree(geoms)
    own = hits[tok]
    if record is not None and len(geoms) > 1:  # equidistant entries: the tree order decides
        dd = shapely.distance(own, np.array(geoms, dtype=object))
        record["tie"] = record["tie"] or int(np.sum(dd == dd.min())) > 1
    nearest = geoms[int(tree.nearest(own))]
    nearest_id = [k for k, g in others.items() if g is nearest][0]
    p1, p2 = nearest_points(own, nearest)
    gap = p1.distance(p2)
    heading = float(agent.pose()[2])
    if "ego" in nearest_id:
        eh, evx, evy = ego
        lead_v = float(np.hypot(evx, evy))
        rel = eh - heading
    elif "stop_line" in nearest_id:
        lead_v, rel = 0.0, 0.0
    elif nearest_id in agents:
        lead_v = agents[nearest_id].velocity
        rel = float(agents[nearest_id].pose()[2]) - heading
    else:
        lead_v, rel = 0.0, 0.0
    rel = principal_value(rel)
    c, s = np.cos(rel), np.sin(rel)
    proj = float((np.array([[c, -s], [s, c]]) @ np.array([lead_v, 0.0]))[0])
    return gap, proj


def _propagate_agents(agents, occupancy, ego, tspan: float, record) -> None:
    """One IDM step, agent by agent (later agents see the earlier ones' new projected footprints)."""
    for tok, agent in agents.items():
        path_line = agent.path_to_go()
        for k in list(occupancy):
            occupancy[k] = occupancy[k].simplify(1e-5, preserve_topology=True)
        corridor = path_line.buffer(agent.width / 2, cap_style="flat")
        if record is not None:
            record["corridors"][-1].append(corridor)
        # STRTreeOccupancyMap.intersects: tree query, exact test, in the tree's result order
        keys, geoms_all = list(occupancy.keys()), list(occupancy.values())
        found = STRtree(geoms_all).query(corridor)
        hits = {keys[j]: geoms_all[j] for j in found if geoms_all[j].intersects(corridor)}
        if tok not in hits:
            raise RuntimeError("Agent's baseline does not intersect the agent itself")
        if len(hits) > 1:
            gap, proj = _lead_of(tok, agent, hits, agents, ego, record)
            agent.propagate(gap, proj, 0.0, tspan)
        else:
            agent.propagate(agent.progress_to_go(), 0.0, agent.length / 2, tspan)
        occupancy[tok] = agent.projected_footprint()


def _observe(t, agents, index, vehicle_tokens, poses, vels, statics: _ParkedStatics, cfg: IDMConfig, out) -> None:
    """``get_observation`` of step t into out = (present, poses, velocities, parked): the IDM agents, then the
    open-loop parked vehicles."""
    present, out_poses, out_vel, parked = out
    active_boxes = []
    for tok, agent in agents.items():
        i = index[tok]
        x, y, h = agent.pose()
        present[i, t] = True
        out_poses[i, t] = (x, y, h)
        out_vel[i, t] = (agent.velocity * np.cos(h), agent.velocity * np.sin(h))
        active_boxes.append(box_polygon(x, y, h, agent.length, agent.width))
    if not cfg.add_open_loop_parked_vehicles:
        return
    for i, tok in enumerate(vehicle_tokens):
        if tok in agents:
            continue
        collides = any(statics.boxes0[i].intersects(b) for b in active_boxes)
        if collides:
            continue
        off_rails = not np.isnan(statics.lateral[i]) and statics.lateral[i] > cfg.snap_threshold
        if (statics.stationary[i] and not statics.in_lanes[i]) or off_rails:
            active_boxes.append(statics.boxes0[i])  # NAVSIM appends to the list it tests against
            present[i, t] = True
            parked[i, t] = True
            out_poses[i, t] = poses[i]
            out_vel[i, t] = vels[i]


def simulate_idm(
    vehicle_tokens: List[str],
    vehicle_poses: np.ndarray,
    vehicle_sizes: np.ndarray,
    vehicle_velocities: np.ndarray,
    ego_states: Optional[np.ndarray],
    initial_ego_box: np.ndarray,
    lane_map: LaneMap,
    cfg: IDMConfig = IDMConfig(),
    record: Optional[Dict[str, list]] = None,
) -> IDMRollout:
    """Run NAVSIM v2.2's reactive IDM traffic against one simulated ego trajectory.

    ``ego_states=None``: the world without the ego after the current frame (no ego occupancy, no radius
    filter; the initial ego box still shapes the agent build); ``record`` (a dict) then receives, per step, the
    agents' box centres before the step ("centers": (K_t, 2)), their corridors ("corridors": K_t polygons),
    which :func:`ego_free_mask` tests candidates against, and "tie": whether some lead choice had equidistant
    candidates (then the STR-tree order, which the ego's presence changes, decides: no shortcut).

    vehicle_*: the current frame's VEHICLEs (frame order): box-centre poses (V, 3), sizes (V, >= 2) length,
    width, global velocities (V, 2). ego_states: (41, >= 5) simulated states (x, y, heading, vx, vy rear axle,
    vx / vy in the ego frame); initial_ego_box: (4, 2) corners of the current ego footprint."""
    V = len(vehicle_tokens)
    poses, sizes, vels, ego_states, speed0 = _validated_inputs(
        vehicle_tokens, vehicle_poses, vehicle_sizes, vehicle_velocities, ego_states
    )
    if record is not None:
        record["centers"], record["corridors"], record["tie"] = [], [], False
    agents, occupancy, start_seg = _build_agents(
        vehicle_tokens, poses, sizes, vels, speed0, initial_ego_box, lane_map, cfg
    )
    idm_tokens = set(agents)
    statics = _parked_statics(poses, sizes, vels, start_seg, lane_map)

    n = NUM_SIM_STEPS + 1
    present = np.zeros((V, n), dtype=bool)
    out_poses = np.zeros((V, n, 3))
    out_vel = np.zeros((V, n, 2))
    parked = np.zeros((V, n), dtype=bool)
    present[:, 0] = True
    out_poses[:, 0] = poses
    out_vel[:, 0] = vels
    index = {tok: i for i, tok in enumerate(vehicle_tokens)}
    ego = None
    for t in range(1, n):
        if ego_states is not None:
            ex, ey, eh, evx, evy = ego_states[t - 1, :5]
            ego = (eh, evx, evy)
            occupancy["ego"] = box_polygon(ex, ey, eh, 2.0 * HALF_LENGTH, 2.0 * HALF_WIDTH)
        if record is not None:
            record["centers"].append(np.array([a.pose()[:2] for a in agents.values()]).reshape(-1, 2))
            record["corridors"].append([])
        if agents and ego_states is not None:
            _filter_out_of_range(agents, occupancy, ex, ey, cfg.radius)
        _propagate_agents(agents, occupancy, ego, STEP_S, record)
        _observe(t, agents, index, vehicle_tokens, poses, vels, statics, cfg, (present, out_poses, out_vel, parked))
    idm = np.array([tok in idm_tokens for tok in vehicle_tokens], dtype=bool)
    return IDMRollout(list(vehicle_tokens), present, out_poses, out_vel, idm, parked)


def ego_free_mask(
    ego_states: np.ndarray, record: Dict[str, list], cfg: IDMConfig = IDMConfig(), margin: float = 1e-6
) -> np.ndarray:
    """(N,) True where a candidate's IDM world is certainly the ego-free one (``simulate_idm(ego_states=None,
    record=...)``): at every step t its ego box of step t - 1 stays more than ``margin`` away from every
    agent corridor of step t (so the ego is never on a corridor and never a lead), and every agent stays
    within ``radius - margin`` of its rear axle (so the radius filter removes nothing). ego_states (N, 41, >= 3).
    The margin keeps decisions that rounding could flip on the exact per-candidate simulation."""
    states = np.asarray(ego_states, dtype=np.float64)
    N = len(states)
    ok = np.ones(N, dtype=bool)
    hl, hw = HALF_LENGTH, HALF_WIDTH
    half_pi = np.pi / 2.0
    for t in range(1, NUM_SIM_STEPS + 1):
        centers = record["centers"][t - 1]
        corridors = record["corridors"][t - 1]
        if len(centers) == 0 or not ok.any():
            continue
        idx = np.flatnonzero(ok)
        ex, ey, eh = states[idx, t - 1, 0], states[idx, t - 1, 1], states[idx, t - 1, 2]
        d = np.sqrt((centers[None, :, 0] - ex[:, None]) ** 2 + (centers[None, :, 1] - ey[:, None]) ** 2)
        ok[idx[(d > cfg.radius - margin).any(axis=1)]] = False
        idx = np.flatnonzero(ok)
        if len(idx) == 0 or not corridors:
            continue
        ex, ey, eh = states[idx, t - 1, 0], states[idx, t - 1, 1], states[idx, t - 1, 2]
        cl, sl, c, s = np.cos(eh + half_pi), np.sin(eh + half_pi), np.cos(eh), np.sin(eh)
        corners = np.stack(
            [
                np.stack([ex + ((lat * cl) + (lon * c)), ey + ((lat * sl) + (lon * s))], axis=-1)
                for lon, lat in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))
            ],
            axis=1,
        )
        boxes = shapely.polygons(corners)
        near = np.zeros(len(idx), dtype=bool)
        for corridor in corridors:
            near |= shapely.distance(corridor, boxes) <= margin
        ok[idx[near]] = False
    return ok


def reactive_objects(objects: TrackedObjects, rollout: IDMRollout) -> TrackedObjects:
    """The scorer's observation (``simulate_environment``): step 0 = the current frame as is (every object);
    steps 1..40: the IDM rollout's vehicles and the log replay of every other type; steps 41..50 empty.
    Objects never present are dropped (e.g. vehicles that only appear after the current frame)."""
    O = len(objects)
    present = np.zeros((O, NUM_OBS_STEPS), dtype=bool)
    poses = np.zeros((O, NUM_OBS_STEPS, 3))
    vels = np.zeros((O, NUM_OBS_STEPS, 2))
    n = NUM_SIM_STEPS + 1
    present[:, 0] = objects.present[:, 0]
    poses[:, 0] = objects.poses[:, 0]
    vels[:, 0] = objects.velocities[:, 0]
    veh = {tok: i for i, tok in enumerate(rollout.tokens)}
    for o in range(O):
        if objects.types[o] == "VEHICLE":
            i = veh.get(objects.tokens[o])
            if i is not None:
                present[o, 1:n] = rollout.present[i, 1:]
                poses[o, 1:n] = rollout.poses[i, 1:]
                vels[o, 1:n] = rollout.velocities[i, 1:]
        else:
            present[o, 1:n] = objects.present[o, 1:n]
            poses[o, 1:n] = objects.poses[o, 1:n]
            vels[o, 1:n] = objects.velocities[o, 1:n]
    keep = np.flatnonzero(present.any(axis=1))
    return TrackedObjects(
        [objects.tokens[i] for i in keep],
        [objects.types[i] for i in keep],
        present[keep],
        poses[keep],
        vels[keep],
        objects.sizes[keep],
    )


def current_vehicles(objects: TrackedObjects) -> Tuple[List[str], np.ndarray, np.ndarray, np.ndarray]:
    """(tokens, poses (V, 3), sizes (V, 3), velocities (V, 2)) of the VEHICLEs present at step 0, in order."""
    idx = [i for i in range(len(objects)) if objects.types[i] == "VEHICLE" and objects.present[i, 0]]
    return (
        [objects.tokens[i] for i in idx],
        objects.poses[idx, 0].reshape(-1, 3),
        objects.sizes[idx].reshape(-1, 3),
        objects.velocities[idx, 0].reshape(-1, 2),
    )
