#!/usr/bin/env python3
"""Write the NAVSIM v2 edge-case scenes (pdm-scene/1 + ``navsim_v2`` block) to tests/fixtures/navsim_v2/scenes/.

Deterministic, numpy + this package only (no NAVSIM). Every v1.1 edge scene (tests/fixtures/scenes_json/) gets a
plain v2 block (a smooth 1.5 s ego history ending at the current state, the human trajectory = the reference's
poses at 0.5 .. 4.0 s, a previous frame 0.5 s earlier whose simulated states are the reference's simulated
states shifted by 5 steps with a constant-velocity lead-in), and these scenes exercise the v2 metrics:

* v2_red_light_stopline: the intersection scene moved so the front bumper is 4.0 m before the red on-route
  lane connector at 3 m/s; red listed at steps 0..22 only (NAVSIM's 2 Hz status of frame 4 = step 20 holds it
  through step 24); the human stands still.
* v2_red_light_inside_t0: the ego is on the red connector at t = 0: TLC 0 for every trajectory, the human's
  too, so the filter resets TLC to 1.
* v2_lk_inside / v2_lk_outside: straight road with the centerline moved 0.49 / 0.51 m sideways: straight
  candidates just inside / outside the 0.5 m lane-keeping bound; the human moves onto the centerline.
* v2_hc_jerky_history: a jerky past (acceleration +-1.x m/s^2 every 0.5 s, heading wiggle).
* v2_human_collides: the human (= reference) hits the stopped car: human NC = 0 and TTC 0, both reset to 1.
* v2_human_oncoming: the human swerves left (candidates_small row 38): human DAC, DDC, LK 0, reset to 1.
* v2_synthetic_no_filter: v2_human_collides as a synthetic frame: no human filter.
* v2_no_history_no_previous: no history (HC = 1), no previous frame (EC left out of the score).
* v2_irregular_times_offroute_red: history at log-like times (-1.49987, -1.00004, -0.49991 s: NAVSIM's 0.1 s
  resampling then yields 14 states), previous frame 0.48 s back (overlap 5 steps), the route lane on the
  left red from step 10 and a red light on an off-route lane (ignored).

    python dev/navsim_parity/v2/make_v2_scenes.py --v1 tests/fixtures/scenes_json \
        --out tests/fixtures/navsim_v2/scenes
"""

from __future__ import annotations

import argparse
import copy
import glob
import json
import math
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
sys.path.insert(0, ROOT)

HIST_DT_US = (-1500000, -1000000, -500000, 0)


def _load(path):
    with open(path) as f:
        return json.load(f)


def _write(path, d):
    text = json.dumps(d, indent=1, sort_keys=False)
    with open(path, "w") as f:
        f.write(text + "\n")


def _ego(d):
    e = d["ego"]
    ra = e["rear_axle"]
    return (
        int(e["time_us"]),
        np.array([ra["x"], ra["y"], ra["heading"]], dtype=np.float64),
        np.array([e["velocity"]["x"], e["velocity"]["y"]], dtype=np.float64),
        np.array([e["acceleration"]["x"], e["acceleration"]["y"]], dtype=np.float64),
    )


def smooth_history(d, dv=(0.0, 0.0, 0.0), da=None, dh=(0.0, 0.0, 0.0)):
    """Rows (time_us, x, y, heading, vx, vy, ax, ay) at -1.5, -1.0, -0.5, 0 s; the last is the current ego."""
    t0, pose, v, a = _ego(d)
    speed = float(v[0])
    rows = []
    for k, dt in enumerate(HIST_DT_US):
        s = dt * 1e-6
        if dt == 0:
            rows.append([t0, *map(float, pose), float(v[0]), float(v[1]), float(a[0]), float(a[1])])
            continue
        h = float(pose[2] + dh[k])
        x = float(pose[0] + speed * s * math.cos(pose[2]))
        y = float(pose[1] + speed * s * math.sin(pose[2]))
        ax = float(a[0]) if da is None else float(da[k])
        rows.append([t0 + dt, x, y, h, float(speed + dv[k]), 0.0, ax, 0.0])
    return rows


def human_from_reference(d):
    ref = np.asarray(d["reference_trajectory"]["states"], dtype=np.float64)
    _, pose, _, _ = _ego(d)
    idx = np.arange(5, 41, 5)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = ref[idx, 0] - pose[0], ref[idx, 1] - pose[1]
    h = ref[idx, 2] - pose[2]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, np.arctan2(np.sin(h), np.cos(h))], -1).tolist()


