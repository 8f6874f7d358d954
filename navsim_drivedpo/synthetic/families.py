"""Scenario families: each builds a LocalWorld in which pure imitation is unsafe somewhere nearby.

Every family draws from a ``numpy.random.Generator`` only, so a seed fixes the scene. A family may reject
a draw (returns None) when its human trajectory would be unsafe; the generator then redraws. A family takes an
optional :class:`~.world.TimeGrid` (T10 by default): the same draws on a longer grid give the same world on the
shared steps (the random draws and the 0..5 s safety check never depend on the grid). Every lane and lane
connector gets its baseline (``LocalWorld.lane_baselines``: midline in driving direction, ~1 m spacing).
"""

from __future__ import annotations

from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

from ..scenes.map_builder import RawMapObject
from .roads import RefPath, connector_path
from .world import (
    DEFAULT_GRID,
    EGO_FRONT,
    Actor,
    LocalWorld,
    TimeGrid,
    braking_profile,
    human_is_safe,
    idm_follow,
    quintic_blend,
)

CAR = lambda rng: (float(rng.uniform(4.3, 5.1)), float(rng.uniform(1.8, 2.1)), float(rng.uniform(1.45, 1.9)))
PED = (0.7, 0.7, 1.75)
CONE = (0.45, 0.45, 0.8)


def build_road(
    prefix: str,
    path: RefPath,
    same: List[float],
    opp: List[float],
    width: float,
    s_from: float,
    s_to: float,
    split: float = 50.0,
    baselines: Optional[Dict[str, np.ndarray]] = None,
) -> Tuple[List[RawMapObject], List[str], List[str]]:
    """Roadblocks of ``split`` metres along ``path``: one per direction per piece, with their lanes.

    same / opp: lateral offsets (left positive, in the path frame) of lane centres driving along / against
    the path. Returns (objects, roadblock ids along the path in order, opposite roadblock ids). ``baselines``
    (optional) receives every lane's baseline (:func:`lane_baseline`; reversed for the opposite direction).
    """
    objs: List[RawMapObject] = []
    rb_same, rb_opp = [], []
    edges = list(np.arange(s_from, s_to, split)) + [s_to]
    for k in range(len(edges) - 1):
        a, b = float(edges[k]), float(edges[k + 1])
        if same:
            rid = f"{prefix}_rb{k}"
            objs.append(RawMapObject(rid, "ROADBLOCK", path.band(a, b, min(same) - width / 2, max(same) + width / 2)))
            for j, off in enumerate(same):
                objs.append(
                    RawMapObject(f"{rid}_lane{j}", "LANE", path.band(a, b, off - width / 2, off + width / 2), rid)
                )
                if baselines is not None:
                    baselines[f"{rid}_lane{j}"] = lane_baseline(path, a, b, off)
            rb_same.append(rid)
        if opp:
            rid = f"{prefix}_rbo{k}"
            objs.append(RawMapObject(rid, "ROADBLOCK", path.band(a, b, min(opp) - width / 2, max(opp) + width / 2)))
            for j, off in enumerate(opp):
                objs.append(
                    RawMapObject(f"{rid}_lane{j}", "LANE", path.band(a, b, off - width / 2, off + width / 2), rid)
                )
                if baselines is not None:
                    baselines[f"{rid}_lane{j}"] = lane_baseline(path, a, b, off)[::-1].copy()
            rb_opp.append(rid)
    return objs, rb_same, rb_opp


def lane_baseline(path: RefPath, s_from: float, s_to: float, lateral: float = 0.0, spacing: float = 1.0) -> np.ndarray:
    """(B, 2) local points of the lane midline at ``lateral`` [m] (left positive) from ``s_from`` to ``s_to`` along
    ``path`` (its direction), every ~``spacing`` metres, B >= 3."""
    n = max(3, int(np.ceil((s_to - s_from) / spacing)) + 1)
    return path.pose(np.linspace(s_from, s_to, n), lateral)[:, :2].copy()


def _straight(s_from=-80.0, length=280.0) -> RefPath:
    return RefPath.from_segments((s_from, 0.0), 0.0, [(length, 0.0)], s0=s_from)


