#!/usr/bin/env python3
"""Scenes for the reactive (IDM) parity fixtures: copies of repo scenes with a ``lane_graph`` block.

NAVSIM's IDM agents need lane baselines, which pdm-scene/1 maps do not carry. For every 4-point LANE /
LANE_CONNECTOR polygon of the source scene this adds a baseline: the segment between the midpoints of the
polygon's two short edges, sampled every ~1 m (>= 3 points), pointing along the mean heading of the current-
frame vehicles whose centre lies in the polygon (else along the ego heading). Speed limits: none, except
``--speed-limit TOKEN=V`` pairs. The block format is documented in ``navsim_drivedpo/scenes/lane_graph.py``.

    .venv/bin/python dev/navsim_parity/v2_reactive/make_reactive_scenes.py
"""

from __future__ import annotations

import argparse
import json
import math
import os

import numpy as np
from shapely.geometry import Point, Polygon

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))
SOURCES = [
    "straight_3lane_lead",
    "stopped_ego",
    "overlap_at_t0",
    "intersection_crossing_ttc",
    "oncoming_lane_ddc",
    "reverse_candidates",
    "objects_mid_horizon",
    "v2_human_collides",
]
SPEED_LIMITS = {"straight_3lane_lead": {"lane_a_left": 8.0}, "idm_stalled_parked": {"lane_a_left": 8.0}}
#: variant scenes: (source, [(token, u, v, heading offset, speed)]) with objects added in the ego frame
#: (u ahead, v left of the current rear axle): a stalled car in a lane (an IDM agent: it drives off), a car
#: parked in the car park (re-added open loop), a car moving off the lanes (dropped after the current frame)
VARIANTS = {
    "idm_stalled_parked": (
        "straight_3lane_lead",
        [
            ("veh_stalled", 45.0, 3.5, 0.0, 0.0),
            ("veh_parked_lot", 20.0, -12.0, math.pi / 2, 0.0),
            ("veh_walkway_moving", -10.0, -6.8, 0.0, 2.0),
        ],
    )
}


def baseline_for(ring: np.ndarray, heading_hint: float) -> np.ndarray:
    edges = [(ring[i], ring[(i + 1) % 4]) for i in range(4)]
    lengths = [float(np.hypot(*(b - a))) for a, b in edges]
    short = int(np.argmin(lengths))
    e1, e2 = edges[short], edges[(short + 2) % 4]
    m1, m2 = (e1[0] + e1[1]) / 2.0, (e2[0] + e2[1]) / 2.0
    h = math.atan2(m2[1] - m1[1], m2[0] - m1[0])
    d = math.atan2(math.sin(heading_hint - h), math.cos(heading_hint - h))
    if abs(d) > math.pi / 2:
        m1, m2 = m2, m1
    n = max(3, int(math.ceil(float(np.hypot(*(m2 - m1))) / 1.0)) + 1)
    s = np.linspace(0.0, 1.0, n)[:, None]
    return m1[None] + s * (m2 - m1)[None]


def add_lane_graph(scene: dict) -> dict:
    frame0 = scene["tracked_objects"]["frames"][0]
    vehicles = [o for o in frame0 if o["type"] == "VEHICLE"]
    ego_h = float(scene["ego"]["rear_axle"]["heading"])
    limits = SPEED_LIMITS.get(scene["name"], {})
    lanes = []
    for p in scene["map"]["polygons"]:
        if p["layer"] not in ("LANE", "LANE_CONNECTOR") or len(p["exterior"]) != 4:
            continue
        ring = np.asarray(p["exterior"], dtype=np.float64)
        poly = Polygon(ring)
        inside = [o for o in vehicles if poly.contains(Point(o["x"], o["y"]))]
        if inside:
            hint = math.atan2(sum(math.sin(o["heading"]) for o in inside), sum(math.cos(o["heading"]) for o in inside))
        else:
            hint = ego_h
        lanes.append(
            {
                "token": p["token"],
                "baseline": baseline_for(ring, hint).tolist(),
                "speed_limit_mps": limits.get(p["token"]),
            }
        )
    out = dict(scene)
    out["lane_graph"] = {"lanes": lanes}
    out["description"] = (scene.get("description", "") + " [+ lane_graph for the reactive IDM fixtures]").strip()
    return out


def add_vehicles(scene: dict, name: str, vehicles) -> dict:
    out = json.loads(json.dumps(scene))
    out["name"] = name
    ra = scene["ego"]["rear_axle"]
    x0, y0, h0 = float(ra["x"]), float(ra["y"]), float(ra["heading"])
    c, s = math.cos(h0), math.sin(h0)
    dt = float(scene["tracked_objects"].get("interval_s", 0.1))
    for k, frame in enumerate(out["tracked_objects"]["frames"]):
        for tok, u, v, dh, speed in vehicles:
            h = h0 + dh
            x = x0 + u * c - v * s + speed * k * dt * math.cos(h)
            y = y0 + u * s + v * c + speed * k * dt * math.sin(h)
            frame.append(
                {
                    "token": tok,
                    "type": "VEHICLE",
                    "x": x,
                    "y": y,
                    "heading": math.atan2(math.sin(h), math.cos(h)),
                    "length": 4.8,
                    "width": 2.0,
                    "height": 1.7,
                    "vx": speed * math.cos(h),
                    "vy": speed * math.sin(h),
                }
            )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", default=os.path.join(ROOT, "tests/fixtures/navsim_v2/scenes"))
    ap.add_argument("--out", default=os.path.join(ROOT, "tests/fixtures/navsim_v2_reactive/scenes"))
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    for name in SOURCES:
        with open(os.path.join(a.src, name + ".json")) as f:
            scene = json.load(f)
        with open(os.path.join(a.out, name + ".json"), "w") as f:
            json.dump(add_lane_graph(scene), f, indent=1)
            f.write("\n")
        print(name)
    for name, (src, vehicles) in VARIANTS.items():
        with open(os.path.join(a.src, src + ".json")) as f:
            scene = add_vehicles(json.load(f), name, vehicles)
        with open(os.path.join(a.out, name + ".json"), "w") as f:
            json.dump(add_lane_graph(scene), f, indent=1)
            f.write("\n")
        print(name)


if __name__ == "__main__":
    main()
