"""A copy of a two-stage suite whose PDM-Closed references are NAVSIM v2.2's (its metric caches' ``trajectory``).

``--centerline``: also the metric caches' centerline (NAVSIM's PDM path, 0.5 m spacing; ours: 1 m).

A diagnostic for ``compare_two_stage_v2.py``: EP is the agent's progress over the best progress of the frame's
proposals (the agent's trajectory and the PDM-Closed reference), so a different PDM-Closed plan changes EP (and
the score) without changing any discrete metric. NAVSIM's metric caching plans PDM-Closed on the GPKG map (its
lanes, drivable area, speed limits) from 2 Hz annotations; the suite's reference is our PDM-Closed on our scene
files. This writes ``--out``: the suite with every frame's ``metric.reference`` replaced by NAVSIM's plan of that
token (states at 0.1 s, our reference columns), ``reference_origin = "navsim"``; ``drivedpo evaluate --two-stage``
on it then scores against the same reference as NAVSIM.

Run in the NAVSIM v2.2 environment (nuPlan importable, for the metric cache pickles):

    python dev/navsim_e2e/swap_reference_v2.py --suite SUITE --metric-cache CACHE --out SUITE_NAVREF
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import lzma
import os
import pickle
import shutil
import sys
from typing import Sequence

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))


def load_cache(cache_file: str):
    with lzma.open(cache_file, "rb") as fh:
        return pickle.load(fh)


def navsim_centerline(mc) -> np.ndarray:
    """(N, 3) x, y, heading of the metric cache's PDM centerline (its discrete path)."""
    return np.array([[p.x, p.y, p.heading] for p in mc.centerline.discrete_path], np.float64)


def navsim_reference(mc, n: int) -> np.ndarray:
    """(n, 8) x, y, heading, vx, vy, ax, ay (ego frame), steering angle of NAVSIM's PDM-Closed plan at 0.1 s."""
    states = mc.trajectory.get_sampled_trajectory()[:n]
    out = np.zeros((len(states), 8), np.float64)
    for i, s in enumerate(states):
        d = s.dynamic_car_state
        out[i] = (
            s.rear_axle.x,
            s.rear_axle.y,
            s.rear_axle.heading,
            d.rear_axle_velocity_2d.x,
            d.rear_axle_velocity_2d.y,
            d.rear_axle_acceleration_2d.x,
            d.rear_axle_acceleration_2d.y,
            s.tire_steering_angle,
        )
    return out


def main(argv: Sequence[str] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", required=True)
    ap.add_argument("--metric-cache", required=True, help="NAVSIM v2.2's metric cache of the suite's split")
    ap.add_argument("--out", required=True)
    ap.add_argument("--centerline", action="store_true", help="also NAVSIM's centerline (its 0.5 m discrete path)")
    args = ap.parse_args(argv)

    from navsim_drivedpo.scenes.io import load_scene, save_scene

    shutil.rmtree(args.out, ignore_errors=True)
    shutil.copytree(args.suite, args.out)
    manifest = json.load(open(os.path.join(args.out, "manifest.json")))
    swapped, maxd = 0, 0.0
    for e in manifest["scenes"]:
        hits = glob.glob(os.path.join(args.metric_cache, "*", "*", e["token"], "metric_cache.pkl"))
        if not hits:
            continue
        path = os.path.join(args.out, e["file"])
        rec = load_scene(path)
        ref = np.asarray(rec.metric.reference, np.float64)
        mc = load_cache(hits[0])
        new = navsim_reference(mc, len(ref))
        if len(new) < 41:
            raise RuntimeError(f"{e['token']}: NAVSIM's plan has {len(new)} states")
        maxd = max(maxd, float(np.hypot(*(new[40, :2] - ref[40, :2]))))
        metric = dataclasses.replace(rec.metric, reference=new, reference_origin="navsim")
        if args.centerline:
            metric = dataclasses.replace(metric, centerline=navsim_centerline(mc))
        save_scene(path, dataclasses.replace(rec, metric=metric))
        swapped += 1
    what = "reference and centerline" if args.centerline else "reference"
    print(f"swap {what}: {swapped} frames; max |our - NAVSIM| PDM-Closed position at 4 s: {maxd:.3f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