def previous_frame(d):
    """Previous frame 0.5 s earlier: the reference's simulated states shifted by 5 steps (constant-velocity
    lead-in over the first 5), built with this package's simulator."""
    from navsim_drivedpo.scenes.scene_json import scene_from_json_dict
    from navsim_drivedpo.scoring.scene_context import ScoringContext
    from navsim_drivedpo.simulation.pdm_simulator import simulate

    scene = scene_from_json_dict(copy.deepcopy({k: v for k, v in d.items() if k != "navsim_v2"}))
    ctx = ScoringContext.build(scene)
    S = simulate(ctx.reference_poses[None], ctx.start_state, "numpy")[0]
    prev = np.zeros_like(S)
    prev[5:] = S[:36]
    speed = float(np.hypot(S[0, 3], S[0, 4]))
    for k in range(5):
        dt = (5 - k) * 0.1
        prev[k] = S[0]
        prev[k, 0] = S[0, 0] - speed * dt * math.cos(S[0, 2])
        prev[k, 1] = S[0, 1] - speed * dt * math.sin(S[0, 2])
    return {"time_us": int(d["ego"]["time_us"]) - 500000, "simulated_states": prev.tolist()}


def add_block(d, history=True, human="reference", previous=True, scene_type="original"):
    d = copy.deepcopy(d)
    d.pop("navsim_v2", None)
    block = {"version": 1, "scene_type": scene_type}
    block["ego_history"] = {
        "columns": ["time_us", "x", "y", "heading", "vx", "vy", "ax", "ay"],
        "states": smooth_history(d) if history is True else (history or []),
    }
    if human is not None:
        block["human_trajectory"] = {
            "interval_s": 0.5,
            "poses": human_from_reference(d) if human == "reference" else human,
        }
    if previous:
        block["previous_frame"] = previous_frame(d)
    d["navsim_v2"] = block
    return d


def shift_world(d, delta):
    """Move map, centerline and objects by delta (2,) [m] (the ego and its reference stay)."""
    d = copy.deepcopy(d)
    dx, dy = float(delta[0]), float(delta[1])
    for p in d["map"]["polygons"]:
        p["exterior"] = [[x + dx, y + dy] for x, y in p["exterior"]]
    d["centerline"] = [[x + dx, y + dy, h] for x, y, h in d["centerline"]]
    for fr in d["tracked_objects"]["frames"]:
        for o in fr:
            o["x"] += dx
            o["y"] += dy
    return d


def red_light_scenes(base, candidates):
    inter = base["intersection_crossing_ttc"]
    _, pose, _, _ = _ego(inter)
    u = np.array([math.cos(pose[2]), math.sin(pose[2])])
    lc = next(p for p in inter["map"]["polygons"] if p["token"] == "lc_s_n")
    s_entry = float(np.min(np.asarray(lc["exterior"]) @ u))
    s_front = float(pose[:2] @ u) + 1.461 + 2.588
    gap = 4.0
    delta = (s_front + gap - s_entry) * u
    stop = shift_world(inter, delta)
    stop["name"] = "v2_red_light_stopline"
    stop["description"] = (
        "front bumper 4.0 m before the red on-route lane connector lc_s_n at 3 m/s (red listed at steps 0..22)"
    )
    stop["traffic_lights"] = {
        "interval_s": 0.1,
        "red_lane_connector_ids": [["lc_s_n"] if t <= 22 else [] for t in range(51)],
    }
    inside = copy.deepcopy(inter)
    inside["name"] = "v2_red_light_inside_t0"
    inside["description"] = "ego on the red lane connector lc_s_n at t = 0 (TLC 0 for all, human too: filtered)"
    inside["traffic_lights"] = {"interval_s": 0.1, "red_lane_connector_ids": [["lc_s_n", "lc_e_w"] for _ in range(51)]}
    # the human stands still before the line (candidates_small row 30): it obeys the light, no TLC reset
    return [add_block(stop, human=np.asarray(candidates[30]).tolist()), add_block(inside)]


