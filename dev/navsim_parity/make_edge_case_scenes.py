#!/usr/bin/env python3
"""Write the hand-made edge-case scenes (``pdm-scene/1`` JSON) used for NAVSIM parity tests.

Deterministic: no randomness, fixed parameters; re-running rewrites byte-identical files.

    python dev/navsim_parity/make_edge_case_scenes.py --out tests/fixtures/scenes_json

Every scene is built in a local road frame (u along the road, v to the left, metres) and placed in the global
frame by an origin and a rotation (UTM-like origins around x ~ 664000, y ~ 3997000 for most scenes).
Lanes are 3.5 m wide unless said otherwise; lanes lie inside their roadblocks, lane connectors inside the
intersection. The reference trajectory is a plausible stand-in for PDM-Closed (51 states at 0.1 s, state 0 at
the ego rear axle); the fixtures score it through NAVSIM exactly as a cached PDM-Closed plan.
Only numpy is needed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

PACIFICA = {
    "vehicle_name": "pacifica",
    "vehicle_type": "gen1",
    "width": 1.1485 * 2.0,
    "front_length": 4.049,
    "rear_length": 1.127,
    "wheel_base": 3.089,
    "cog_position_from_rear_axle": 1.67,
    "height": 1.777,
}
REAR_AXLE_TO_CENTER = 1.461
LANE_W = 3.5
BASE_TIME_US = 1630000000123456  # not a multiple of 100000: exercises NAVSIM's microsecond truncation


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class Frame:
    """Local road frame -> global frame (origin, rotation theta)."""

    def __init__(self, x0: float, y0: float, theta: float):
        self.x0, self.y0, self.theta = float(x0), float(y0), float(theta)
        self.c, self.s = math.cos(theta), math.sin(theta)

    def pt(self, u: float, v: float) -> Tuple[float, float]:
        return (self.x0 + self.c * u - self.s * v, self.y0 + self.s * u + self.c * v)

    def heading(self, h: float) -> float:
        return wrap(h + self.theta)

    def vec(self, vu: float, vv: float) -> Tuple[float, float]:
        return (self.c * vu - self.s * vv, self.s * vu + self.c * vv)

    def ring(self, pts_local: Sequence[Tuple[float, float]]) -> List[List[float]]:
        return [list(self.pt(u, v)) for (u, v) in pts_local]


def rect(u0: float, u1: float, v0: float, v1: float) -> List[Tuple[float, float]]:
    return [(u0, v0), (u1, v0), (u1, v1), (u0, v1)]  # counter-clockwise


# ------------------------------------------------------------------------------------------------------
# paths and profiles
# ------------------------------------------------------------------------------------------------------


class Path:
    """Dense local polyline with arc-length parametrisation; s = 0 at ``s0_point_index``-interpolated origin."""

    def __init__(self, pts: np.ndarray, s_origin: float = 0.0):
        pts = np.asarray(pts, dtype=np.float64)
        d = np.hypot(*np.diff(pts, axis=0).T)
        keep = np.concatenate([[True], d > 1e-9])
        pts = pts[keep]
        d = np.hypot(*np.diff(pts, axis=0).T)
        self.pts = pts
        self.s = np.concatenate([[0.0], np.cumsum(d)]) - s_origin
        tang = np.gradient(pts, self.s, axis=0)
        self.h = np.unwrap(np.arctan2(tang[:, 1], tang[:, 0]))

    def pose(self, s: float) -> Tuple[float, float, float]:
        u = float(np.interp(s, self.s, self.pts[:, 0]))
        v = float(np.interp(s, self.s, self.pts[:, 1]))
        h = float(np.interp(s, self.s, self.h))
        return u, v, h


def straight_path(
    v: float, u_origin: float = 0.0, u_from: float = -40.0, u_to: float = 200.0, step: float = 0.25
) -> Path:
    """Straight line at lateral offset v; s = 0 at u = u_origin (the ego rear axle)."""
    u = np.arange(u_from, u_to + 1e-9, step)
    return Path(np.stack([u, np.full_like(u, v)], axis=1), s_origin=u_origin - u_from)


def lane_change_path(v_from: float, v_to: float, u_start: float, u_len: float, u_to: float = 200.0) -> Path:
    u = np.arange(-40.0, u_to + 1e-9, 0.25)
    x = np.clip((u - u_start) / u_len, 0.0, 1.0)
    blend = x * x * x * (10 - 15 * x + 6 * x * x)  # smootherstep
    return Path(np.stack([u, v_from + (v_to - v_from) * blend], axis=1), s_origin=40.0)


def arc_road_centerline(v_lat: float, u_curve: float, radius: float, sweep: float, u_from=-60.0, step=0.25):
    """Straight along +u until u_curve, then a left arc of ``radius`` (centre at (u_curve, radius)),
    then straight again. ``v_lat`` = lateral offset from the road centre line (left positive)."""
    pts = []
    for u in np.arange(u_from, u_curve, step):
        pts.append((u, v_lat))
    r = radius - v_lat
    n = int(math.ceil(radius * sweep / step))
    for k in range(n + 1):
        a = sweep * k / n
        pts.append((u_curve + r * math.sin(a), radius - r * math.cos(a)))
    ue, ve = pts[-1]
    for k in range(1, 200):
        pts.append((ue + k * step * math.cos(sweep), ve + k * step * math.sin(sweep)))
    return np.array(pts)


def distance_profile(v0: float, phases: Sequence[Tuple[float, float]], times: np.ndarray):
    """Piecewise constant acceleration: phases = [(duration, accel), ...]; speed clipped at 0.
    Returns s(t), v(t), a(t) at ``times`` (integrated on a 1 ms grid)."""
    dt = 1e-3
    tmax = float(times[-1]) + dt
    n = int(round(tmax / dt)) + 2
    tt = np.arange(n) * dt
    acc = np.zeros(n)
    t_edge = 0.0
    for dur, a in phases:  # each phase overrides from its start on; zero after the last one
        acc[tt >= t_edge - 1e-12] = a
        t_edge += dur
    acc[tt >= t_edge - 1e-12] = 0.0
    v = np.empty(n)
    s = np.empty(n)
    v[0], s[0] = v0, 0.0
    a_eff = acc.copy()
    for i in range(1, n):
        vi = v[i - 1] + acc[i - 1] * dt
        if vi < 0.0:
            vi = 0.0
            a_eff[i - 1] = 0.0
        v[i] = vi
        s[i] = s[i - 1] + 0.5 * (v[i - 1] + vi) * dt
    idx = np.clip(np.round(times / dt).astype(int), 0, n - 1)
    a_out = np.where(v[idx] > 0.0, a_eff[idx], 0.0)
    return s[idx], v[idx], a_out


def reference_states(
    frame: Frame,
    path: Path,
    v0: float,
    phases,
    n: int = 51,
    dt: float = 0.1,
    s_fn: Optional[Callable[[np.ndarray], Tuple[np.ndarray, np.ndarray, np.ndarray]]] = None,
):
    times = np.arange(n) * dt
    if s_fn is None:
        s, v, a = distance_profile(v0, phases, times)
    else:
        s, v, a = s_fn(times)
    states = []
    for i in range(n):
        u, vv, h = path.pose(float(s[i]))
        x, y = frame.pt(u, vv)
        states.append([x, y, frame.heading(h), float(v[i]), 0.0, float(a[i]), 0.0, 0.0])
    return states


def centerline_from_path(frame: Frame, path: Path, s_from=-20.0, s_to=150.0, step=1.0):
    out = []
    for s in np.arange(s_from, s_to + 1e-9, step):
        u, v, h = path.pose(float(s))
        x, y = frame.pt(u, v)
        out.append([x, y, frame.heading(h)])
    return out


# ------------------------------------------------------------------------------------------------------
# objects
# ------------------------------------------------------------------------------------------------------

AGENT_TYPES = ("VEHICLE", "PEDESTRIAN", "BICYCLE")
SIZES = {
    "VEHICLE": (4.8, 2.0, 1.7),
    "PEDESTRIAN": (0.6, 0.6, 1.75),
    "BICYCLE": (1.8, 0.6, 1.6),
    "TRAFFIC_CONE": (0.4, 0.4, 0.8),
    "BARRIER": (4.0, 0.6, 1.0),
    "GENERIC_OBJECT": (1.0, 1.0, 0.5),
    "CZONE_SIGN": (0.6, 0.3, 1.2),
}


class Obj:
    """Object with a local-frame motion ``fn(t) -> (u, v, h, vu, vv)`` and a presence rule."""

    def __init__(self, token: str, typ: str, fn, present=None, size=None):
        self.token, self.typ, self.fn = token, typ, fn
        self.present = present or (lambda t: True)
        self.size = size or SIZES[typ]

    def at(self, frame: Frame, t: float) -> Optional[Dict]:
        if not self.present(t):
            return None
        u, v, h, vu, vv = self.fn(t)
        x, y = frame.pt(u, v)
        if self.typ in AGENT_TYPES:
            gvx, gvy = frame.vec(vu, vv)
        else:
            gvx, gvy = 0.0, 0.0
        length, width, height = self.size
        return {
            "token": self.token,
            "type": self.typ,
            "x": x,
            "y": y,
            "heading": frame.heading(h),
            "length": length,
            "width": width,
            "height": height,
            "vx": gvx,
            "vy": gvy,
        }


def const_vel(u0, v0, vu, vv=0.0, h=None):
    hh = math.atan2(vv, vu) if h is None else h

    def fn(t):
        return (u0 + vu * t, v0 + vv * t, hh, vu, vv)

    return fn


def parked(u0, v0, h=0.0):
    return lambda t: (u0, v0, h, 0.0, 0.0)


def times_present(ts: Sequence[float]):
    keys = {round(t, 6) for t in ts}
    return lambda t: round(t, 6) in keys


def window(t0: float, t1: float):
    return lambda t: t0 - 1e-9 <= t <= t1 + 1e-9


def frames_for(frame: Frame, objs: Sequence[Obj], interval: float):
    n = int(round(5.0 / interval)) + 1
    frames = []
    for k in range(n):
        t = round(k * interval, 10)
        frames.append([o for o in (ob.at(frame, t) for ob in objs) if o is not None])
    return frames


# ------------------------------------------------------------------------------------------------------
# map helpers
# ------------------------------------------------------------------------------------------------------


def poly(token, layer, frame: Frame, pts_local, roadblock_id=None):
    d = {"token": token, "layer": layer, "exterior": frame.ring(pts_local)}
    if roadblock_id is not None:
        d["roadblock_id"] = roadblock_id
    return d


def straight_block(frame, rb, u0, u1, lanes: Sequence[Tuple[str, float, float]], layer="ROADBLOCK", lane_layer="LANE"):
    """One roadblock covering [u0,u1] x [min v, max v] of its lanes and the lanes themselves."""
    vmin = min(l[1] for l in lanes)
    vmax = max(l[2] for l in lanes)
    out = [poly(rb, layer, frame, rect(u0, u1, vmin, vmax))]
    for tok, a, b in lanes:
        out.append(poly(tok, lane_layer, frame, rect(u0, u1, a, b), roadblock_id=rb))
    return out


def ego_block(frame: Frame, u: float, v: float, h_local: float, speed: float, accel: float, time_us: int):
    x, y = frame.pt(u, v)
    return {
        "time_us": int(time_us),
        "rear_axle": {"x": x, "y": y, "heading": frame.heading(h_local)},
        "velocity": {"x": float(speed), "y": 0.0},
        "acceleration": {"x": float(accel), "y": 0.0},
        "tire_steering_angle": 0.0,
        "angular_velocity": 0.0,
        "angular_acceleration": 0.0,
        "tire_steering_rate": 0.0,
    }


def scene_dict(
    name, description, ego, map_polys, route_rbs, route_lanes, centerline, frames, interval, ref_states, red_lcs=None
):
    n_tl = 51
    red = [list(red_lcs or []) for _ in range(n_tl)]
    return {
        "format": "pdm-scene/1",
        "name": name,
        "description": description,
        "ego": ego,
        "vehicle": dict(PACIFICA),
        "map": {"radius": 100.0, "polygons": map_polys},
        "route": {"roadblock_ids": list(route_rbs), "lane_ids": list(route_lanes)},
        "centerline": centerline,
        "traffic_lights": {"interval_s": 0.1, "red_lane_connector_ids": red},
        "tracked_objects": {"interval_s": interval, "frames": frames},
        "reference_trajectory": {
            "interval_s": 0.1,
            "columns": ["x", "y", "heading", "vx", "vy", "ax", "ay", "tire_steering_angle"],
            "states": ref_states,
        },
    }


def two_lane_same_dir(frame, prefix, u0, u1):
    return straight_block(
        frame, f"rb_{prefix}", u0, u1, [(f"lane_{prefix}_right", -LANE_W, 0.0), (f"lane_{prefix}_left", 0.0, LANE_W)]
    )


# ------------------------------------------------------------------------------------------------------
# scenes
# ------------------------------------------------------------------------------------------------------


def scene_straight_3lane_lead(idx):
    fr = Frame(664210.37, 3997345.81, 0.6)
    t_us = BASE_TIME_US + idx * 1000003
    lanes_a = [("lane_a_right", -5.25, -1.75), ("lane_a_mid", -1.75, 1.75), ("lane_a_left", 1.75, 5.25)]
    lanes_b = [("lane_b_right", -5.25, -1.75), ("lane_b_mid", -1.75, 1.75), ("lane_b_left", 1.75, 5.25)]
    polys = []
    polys += straight_block(fr, "rb_a", -80.0, 60.0, lanes_a)
    polys += straight_block(fr, "rb_b", 60.0, 220.0, lanes_b)
    polys.append(poly("carpark_east", "CARPARK_AREA", fr, rect(0.0, 40.0, -18.0, -5.25)))
    polys.append(poly("walkway_south", "WALKWAYS", fr, rect(-80.0, 220.0, -8.25, -5.25)))
    polys.append(poly("crosswalk_1", "CROSSWALK", fr, rect(45.0, 49.0, -5.25, 5.25)))
    polys += straight_block(fr, "rb_far", 260.0, 360.0, [("lane_far", -1.75, 1.75)])  # outside the 100 m box
    polys.append(poly("carpark_far", "CARPARK_AREA", fr, rect(-300.0, -250.0, -40.0, -10.0)))
    path = straight_path(0.0)
    objs = [
        Obj("veh_lead", "VEHICLE", const_vel(25.0, 0.0, 8.0)),
        Obj("veh_left_overtake", "VEHICLE", const_vel(-8.0, 3.5, 12.0)),
        Obj("veh_right", "VEHICLE", const_vel(10.0, -3.5, 9.0)),
        Obj("ped_walkway", "PEDESTRIAN", const_vel(15.0, -6.8, 1.3)),
    ]
    ref = reference_states(fr, path, 10.0, [(5.0, -0.4)])
    return scene_dict(
        "straight_3lane_lead",
        "Straight 3-lane road (two roadblocks sharing an edge), ego in the middle lane at 10 m/s, lead vehicle "
        "25 m ahead at 8 m/s, traffic in both side lanes, pedestrian on the walkway, a carpark on the right, "
        "walkway/crosswalk layers (ignored) and a roadblock + carpark outside the 100 m box.",
        ego_block(fr, 0.0, 0.0, 0.0, 10.0, -0.4, t_us),
        polys,
        ["rb_a", "rb_b"],
        [l[0] for l in lanes_a] + [l[0] for l in lanes_b],
        centerline_from_path(fr, path),
        frames_for(fr, objs, 0.1),
        0.1,
        ref,
    )


def scene_stopped_ego(idx):
    fr = Frame(664532.08, 3996871.44, -2.3)
    t_us = BASE_TIME_US + idx * 1000003
    polys = two_lane_same_dir(fr, "s", -80.0, 150.0)
    path = straight_path(-1.75)

    def lead_fn(t):  # stopped until 3.0 s, then pulls away at 1.5 m/s^2
        tt = max(0.0, t - 3.0)
        return (11.0 + 0.75 * tt * tt, -1.75, 0.0, 1.5 * tt, 0.0)

    objs = [
        Obj("veh_queue_lead", "VEHICLE", lead_fn),
        Obj("veh_left_passing", "VEHICLE", const_vel(-20.0, 1.75, 10.0)),
        Obj("veh_behind_stopped", "VEHICLE", parked(-6.2, -1.75)),
    ]
    ref = reference_states(fr, path, 0.0, [])
    return scene_dict(
        "stopped_ego",
        "Ego stopped (velocity 0) in a queue behind a stopped vehicle that pulls away at 3.0 s; a vehicle passes "
        "in the left lane; a stopped vehicle 2.7 m behind (reversing into it is at fault: STOPPED_TRACK). Tracks at "
        "0.5 s (11 frames). Reference stands still.",
        ego_block(fr, 0.0, -1.75, 0.0, 0.0, 0.0, t_us),
        polys,
        ["rb_s"],
        ["lane_s_right", "lane_s_left"],
        centerline_from_path(fr, path),
        frames_for(fr, objs, 0.5),
        0.5,
        ref,
    )


def scene_reverse_candidates(idx):
    fr = Frame(663874.92, 3997702.15, 1.1)
    t_us = BASE_TIME_US + idx * 1000003
    polys = [poly("carpark_lot", "CARPARK_AREA", fr, rect(-45.0, 45.0, -16.0, 16.0))]
    polys += straight_block(fr, "rb_aisle", -60.0, 60.0, [("lane_aisle_fwd", -3.0, 0.0), ("lane_aisle_bwd", 0.0, 3.0)])
    path = straight_path(-1.5)
    objs = [
        Obj("veh_behind_creeping", "VEHICLE", const_vel(-5.5, -1.5, 0.2)),
        Obj("veh_parked_left", "VEHICLE", parked(-6.0, 5.8, math.pi / 2)),
        Obj("veh_parked_right", "VEHICLE", parked(6.0, -5.8, -math.pi / 2)),
        Obj("ped_aisle", "PEDESTRIAN", const_vel(18.0, 2.0, -0.8)),
    ]
    ref = reference_states(fr, path, 0.3, [(2.0, 0.5), (3.0, 0.0)])
    return scene_dict(
        "reverse_candidates",
        "Carpark aisle, ego creeping at 0.3 m/s; a vehicle creeps up behind at 0.2 m/s (2 m gap), so reversing "
        "candidates hit a moving track from behind (ACTIVE_REAR, not at fault); cars parked on both sides.",
        ego_block(fr, 0.0, -1.5, 0.0, 0.3, 0.5, t_us),
        polys,
        ["rb_aisle"],
        ["lane_aisle_fwd"],
        centerline_from_path(fr, path),
        frames_for(fr, objs, 0.1),
        0.1,
        ref,
    )


def scene_objects_mid_horizon(idx):
    fr = Frame(0.0, 0.0, 0.0)
    t_us = BASE_TIME_US + idx * 1000003
    polys = two_lane_same_dir(fr, "m", -80.0, 200.0)
    path = straight_path(-1.75)

    def cutin_fn(t):  # appears at 2.0 s in the left lane, merges into ego's lane 2.5..4.0 s
        x = min(max((t - 2.5) / 1.5, 0.0), 1.0)
        b = x * x * (3 - 2 * x)
        db = (6 * x * (1 - x) / 1.5) if 0.0 < x < 1.0 else 0.0
        v = 1.75 - 3.5 * b
        vv = -3.5 * db
        return (28.0 + 9.0 * (t - 2.0), v, math.atan2(vv, 9.0), 9.0, vv)

    objs = [
        Obj("veh_cutin_from_2s", "VEHICLE", cutin_fn, present=window(2.0, 5.0)),
        Obj(
            "ped_single_frame_3s",
            "PEDESTRIAN",
            lambda t: (45.0, 2.5, math.pi / 2, 0.0, 0.5),
            present=times_present([3.0]),
        ),
        Obj("cone_single_frame_0s", "TRAFFIC_CONE", parked(60.0, -3.2), present=times_present([0.0])),
        Obj(
            "veh_gap_1s_to_3s",
            "VEHICLE",
            const_vel(-5.0, 1.75, 10.0),
            present=lambda t: t <= 1.0 + 1e-9 or t >= 3.0 - 1e-9,
        ),
        Obj("veh_leaving_after_2p5s", "VEHICLE", const_vel(20.0, -1.75, 10.0), present=window(0.0, 2.5)),
        Obj("veh_offgrid_only", "VEHICLE", parked(15.0, -1.75), present=times_present([1.3, 1.4])),
        Obj("bike_right_edge", "BICYCLE", const_vel(12.0, -3.3, 5.0)),
    ]
    ref = reference_states(fr, path, 8.0, [(2.0, 0.0), (2.0, -1.0), (1.0, 0.0)])
    return scene_dict(
        "objects_mid_horizon",
        "Tracks that start/stop mid-horizon: a cut-in vehicle first seen at 2.0 s (multi-frame), a pedestrian "
        "seen only at 3.0 s and a cone seen only at 0.0 s (single-frame tracks: present at all 51 steps), a "
        "vehicle with a gap 1.0..3.0 s (bridged), one that vanishes after 2.5 s, one present only at 1.3/1.4 s "
        "(ignored: not on the 0.5 s grid), a bicycle 0.1 m right of ego's side. Local frame at the origin.",
        ego_block(fr, 0.0, -1.75, 0.0, 8.0, 0.0, t_us),
        polys,
        ["rb_m"],
        ["lane_m_right", "lane_m_left"],
        centerline_from_path(fr, path),
        frames_for(fr, objs, 0.1),
        0.1,
        ref,
    )


def scene_overlap_at_t0(idx):
    fr = Frame(0.0, 0.0, 0.0)
    t_us = BASE_TIME_US + idx * 1000003
    polys = two_lane_same_dir(fr, "o", -80.0, 200.0)
    path = straight_path(-1.75)
    objs = [
        # left side of ego overlaps this vehicle by 0.2 m at t = 0 (lateral, ego in its lane -> not at fault)
        Obj("veh_overlap_lateral", "VEHICLE", const_vel(0.5, 0.2, 6.0)),
        # tail-gater overlapping ego's rear bumper at t = 0 (behind -> not at fault)
        Obj("veh_overlap_rear", "VEHICLE", const_vel(-3.2, -1.75, 6.5)),
        Obj("veh_lead", "VEHICLE", const_vel(35.0, -1.75, 6.0)),
    ]
    ref = reference_states(fr, path, 6.0, [])
    return scene_dict(
        "overlap_at_t0",
        "Two vehicles already overlap ego at t = 0: one on ego's left side (lateral), one on its rear bumper. "
        "NAVSIM v1.1 has no pre-collided tracks, so the overlaps are classified (not at fault) and the tokens "
        "ignored afterwards.",
        ego_block(fr, 0.0, -1.75, 0.0, 6.0, 0.0, t_us),
        polys,
        ["rb_o"],
        ["lane_o_right", "lane_o_left"],
        centerline_from_path(fr, path),
        frames_for(fr, objs, 0.1),
        0.1,
        ref,
    )


def scene_static_objects_nc_half(idx):
    fr = Frame(664987.56, 3996503.27, -0.9)
    t_us = BASE_TIME_US + idx * 1000003
    polys = two_lane_same_dir(fr, "w", -80.0, 200.0)
    path_lane = straight_path(-1.75)
    objs = [
        Obj("cone_1", "TRAFFIC_CONE", parked(20.0, -3.0)),
        Obj("cone_2", "TRAFFIC_CONE", parked(24.0, -2.2)),
        Obj("cone_3", "TRAFFIC_CONE", parked(28.0, -1.4)),
        Obj("cone_4", "TRAFFIC_CONE", parked(32.0, -0.6)),
    ]
    for k in range(6):
        objs.append(Obj(f"barrier_{k}", "BARRIER", parked(38.0 + 4.0 * k, -1.2)))
    objs.append(Obj("debris_left", "GENERIC_OBJECT", parked(75.0, 1.2, 0.4)))
    objs.append(Obj("sign_shoulder", "CZONE_SIGN", parked(15.0, -4.3)))
    ref_path = lane_change_path(-1.75, 1.25, 2.0, 30.0)  # LQR overshoots ~0.5 m
    ref = reference_states(fr, ref_path, 8.0, [])
    return scene_dict(
        "static_objects_nc_half",
        "Work zone: traffic cones taper the right lane closed, then barriers; generic debris in the left lane, "
        "a construction sign on the shoulder. Ego at 8 m/s in the right lane; the reference changes lanes left. "
        "Hitting a cone/barrier/debris is a non-agent at-fault collision (NC = 0.5).",
        ego_block(fr, 0.0, -1.75, 0.0, 8.0, 0.0, t_us),
        polys,
        ["rb_w"],
        ["lane_w_right", "lane_w_left"],
        centerline_from_path(fr, path_lane),
        frames_for(fr, objs, 0.1),
        0.1,
        ref,
    )


def scene_oncoming_lane_ddc(idx):
    fr = Frame(663655.13, 3997118.62, 2.4)
    t_us = BASE_TIME_US + idx * 1000003
    polys = []
    polys += straight_block(fr, "rb_fwd_1", -80.0, 70.0, [("lane_fwd_1", -LANE_W, 0.0)])
    polys += straight_block(fr, "rb_fwd_2", 70.0, 220.0, [("lane_fwd_2", -LANE_W, 0.0)])
    polys += straight_block(fr, "rb_bwd", -80.0, 220.0, [("lane_bwd", 0.0, LANE_W)])
    polys.append(poly("walkway_n", "WALKWAYS", fr, rect(-80.0, 220.0, LANE_W, LANE_W + 2.5)))
    path = straight_path(-1.75)
    objs = [
        Obj("veh_oncoming", "VEHICLE", const_vel(130.0, 1.75, -10.0, 0.0, math.pi)),
        Obj("veh_lead_far", "VEHICLE", const_vel(45.0, -1.75, 8.5)),
    ]
    ref = reference_states(fr, path, 8.0, [])
    return scene_dict(
        "oncoming_lane_ddc",
        "Two-lane road, one lane per direction (separate roadblocks); route lanes only on ego's right lane, so "
        "driving in the left lane is oncoming traffic (DDC). An oncoming vehicle far ahead.",
        ego_block(fr, 0.0, -1.75, 0.0, 8.0, 0.0, t_us),
        polys,
        ["rb_fwd_1", "rb_fwd_2"],
        ["lane_fwd_1", "lane_fwd_2"],
        centerline_from_path(fr, path),
        frames_for(fr, objs, 0.1),
        0.1,
        ref,
    )


def scene_intersection_crossing_ttc(idx):
    fr = Frame(664401.77, 3997980.35, -1.2)
    t_us = BASE_TIME_US + idx * 1000003
    ui0, ui1, vi0, vi1 = 10.0, 34.0, -12.0, 12.0  # intersection square
    polys = []
    # south arm (ego approach) and north arm, one lane per direction each
    polys += straight_block(fr, "rb_s_in", -80.0, ui0, [("lane_s_in", -LANE_W, 0.0)])
    polys += straight_block(fr, "rb_s_out", -80.0, ui0, [("lane_s_out", 0.0, LANE_W)])
    polys += straight_block(fr, "rb_n_out", ui1, 140.0, [("lane_n_out", -LANE_W, 0.0)])
    polys += straight_block(fr, "rb_n_in", ui1, 140.0, [("lane_n_in", 0.0, LANE_W)])
    # west / east arms (crossing road along v, lanes at u in [18.5, 22] (-v) and [22, 25.5] (+v))
    polys.append(poly("rb_w_in", "ROADBLOCK", fr, rect(22.0, 25.5, -90.0, vi0)))
    polys.append(poly("lane_w_in", "LANE", fr, rect(22.0, 25.5, -90.0, vi0), roadblock_id="rb_w_in"))
    polys.append(poly("rb_w_out", "ROADBLOCK", fr, rect(18.5, 22.0, -90.0, vi0)))
    polys.append(poly("lane_w_out", "LANE", fr, rect(18.5, 22.0, -90.0, vi0), roadblock_id="rb_w_out"))
    polys.append(poly("rb_e_out", "ROADBLOCK", fr, rect(22.0, 25.5, vi1, 90.0)))
    polys.append(poly("lane_e_out", "LANE", fr, rect(22.0, 25.5, vi1, 90.0), roadblock_id="rb_e_out"))
    polys.append(poly("rb_e_in", "ROADBLOCK", fr, rect(18.5, 22.0, vi1, 90.0)))
    polys.append(poly("lane_e_in", "LANE", fr, rect(18.5, 22.0, vi1, 90.0), roadblock_id="rb_e_in"))
    # connectors (inside the intersection)
    polys.append(poly("rbc_s_n", "ROADBLOCK_CONNECTOR", fr, rect(ui0, ui1, -LANE_W, 0.0)))
    polys.append(poly("lc_s_n", "LANE_CONNECTOR", fr, rect(ui0, ui1, -LANE_W, 0.0), roadblock_id="rbc_s_n"))
    polys.append(poly("rbc_n_s", "ROADBLOCK_CONNECTOR", fr, rect(ui0, ui1, 0.0, LANE_W)))
    polys.append(poly("lc_n_s", "LANE_CONNECTOR", fr, rect(ui0, ui1, 0.0, LANE_W), roadblock_id="rbc_n_s"))
    polys.append(poly("rbc_w_e", "ROADBLOCK_CONNECTOR", fr, rect(22.0, 25.5, vi0, vi1)))
    polys.append(poly("lc_w_e", "LANE_CONNECTOR", fr, rect(22.0, 25.5, vi0, vi1), roadblock_id="rbc_w_e"))
    polys.append(poly("rbc_e_w", "ROADBLOCK_CONNECTOR", fr, rect(18.5, 22.0, vi0, vi1)))
    polys.append(poly("lc_e_w", "LANE_CONNECTOR", fr, rect(18.5, 22.0, vi0, vi1), roadblock_id="rbc_e_w"))
    polys.append(poly("intersection_c", "INTERSECTION", fr, rect(ui0, ui1, vi0, vi1)))
    polys.append(poly("crosswalk_s", "CROSSWALK", fr, rect(ui0 - 4.0, ui0, -LANE_W, LANE_W)))
    path = straight_path(-1.75, u_origin=17.0)
    objs = [
        Obj("veh_crossing", "VEHICLE", const_vel(23.75, -28.0, 0.0, 10.0)),
        Obj("veh_waiting_north", "VEHICLE", parked(40.0, 1.75, math.pi)),
        Obj("veh_crossing_far", "VEHICLE", const_vel(20.25, 60.0, 0.0, -9.0)),
    ]
    ref = reference_states(fr, path, 3.0, [(3.0, 1.0), (2.0, 0.0)])
    return scene_dict(
        "intersection_crossing_ttc",
        "Ego already inside a 4-way intersection at 3 m/s (rear axle in the INTERSECTION polygon) while a vehicle "
        "on the crossing road approaches from the right at 10 m/s: the TTC event is lateral (neither ahead nor "
        "behind), so TTC = 0 comes from the intersection-layer branch. Lane connectors inside the intersection; "
        "roadblock connectors are not drivable by themselves.",
        ego_block(fr, 17.0, -1.75, 0.0, 3.0, 1.0, t_us),
        polys,
        ["rb_s_in", "rbc_s_n", "rb_n_out"],
        ["lane_s_in", "lc_s_n", "lane_n_out"],
        centerline_from_path(fr, path),
        frames_for(fr, objs, 0.1),
        0.1,
        ref,
        red_lcs=["lc_e_w"],
    )


def scene_curved_narrow_road_dac(idx):
    fr = Frame(665120.44, 3997433.09, 2.0)
    t_us = BASE_TIME_US + idx * 1000003
    u_curve, radius, sweep = 10.0, 35.0, math.radians(150.0)
    half_lane, half_rb = 1.6, 1.8

    # all offset polylines share one sampling, so consecutive segments share their boundary sample exactly
    cl_pts = arc_road_centerline(0.0, u_curve, radius, sweep, u_from=-60.0, step=0.5)
    cl_s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(cl_pts, axis=0).T))]) - 60.0

    def band(lo, hi, s_lo, s_hi):
        left = arc_road_centerline(hi, u_curve, radius, sweep, u_from=-60.0, step=0.5)
        right = arc_road_centerline(lo, u_curve, radius, sweep, u_from=-60.0, step=0.5)
        i0 = int(np.argmin(np.abs(cl_s - s_lo)))
        i1 = int(np.argmin(np.abs(cl_s - s_hi)))
        return [tuple(p) for p in right[i0 : i1 + 1]] + [tuple(p) for p in left[i0 : i1 + 1][::-1]]

    polys = []
    segs = [
        ("rb_c0", "lane_c0", -60.0, u_curve),
        ("rb_c1", "lane_c1", u_curve, u_curve + 40.0),
        ("rb_c2", "lane_c2", u_curve + 40.0, u_curve + 110.0),
    ]
    for rb, ln, s0, s1 in segs:
        polys.append(poly(rb, "ROADBLOCK", fr, band(-half_rb, half_rb, s0, s1)))
        polys.append(poly(ln, "LANE", fr, band(-half_lane, half_lane, s0, s1), roadblock_id=rb))
    path = Path(arc_road_centerline(0.0, u_curve, radius, sweep, u_from=-60.0, step=0.25), s_origin=60.0)
    objs = [
        Obj(
            "veh_lead_curve",
            "VEHICLE",
            lambda t: (
                *path.pose(30.0 + 7.0 * t)[:3],
                7.0 * math.cos(path.pose(30.0 + 7.0 * t)[2]),
                7.0 * math.sin(path.pose(30.0 + 7.0 * t)[2]),
            ),
        )
    ]
    ref = reference_states(fr, path, 7.0, [])
    return scene_dict(
        "curved_narrow_road_dac",
        "Single narrow lane (3.2 m, roadblock 3.6 m) curving left with a 35 m radius 10 m ahead of ego; "
        "straight or right-turning candidates leave the drivable area (DAC = 0). Lead vehicle on the curve.",
        ego_block(fr, 0.0, 0.0, 0.0, 7.0, 0.0, t_us),
        polys,
        ["rb_c0", "rb_c1", "rb_c2"],
        ["lane_c0", "lane_c1", "lane_c2"],
        centerline_from_path(fr, path, -20.0, 120.0),
        frames_for(fr, objs, 0.1),
        0.1,
        ref,
    )


# Reference distances for the EP-threshold scenes (constant speed D/4 m/s, ego at the same speed). Checked
# against NAVSIM v1.1: the re-simulated reference progress_raw is 4.98000008 m / 5.01999999 m.
EP_REF_DIST_BELOW = 4.98
EP_REF_DIST_ABOVE = 5.02


def _ep_scene(idx, name, dist, above: bool):
    fr = Frame(0.0, 0.0, math.pi / 2)
    t_us = BASE_TIME_US + idx * 1000003
    polys = two_lane_same_dir(fr, "e", -80.0, 200.0)
    path = straight_path(-1.75)
    v = dist / 4.0
    objs = [
        Obj("veh_queue_stopped", "VEHICLE", parked(16.0, -1.75)),
        Obj("veh_left_slow", "VEHICLE", const_vel(-6.0, 1.75, 2.0)),
    ]
    ref = reference_states(fr, path, v, [], s_fn=lambda t: (v * t, np.full_like(t, v), np.zeros_like(t)))
    word = "above" if above else "below"
    return scene_dict(
        name,
        f"Creeping towards a stopped queue at {v:.4f} m/s; the reference's simulated progress is just {word} "
        "the 5 m EP threshold, so slow candidates switch between EP = 1 (else branch) and EP = raw/max.",
        ego_block(fr, 0.0, -1.75, 0.0, v, 0.0, t_us),
        polys,
        ["rb_e"],
        ["lane_e_right", "lane_e_left"],
        centerline_from_path(fr, path),
        frames_for(fr, objs, 0.1),
        0.1,
        ref,
    )


def scene_ep_ref_below_5m(idx):
    return _ep_scene(idx, "ep_ref_below_5m", EP_REF_DIST_BELOW, above=False)


def scene_ep_ref_above_5m(idx):
    return _ep_scene(idx, "ep_ref_above_5m", EP_REF_DIST_ABOVE, above=True)


def scene_reference_collides(idx):
    fr = Frame(663998.21, 3996655.70, 0.25)
    t_us = BASE_TIME_US + idx * 1000003
    polys = two_lane_same_dir(fr, "r", -80.0, 200.0)
    path = straight_path(-1.75)
    objs = [
        Obj("veh_broken_down", "VEHICLE", parked(35.0, -1.75)),
        Obj("veh_left_fast", "VEHICLE", const_vel(-12.0, 1.75, 12.0)),
    ]
    ref = reference_states(fr, path, 9.0, [])
    return scene_dict(
        "reference_collides",
        "The reference drives at 9 m/s straight into a broken-down (stopped) vehicle 35 m ahead (at-fault "
        "collision, NC_ref = 0, so its progress does not normalise EP). Tracks at 0.5 s (11 frames).",
        ego_block(fr, 0.0, -1.75, 0.0, 9.0, 0.0, t_us),
        polys,
        ["rb_r"],
        ["lane_r_right", "lane_r_left"],
        centerline_from_path(fr, path),
        frames_for(fr, objs, 0.5),
        0.5,
        ref,
    )


SCENES = [
    scene_straight_3lane_lead,
    scene_stopped_ego,
    scene_reverse_candidates,
    scene_objects_mid_horizon,
    scene_overlap_at_t0,
    scene_static_objects_nc_half,
    scene_oncoming_lane_ddc,
    scene_intersection_crossing_ttc,
    scene_curved_narrow_road_dac,
    scene_ep_ref_below_5m,
    scene_ep_ref_above_5m,
    scene_reference_collides,
]


# ------------------------------------------------------------------------------------------------------
# small candidate set (N, 8, 3) at 0.5 s, ego rear-axle frame
# ------------------------------------------------------------------------------------------------------

VOCAB_SUBSET_SIZE = 30
VOCAB_SUBSET_SEED = 20240611


def _kinematic(v0: float, accel: float, yaw_rate: float = 0.0, times=None, reverse: bool = False):
    """Poses of a unicycle with constant acceleration (speed clipped at 0) and constant yaw rate."""
    times = np.arange(1, 9) * 0.5 if times is None else times
    dt = 1e-3
    n = int(round(times[-1] / dt)) + 1
    x = y = h = 0.0
    v = v0
    out = {0: (0.0, 0.0, 0.0)}
    for i in range(1, n):
        sgn = -1.0 if reverse else 1.0
        x += sgn * v * math.cos(h) * dt
        y += sgn * v * math.sin(h) * dt
        h += yaw_rate * dt * (1.0 if v > 0 else 0.0)
        v = max(0.0, v + accel * dt)
        out[i] = (x, y, h)
    return np.array([out[int(round(t / dt))] for t in times])


def _lateral_move(v: float, dy: float, t0: float, t1: float):
    """Constant forward speed v, lateral offset dy blended in (smootherstep) between t0 and t1."""
    rows = []
    for t in np.arange(1, 9) * 0.5:
        x = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
        b = x**3 * (10 - 15 * x + 6 * x * x)
        db = 30 * x * x * (1 - x) ** 2 / (t1 - t0) if 0.0 < x < 1.0 else 0.0
        rows.append((v * t, dy * b, math.atan2(dy * db, v)))
    return np.array(rows)


def crafted_candidates() -> Tuple[np.ndarray, List[str]]:
    t = np.arange(1, 9) * 0.5
    cands = [
        ("stand_still", np.zeros((8, 3))),
        ("creep_0p5", np.stack([0.5 * t, 0 * t, 0 * t], 1)),
        ("const_10", np.stack([10.0 * t, 0 * t, 0 * t], 1)),
        ("reverse_1p5", np.stack([-1.5 * t, 0 * t, 0 * t], 1)),
        ("reverse_arc_left", _kinematic(2.0, 0.0, -0.35, reverse=True)),
        ("hard_brake_10_to_0", _kinematic(10.0, -7.0)),
        ("hard_accel_8_plus_3p5", _kinematic(8.0, 3.5)),
        ("mild_accel_8_plus_1p5", _kinematic(8.0, 1.5)),
        ("swerve_left_3p5_in_1p5s", _lateral_move(9.0, 3.5, 0.5, 2.0)),
        ("swerve_right_3p5_in_1p5s", _lateral_move(9.0, -3.5, 0.5, 2.0)),
        ("lane_change_left_gentle", _lateral_move(8.0, 3.5, 0.0, 4.0)),
        # enters the oncoming lane only late in the horizon (oncoming_lane_ddc: DDC 0.5 with DAC 1)
        ("lane_change_left_late", _lateral_move(8.0, 3.5, 2.5, 4.0)),
        ("arc_left_yaw_0p30", _kinematic(6.0, 0.0, 0.30)),
        ("arc_left_yaw_0p80", _kinematic(5.0, 0.0, 0.80)),
        ("arc_right_yaw_1p10", _kinematic(5.0, 0.0, -1.10)),
        # comfort just inside / just outside a bound, tuned against NAVSIM v1.1 for an ego at 8 m/s with zero
        # acceleration (objects_mid_horizon, oncoming_lane_ddc, static_objects_nc_half): smoothed longitudinal
        # acceleration max 2.3894 / 2.4097 vs bound 2.40; smoothed yaw rate max 0.9374 / 0.9628 vs 0.95
        ("comfort_lon_acc_just_inside", _kinematic(8.0, 2.113)),
        ("comfort_lon_acc_just_outside", _kinematic(8.0, 2.131)),
        ("comfort_yaw_rate_just_inside", _kinematic(8.0, 0.0, 0.600)),
        ("comfort_yaw_rate_just_outside", _kinematic(8.0, 0.0, 0.616)),
    ]
    return np.stack([c[1] for c in cands]).astype(np.float64), [c[0] for c in cands]


def make_candidates_small(vocab_path: str):
    """30 vocabulary anchors (fixed seed, sorted), every 5th pose (0.5 s), then 19 crafted candidates."""
    vocab = np.load(vocab_path)
    assert vocab.shape == (8192, 40, 3), vocab.shape
    rng = np.random.default_rng(VOCAB_SUBSET_SEED)
    idx = np.sort(rng.choice(vocab.shape[0], VOCAB_SUBSET_SIZE, replace=False))
    sub = vocab[idx][:, 4::5].astype(np.float64)
    crafted, names = crafted_candidates()
    cands = np.concatenate([sub, crafted], axis=0)
    labels = [f"vocab_{i}" for i in idx] + names
    return cands, labels, idx


def build_all() -> List[Dict]:
    return [fn(i) for i, fn in enumerate(SCENES)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="tests/fixtures/scenes_json")
    ap.add_argument("--only", nargs="*", help="scene names to write (default: all)")
    ap.add_argument("--candidates-out", help="also write the small candidate set (N, 8, 3) .npy here")
    ap.add_argument("--vocab", default="../shared/data/navtrain_vocab_8192.npy")
    args = ap.parse_args()
    if args.candidates_out:
        cands, labels, _ = make_candidates_small(args.vocab)
        os.makedirs(os.path.dirname(os.path.abspath(args.candidates_out)), exist_ok=True)
        tmp = args.candidates_out + ".tmp.npy"
        np.save(tmp, cands)
        os.replace(tmp, args.candidates_out)
        with open(os.path.splitext(args.candidates_out)[0] + "_labels.json", "w") as f:
            json.dump(labels, f, indent=0)
            f.write("\n")
        print(f"wrote {args.candidates_out} {cands.shape}")
    os.makedirs(args.out, exist_ok=True)
    for scene in build_all():
        if args.only and scene["name"] not in args.only:
            continue
        path = os.path.join(args.out, scene["name"] + ".json")
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(scene, f, indent=None, separators=(",", ":"))
            f.write("\n")
        os.replace(tmp, path)
        print(f"wrote {path} ({os.path.getsize(path)} bytes)")


if __name__ == "__main__":
    main()
