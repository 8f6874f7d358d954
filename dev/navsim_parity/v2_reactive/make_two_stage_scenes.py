#!/usr/bin/env python3
"""Frames of a tiny two-stage (navhard-like) evaluation, for the end-to-end parity of ``drivedpo evaluate
--two-stage`` against NAVSIM v2.2's own ``run_pdm_score.py`` (make_two_stage_run_fixture.py).

From each base scene of ``tests/fixtures/navsim_v2_reactive/scenes/`` (lane graph, v2 block) it writes:

* ``<base>_now``: the scene itself (original frame), its previous-frame block dropped (the two-stage EC comes from
  the pairs);
* ``<base>_prev``: the original frame 0.5 s earlier, the ego ``v * 0.5`` m back along its heading;
* for k = 0, 1, 2 the synthetic pair ``<base>_s2k_now`` (t + 4.0 s) / ``<base>_s2k_prev`` (t + 3.5 s): ego start
  at the endpoint of ``<base>_now``'s trajectory plus a perturbation (longitudinal, lateral) [m] in the ego
  frame ((0, 0), (1.0, 0.5), (-1.5, -0.4)); ``prev`` ``v * 0.5`` m behind it; no human trajectory.

The ego history and the PDM-Closed reference move with the ego (a translation); objects, map, lights and lanes
are the base scene's. Also written: ``trajectories.json`` (token -> the (8, 3) ego-frame poses at 0.5 s the
"agent" submits on that frame: constant speed, per base a factor of the ego's, a slight left drift), ``mapping.yaml``
(``reactive_all_mapping``, NAVSIM's split-config shape) and ``frames_sha256.json`` (token -> sha256 of its JSON
file, so that a test regenerating the frames knows they are the ones NAVSIM scored). Runs with the project's venv
(no NAVSIM needed); the README of this folder has the whole regeneration::

    .venv/bin/python dev/navsim_parity/v2_reactive/make_two_stage_scenes.py --out /tmp/two_stage_run
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import math
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(HERE)))
#: base scene -> speed factor of the submitted trajectories (> 1: the agent drives faster than the ego, into traffic)
BASES = {
    "straight_3lane_lead": 1.0,
    "intersection_crossing_ttc": 1.0,
    "idm_stalled_parked": 1.6,
    "oncoming_lane_ddc": 1.2,
}
PERTURBATIONS = ((0.0, 0.0), (1.0, 0.5), (-1.5, -0.4))


def trajectory_for(scene: dict, factor: float = 1.0) -> np.ndarray:
    """(8, 3) ego-frame poses at 0.5 s: ``factor`` times the ego's current speed, a slight left drift."""
    v = factor * math.hypot(scene["ego"]["velocity"]["x"], scene["ego"]["velocity"]["y"])
    t = np.arange(1, 9) * 0.5
    return np.stack([v * t, 0.02 * t**2, 0.004 * t], 1)


def moved(scene: dict, name: str, dt_us: int, dx: float, dy: float, synthetic: bool) -> dict:
    """A copy of ``scene`` at time + dt_us with the ego (history, reference) translated by (dx, dy) [m, global]."""
    s = copy.deepcopy(scene)
    s["name"] = name
    s["ego"]["time_us"] = int(s["ego"]["time_us"]) + dt_us
    s["ego"]["rear_axle"]["x"] += dx
    s["ego"]["rear_axle"]["y"] += dy
    for st in s["reference_trajectory"]["states"]:
        st[0] += dx
        st[1] += dy
    v2 = s["navsim_v2"]
    v2.pop("previous_frame", None)
    for row in v2["ego_history"]["states"]:
        row[0] += dt_us
        row[1] += dx
        row[2] += dy
    if synthetic:
        v2["scene_type"] = "synthetic"
        v2.pop("human_trajectory", None)
    return s


def make(out: str) -> None:
    os.makedirs(os.path.join(out, "scenes"), exist_ok=True)
    trajectories, mapping, digests = {}, [], {}
    for base, factor in BASES.items():
        with open(os.path.join(ROOT, "tests", "fixtures", "navsim_v2_reactive", "scenes", base + ".json")) as fh:
            scene = json.load(fh)
        h = float(scene["ego"]["rear_axle"]["heading"])
        c, s = math.cos(h), math.sin(h)
        v = math.hypot(scene["ego"]["velocity"]["x"], scene["ego"]["velocity"]["y"])
        traj = trajectory_for(scene, factor)
        end = traj[-1]
        frames = {
            f"{base}_now": moved(scene, f"{base}_now", 0, 0.0, 0.0, False),
            f"{base}_prev": moved(scene, f"{base}_prev", -500_000, -c * v * 0.5, -s * v * 0.5, False),
        }
        pairs = []
        for k, (lon, lat) in enumerate(PERTURBATIONS):
            ex, ey = end[0] + lon, end[1] + lat
            gx, gy = c * ex - s * ey, s * ex + c * ey
            now2, prev2 = f"{base}_s2{k}_now", f"{base}_s2{k}_prev"
            frames[now2] = moved(scene, now2, 4_000_000, gx, gy, True)
            frames[prev2] = moved(scene, prev2, 3_500_000, gx - c * v * 0.5, gy - s * v * 0.5, True)
            pairs.append([now2, prev2])
        mapping.append([f"{base}_now", f"{base}_prev", pairs])
        for tok, fr in frames.items():
            path = os.path.join(out, "scenes", tok + ".json")
            with open(path, "w") as fh:
                json.dump(fr, fh, indent=1)
            with open(path, "rb") as fh:
                digests[tok] = hashlib.sha256(fh.read()).hexdigest()
            trajectories[tok] = trajectory_for(fr, factor).tolist()
    with open(os.path.join(out, "frames_sha256.json"), "w") as fh:
        json.dump(digests, fh, indent=1, sort_keys=True)
    with open(os.path.join(out, "trajectories.json"), "w") as fh:
        json.dump(trajectories, fh, indent=1)
    import yaml

    with open(os.path.join(out, "mapping.yaml"), "w") as fh:
        yaml.safe_dump({"reactive_all_mapping": mapping}, fh, default_flow_style=None, sort_keys=False)
    print(f"{len(trajectories)} frames, {len(mapping)} pairs -> {out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    make(ap.parse_args().out)


if __name__ == "__main__":
    main()