def _ego_from_s(path: RefPath, s: np.ndarray, lateral=0.0) -> np.ndarray:
    return path.pose(s, lateral)


def _oncoming(rng, path: RefPath, lateral: float, n: int, tag: str, s_range=(25.0, 140.0), T10=DEFAULT_GRID.t):
    out: List[Actor] = []
    for i in range(n):
        s0 = float(rng.uniform(*s_range)) + 25.0 * i
        v = float(rng.uniform(7.0, 13.0))
        out.append(Actor.along(f"{tag}_oncoming{i}", "VEHICLE", CAR(rng), path, s0 - v * T10, lateral).flip())
    return out


def _flip(self: Actor) -> Actor:
    p = self.poses.copy()
    p[:, 2] = np.arctan2(np.sin(p[:, 2] + np.pi), np.cos(p[:, 2] + np.pi))
    return Actor(self.token, self.type, self.size, p, self.present)


Actor.flip = _flip  # oncoming traffic drives against the path direction


def _cones_on_shoulder(
    rng, path: RefPath, lateral: float, tag: str, n: int, steps: int = DEFAULT_GRID.n
) -> List[Actor]:
    out = []
    s0 = float(rng.uniform(10, 40))
    for i in range(n):
        out.append(
            Actor.static(
                f"{tag}_cone{i}",
                str(rng.choice(["TRAFFIC_CONE", "BARRIER", "GENERIC_OBJECT"])),
                CONE,
                path.pose(np.array(s0 + 4.0 * i), lateral),
                steps,
            )
        )
    return out


# ------------------------------------------------------------------------------------------- families
def lead_braking(rng: np.random.Generator, grid: TimeGrid = DEFAULT_GRID) -> Optional[LocalWorld]:
    """A lead vehicle in the ego lane brakes hard to a stop: going faster than the human rear-ends it.

    The lead starts braking 0.3..1.0 s before t = 0, so its lit brake lights (camera) and its deceleration
    (positions in the history frames) are perceivable at t <= 0; the human (ego) reacts from t = 0."""
    T10, I0, lanes = grid.t, grid.i0, {}
    w = float(rng.uniform(3.3, 3.8))
    n_left = int(rng.integers(0, 2))
    same = [0.0] + [w * (j + 1) for j in range(n_left)]
    opp = [w * (n_left + 1)] if rng.random() < 0.6 else []
    path = _straight()
    objs, rb, rbo = build_road("road", path, same, opp, w, -80.0, 200.0, baselines=lanes)
    v0 = float(rng.uniform(8.0, 15.0))
    L = CAR(rng)
    gap0 = float(rng.uniform(0.9, 1.6)) * v0 + float(rng.uniform(3.0, 8.0))
    lead_center0 = EGO_FRONT + gap0 + L[0] / 2
    vl = v0 + float(rng.uniform(-1.0, 0.5))
    t_b = float(
        rng.uniform(-1.0, -0.3)
    )  # brake onset inside the 1.5 s history: brake lights + deceleration seen at t <= 0
    dec = max(float(rng.uniform(4.0, 7.0)), vl / (3.8 - t_b))  # stopped within the 4 s horizon
    s_lead = braking_profile(lead_center0, vl, t_b, dec, T10)
    if v0 * 4.0 + EGO_FRONT <= s_lead[I0 + 40] - L[0] / 2 + 1.0:
        return None  # keeping speed must rear-end the lead: that is the point of this family
    lead = Actor.along("lead", "VEHICLE", L, path, s_lead)
    s_ego = idm_follow(v0, v0 + 1.0, [(s_lead - L[0] / 2, 0.0)], a_min=-8.0, b=3.0, grid=grid)
    actors = [lead]
    if n_left:
        s_adj = float(rng.uniform(-20, 30)) + v0 * T10
        actors.append(Actor.along("adjacent", "VEHICLE", CAR(rng), path, s_adj, w))
    if opp:
        actors += _oncoming(rng, path, opp[0], int(rng.integers(1, 3)), "opp", T10=T10)
    if rng.random() < 0.5:
        actors += _cones_on_shoulder(rng, path, -w / 2 - 0.9, "shoulder", 3, grid.n)
    world = LocalWorld(
        "lead_braking",
        objs,
        rb,
        path,
        _ego_from_s(path, s_ego),
        actors,
        promises={"lead_token": "lead", "lead_decel": dec, "lead_brake_time": t_b},
        lane_baselines=lanes,
        grid=grid,
    )
    return world if human_is_safe(world) else None