def lane_keeping_scenes(base):
    out = []
    st = base["straight_3lane_lead"]
    _, pose, _, _ = _ego(st)
    n = np.array([-math.sin(pose[2]), math.cos(pose[2])])
    for name, off in (("v2_lk_inside", 0.49), ("v2_lk_outside", 0.51)):
        d = copy.deepcopy(st)
        d["name"] = name
        d["description"] = f"centerline moved {off} m to the left of the ego's lane centre"
        d["centerline"] = [[x + off * n[0], y + off * n[1], h] for x, y, h in d["centerline"]]
        # the human moves onto the centerline within 1 s (ego-frame y += off), so it keeps its lane: no LK reset
        human = np.asarray(human_from_reference(d))
        human[:, 1] += off * np.minimum(1.0, np.arange(1, 9) / 2.0)
        out.append(add_block(d, human=human.tolist()))
    return out


def history_scene(base):
    d = copy.deepcopy(base["objects_mid_horizon"])
    d["name"] = "v2_hc_jerky_history"
    d["description"] = "jerky 1.5 s ego history (acceleration and heading changes every 0.5 s)"
    hist = smooth_history(d, dv=(-0.4, 0.3, -0.2), da=(1.9, -1.4, 1.6), dh=(0.012, -0.01, 0.008))
    return add_block(d, history=hist)


def human_scenes(base, candidates):
    rc = copy.deepcopy(base["reference_collides"])
    rc["name"] = "v2_human_collides"
    rc["description"] = "the human (= reference) hits the stopped car: NC / TTC of the human 0, reset to 1"
    collide = add_block(rc)
    syn = copy.deepcopy(rc)
    syn["name"] = "v2_synthetic_no_filter"
    syn["description"] = "v2_human_collides as a synthetic frame: no human filter"
    synthetic = add_block(syn, scene_type="synthetic")
    on = copy.deepcopy(base["oncoming_lane_ddc"])
    on["name"] = "v2_human_oncoming"
    on["description"] = (
        "the human swerves left into the oncoming lane (candidates_small row 38, swerve_left_3p5_in_1p5s)"
    )
    oncoming = add_block(on, human=np.asarray(candidates[38]).tolist())
    bare = copy.deepcopy(base["straight_3lane_lead"])
    bare["name"] = "v2_no_history_no_previous"
    bare["description"] = "no ego history (HC = 1) and no previous frame (EC left out)"
    bare_s = add_block(bare, history=[], previous=False)
    return [collide, synthetic, oncoming, bare_s]


def irregular_scene(base):
    d = copy.deepcopy(base["straight_3lane_lead"])
    d["name"] = "v2_irregular_times_offroute_red"
    d["description"] = "log-like history times, previous frame 0.48 s back, red left route lane, red off-route lane"
    d["traffic_lights"] = {
        "interval_s": 0.1,
        "red_lane_connector_ids": [(["lane_a_left"] if t >= 10 else []) + ["lane_far"] for t in range(51)],
    }
    out = add_block(d)
    hist = smooth_history(d, dv=(-0.3, 0.2, -0.1), da=(1.2, -0.8, 0.9), dh=(0.004, -0.003, 0.002))
    for row, dt in zip(hist, (-1499870, -1000040, -499910, 0)):
        row[0] = int(d["ego"]["time_us"]) + dt
    out["navsim_v2"]["ego_history"]["states"] = hist
    out["navsim_v2"]["previous_frame"]["time_us"] = int(d["ego"]["time_us"]) - 480000
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--v1", default=os.path.join(ROOT, "tests", "fixtures", "scenes_json"))
    ap.add_argument("--candidates", default=os.path.join(ROOT, "tests", "fixtures", "navsim", "candidates_small.npy"))
    ap.add_argument("--out", default=os.path.join(ROOT, "tests", "fixtures", "navsim_v2", "scenes"))
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    base = {os.path.basename(p)[:-5]: _load(p) for p in sorted(glob.glob(os.path.join(a.v1, "*.json")))}
    cands = np.load(a.candidates)
    scenes = [add_block(d) for d in base.values()]
    scenes += (
        red_light_scenes(base, cands) + lane_keeping_scenes(base) + [history_scene(base)] + human_scenes(base, cands)
    )
    scenes.append(irregular_scene(base))
    for d in scenes:
        _write(os.path.join(a.out, d["name"] + ".json"), d)
        print(d["name"])


if __name__ == "__main__":
    main()