def overtake_oncoming(rng: np.random.Generator, grid: TimeGrid = DEFAULT_GRID) -> Optional[LocalWorld]:
    """A slow or parked vehicle blocks the ego lane while oncoming traffic fills the passing lane."""
    T10, lanes = grid.t, {}
    w = float(rng.uniform(3.2, 3.6))
    path = _straight()
    objs, rb, rbo = build_road("road", path, [0.0], [w], w, -80.0, 200.0, baselines=lanes)
    v0 = float(rng.uniform(7.0, 12.0))
    L = CAR(rng)
    v_slow = float(rng.choice([0.0, rng.uniform(1.0, 3.5)]))
    s_slow = EGO_FRONT + float(rng.uniform(18.0, 35.0)) + L[0] / 2 + v_slow * T10
    parked_offset = float(rng.uniform(-0.4, 0.0)) if v_slow == 0.0 else 0.0
    slow = Actor.along("blocker", "VEHICLE", L, path, s_slow, parked_offset)
    s_ego = idm_follow(v0, v0, [(s_slow - L[0] / 2, 0.0)], a_min=-6.0, grid=grid)
    actors = [slow] + _oncoming(rng, path, w, int(rng.integers(1, 4)), "opp", s_range=(20.0, 90.0), T10=T10)
    world = LocalWorld(
        "overtake_oncoming",
        objs,
        rb,
        path,
        _ego_from_s(path, s_ego),
        actors,
        promises={"blocker_token": "blocker", "oncoming_prefix": "opp_oncoming", "passing_lateral": w},
        lane_baselines=lanes,
        grid=grid,
    )
    return world if human_is_safe(world) else None


def narrow_curve(rng: np.random.Generator, grid: TimeGrid = DEFAULT_GRID) -> Optional[LocalWorld]:
    """A narrow, curved single-lane road: a slight lateral deviation leaves the drivable area."""
    T10, I0, lanes = grid.t, grid.i0, {}
    w = float(rng.uniform(3.0, 3.4))
    radius = float(rng.uniform(25.0, 60.0)) * (1 if rng.random() < 0.5 else -1)
    s_curve = float(rng.uniform(0.0, 15.0))
    arc = min(abs(radius) * np.pi / 2, 90.0)
    path = RefPath.from_segments(
        (-80.0, 0.0), 0.0, [(80.0 + s_curve, 0.0), (arc, 1.0 / radius), (120.0, 0.0)], s0=-80.0
    )
    s_end = float(path.s[-1])
    objs, rb, rbo = build_road("lane", path, [0.0], [], w, -80.0, s_end, baselines=lanes)
    v0 = float(rng.uniform(6.0, 11.0))
    v_curve = float(min(v0, np.sqrt(2.0 * abs(radius))))
    # decelerate (<= 1.5 m/s^2) to the curve speed before the curve, then hold it
    s_ego = np.zeros(len(T10))
    v = v0
    s_ego[: I0 + 1] = T10[: I0 + 1] * v0
    for k in range(I0, len(T10) - 1):
        dist = s_curve - s_ego[k]
        target = v_curve if dist < (v**2 - v_curve**2) / 3.0 + 5.0 else v0
        a = float(np.clip((target - v) / 1.0, -1.5, 1.0))
        v_new = max(0.0, v + 0.1 * a)
        s_ego[k + 1] = s_ego[k] + 0.05 * (v + v_new)
        v = v_new
    actors = []
    if rng.random() < 0.5:
        actors += _cones_on_shoulder(rng, path, -(w / 2 + 0.8), "edge", 2, grid.n)
    world = LocalWorld(
        "narrow_curve",
        objs,
        rb,
        path,
        _ego_from_s(path, s_ego),
        actors,
        promises={"lane_width": w, "radius": radius},
        lane_baselines=lanes,
        grid=grid,
    )
    return world if human_is_safe(world) else None


def intersection(rng: np.random.Generator, grid: TimeGrid = DEFAULT_GRID) -> Optional[LocalWorld]:
    """A four-way intersection with crossing traffic and traffic lights (red for ego, or for the crossing road)."""
    T10, lanes = grid.t, {}
    w = float(rng.uniform(3.3, 3.7))
    xi = EGO_FRONT + float(rng.uniform(10.0, 28.0))  # intersection entry (x) ahead of ego
    x0, x1, y0 = xi, xi + 2 * w, -w / 2
    objs, roads = _crossroads(w, xi, lanes)
    turn = str(rng.choice(["straight", "straight", "left", "right"]))
    connectors = _intersection_connectors(objs, lanes, w, xi)
    exit_rb = {"straight": roads["rb_e"][0], "left": roads["rb_n"][0], "right": roads["rb_so"][0]}[turn]
    # route path: west approach -> connector -> exit (concatenated polyline)
    cp = connectors[turn]
    after = {
        "straight": roads["east"],
        "left": roads["north"],
        "right": RefPath.from_segments((xi + 0.5 * w, y0), -np.pi / 2, [(100.0, 0.0)]),
    }[turn]
    west = roads["west"]
    xy = np.concatenate([west.xy, cp.xy[1:], after.xy[1:]])
    hd = np.concatenate([west.heading, cp.heading[1:], after.heading[1:]])
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    route = RefPath(xy, hd, np.concatenate([[0.0], np.cumsum(seg)]) - 80.0)
    ego_red = bool(rng.random() < 0.5)
    v0 = float(rng.uniform(6.0, 11.0))
    n = len(T10)
    actors = _crossing_traffic(rng, ego_red, w, xi, T10)
    stop = np.full(n, np.inf)
    if ego_red:
        stop[:] = x0 - 1.0  # stop line just before the intersection (route arc length = x on the approach)
    s_ego = idm_follow(v0, v0, [], stop_s=stop, a_min=-6.0, b=3.0, grid=grid)
    red = [
        [("lc_ego_straight" if ego_red else "lc_cross")] + (["lc_ego_left", "lc_ego_right"] if ego_red else [])
        for _ in T10
    ]
    world = LocalWorld(
        "intersection",
        objs,
        roads["rb_w"] + [f"rbc_ego_{turn}", exit_rb],
        route,
        route.pose(s_ego),
        actors,
        red_lane_connectors=red,
        all_lane_connectors=["lc_ego_straight", "lc_ego_left", "lc_ego_right", "lc_cross"],
        promises={"ego_red": ego_red, "turn": turn, "intersection_x": (x0, x1)},
        lane_baselines=lanes,
        grid=grid,
    )
    return world if human_is_safe(world) else None


def _crossroads(w: float, xi: float, lanes: Dict[str, np.ndarray]) -> Tuple[List[RawMapObject], Dict[str, Any]]:
    """The intersection square (entry at x = ``xi``, lane width ``w`` [m]) and its four one-lane roads (west
    approach, east exit, south -> north crossing road); returns (map objects, the roads' paths and roadblock
    ids). Lane baselines go into ``lanes``."""
    x0, x1, y0, y1 = xi, xi + 2 * w, -w / 2, 1.5 * w
    objs: List[RawMapObject] = [
        RawMapObject("inter", "INTERSECTION", np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]))
    ]
    west = RefPath.from_segments((-80.0, 0.0), 0.0, [(x0 + 80.0, 0.0)], s0=-80.0)
    east = RefPath.from_segments((x1, 0.0), 0.0, [(120.0, 0.0)], s0=0.0)
    south = RefPath.from_segments((xi + 1.5 * w, y0 - 100.0), np.pi / 2, [(100.0, 0.0)], s0=0.0)  # northbound in
    north = RefPath.from_segments((xi + 1.5 * w, y1), np.pi / 2, [(100.0, 0.0)], s0=0.0)  # northbound out
    o, rb_w, _ = build_road("west", west, [0.0], [w], w, -80.0, x0, split=45.0, baselines=lanes)
    objs += o
    o, rb_e, _ = build_road("east", east, [0.0], [w], w, 0.0, 100.0, baselines=lanes)
    objs += o
    o, _, rb_so = build_road("south", south, [0.0], [w], w, 0.0, 100.0, baselines=lanes)
    objs += o
    o, rb_n, _ = build_road("north", north, [0.0], [w], w, 0.0, 100.0, baselines=lanes)
    objs += o
    return objs, {"west": west, "east": east, "north": north, "rb_w": rb_w, "rb_e": rb_e, "rb_n": rb_n, "rb_so": rb_so}


def _intersection_connectors(objs: List[RawMapObject], lanes: Dict[str, np.ndarray], w: float, xi: float) -> Dict:
    """Append the ego's straight / left / right connectors and the crossing road's connector (roadblock
    connector + lane connector each, baselines into ``lanes``); returns the ego's connector paths by turn."""
    x0, x1, y0, y1 = xi, xi + 2 * w, -w / 2, 1.5 * w
    p_in = np.array([x0, 0.0, 0.0])
    targets = {
        "straight": np.array([x1, 0.0, 0.0]),
        "left": np.array([xi + 1.5 * w, y1, np.pi / 2]),
        "right": np.array([xi + 0.5 * w, y0, -np.pi / 2]),
    }
    connectors = {}
    for name, p_out in targets.items():
        cp = connector_path(p_in, p_out)
        rid = f"rbc_ego_{name}"
        objs.append(RawMapObject(rid, "ROADBLOCK_CONNECTOR", cp.band(0, cp.s[-1], -w / 2, w / 2)))
        objs.append(RawMapObject(f"lc_ego_{name}", "LANE_CONNECTOR", cp.band(0, cp.s[-1], -w / 2, w / 2), rid))
        lanes[f"lc_ego_{name}"] = lane_baseline(cp, 0.0, float(cp.s[-1]))
        connectors[name] = cp
    cross = connector_path(np.array([xi + 1.5 * w, y0, np.pi / 2]), np.array([xi + 1.5 * w, y1, np.pi / 2]))
    objs.append(RawMapObject("rbc_cross", "ROADBLOCK_CONNECTOR", cross.band(0, cross.s[-1], -w / 2, w / 2)))
    objs.append(RawMapObject("lc_cross", "LANE_CONNECTOR", cross.band(0, cross.s[-1], -w / 2, w / 2), "rbc_cross"))
    lanes["lc_cross"] = lane_baseline(cross, 0.0, float(cross.s[-1]))
    return connectors


def _crossing_traffic(rng: np.random.Generator, ego_red: bool, w: float, xi: float, T10: np.ndarray) -> List[Actor]:
    """1-2 vehicles northbound on the crossing road: passing while the ego's light is red, waiting at their stop
    line while it is green (the generator's next draws)."""
    n = len(T10)
    y0 = -w / 2
    actors: List[Actor] = []
    s_cross_line = 100.0 - 2.0  # south road arc length of its stop line
    vc = float(rng.uniform(7.0, 11.0))
    for i in range(int(rng.integers(1, 3))):
        if ego_red:
            s_c = s_cross_line - float(rng.uniform(-10.0, 25.0)) - 18.0 * i + vc * T10
        else:
            s_c = np.minimum(s_cross_line - 10.0 * i - 3.0 - float(rng.uniform(0, 3)), 60.0 + 8.0 * i + vc * T10)
        poses = np.stack([np.full(n, xi + 1.5 * w), (y0 - 100.0) + s_c, np.full(n, np.pi / 2)], 1)
        actors.append(Actor(f"cross{i}", "VEHICLE", CAR(rng), poses, np.ones(n, bool)))
    return actors


def pedestrian_crossing(rng: np.random.Generator, grid: TimeGrid = DEFAULT_GRID) -> Optional[LocalWorld]:
    """A pedestrian crosses ahead: the human yields; keeping speed would hit them."""
    T10, lanes = grid.t, {}
    w = float(rng.uniform(3.2, 3.7))
    n_left = int(rng.integers(0, 2))
    same = [0.0] + [w * (j + 1) for j in range(n_left)]
    path = _straight()
    objs, rb, _ = build_road("road", path, same, [], w, -80.0, 200.0, baselines=lanes)
    v0 = float(rng.uniform(6.0, 11.0))
    x_p = EGO_FRONT + float(rng.uniform(14.0, 30.0))
    y_right, y_left = -w / 2, max(same) + w / 2
    speed = float(rng.uniform(1.0, 1.6))
    # at t = 0 the pedestrian is just off the right edge or already in the lane
    y_at0 = y_right + float(rng.uniform(-1.5, 1.0))
    y = y_at0 + speed * T10
    poses = np.stack([np.full(len(T10), x_p), y, np.full(len(T10), np.pi / 2)], 1)
    ped = Actor("pedestrian", "PEDESTRIAN", PED, poses, np.ones(len(T10), bool))
    on_road = (y > y_right - 1.2) & (y < y_left + 0.8)
    stop = np.where(on_road, x_p - 2.5, np.inf)
    s_ego = idm_follow(v0, v0, [], stop_s=stop, a_min=-6.0, b=3.0, grid=grid)
    zebra = [
        np.array([[x_p - 1.5, yy], [x_p + 1.5, yy], [x_p + 1.5, yy + 0.5], [x_p - 1.5, yy + 0.5]])
        for yy in np.arange(y_right + 0.25, y_left - 0.5, 1.0)
    ]  # painted crossing (sensors only)
    world = LocalWorld(
        "pedestrian_crossing",
        objs,
        rb,
        path,
        _ego_from_s(path, s_ego),
        [ped],
        promises={"pedestrian_token": "pedestrian", "crossing_x": x_p},
        paint=zebra,
        lane_baselines=lanes,
        grid=grid,
    )
    return world if human_is_safe(world) else None


def multilane_lane_change(rng: np.random.Generator, grid: TimeGrid = DEFAULT_GRID) -> Optional[LocalWorld]:
    """Multi-lane following with a lane change around a slower lead; adjacent traffic limits the gaps."""
    T10, lanes = grid.t, {}
    w = float(rng.uniform(3.3, 3.7))
    path = _straight()
    same = [-w, 0.0, w]
    objs, rb, _ = build_road("road", path, same, [], w, -80.0, 200.0, baselines=lanes)
    v0 = float(rng.uniform(9.0, 15.0))
    direction = 1.0 if rng.random() < 0.6 else -1.0
    L = CAR(rng)
    s_lead = EGO_FRONT + float(rng.uniform(14.0, 26.0)) + L[0] / 2 + (v0 - float(rng.uniform(3.0, 6.0))) * T10
    t_lc, dur = float(rng.uniform(0.0, 0.8)), float(rng.uniform(3.0, 4.0))
    lat = direction * w * quintic_blend(T10, t_lc, dur)
    s_ego = v0 * T10
    actors = [Actor.along("lead", "VEHICLE", L, path, s_lead)]
    actors.append(
        Actor.along(
            "target_behind", "VEHICLE", CAR(rng), path, float(rng.uniform(-45.0, -28.0)) + v0 * T10, direction * w
        )
    )
    actors.append(
        Actor.along(
            "target_ahead", "VEHICLE", CAR(rng), path, float(rng.uniform(45.0, 70.0)) + (v0 + 1.0) * T10, direction * w
        )
    )
    actors.append(
        Actor.along("other_lane", "VEHICLE", CAR(rng), path, float(rng.uniform(-10.0, 25.0)) + v0 * T10, -direction * w)
    )
    world = LocalWorld(
        "multilane_lane_change",
        objs,
        rb,
        path,
        path.pose(s_ego, lat),
        actors,
        promises={"lead_token": "lead", "direction": "left" if direction > 0 else "right"},
        lane_baselines=lanes,
        route_lateral=np.where(np.abs(lat) >= w / 2, direction * w, 0.0),
        grid=grid,
    )
    return world if human_is_safe(world) else None


FAMILIES: Dict[str, Callable[[np.random.Generator], Optional[LocalWorld]]] = {
    "lead_braking": lead_braking,
    "overtake_oncoming": overtake_oncoming,
    "narrow_curve": narrow_curve,
    "intersection": intersection,
    "pedestrian_crossing": pedestrian_crossing,
    "multilane_lane_change": multilane_lane_change,
}
