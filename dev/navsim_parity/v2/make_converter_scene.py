#!/usr/bin/env python3
"""Write the converter-style v2 scene of tests/fixtures/navsim_v2/converter/: what a converter naturally writes into
the ``navsim_v2`` block (docs/scene_json.md), on the red-light scene.

Deterministic, json + numpy only (no NAVSIM). From ``tests/fixtures/navsim_v2/scenes/v2_red_light_stopline.json``:

* the ego history holds the past frames only (-1.5, -1.0, -0.5 s; the importer and navsim_v2_from_json.py append
  the current frame from ``ego``), with a varying speed and acceleration so that history comfort decides;
* ``ego_status_dtype: "float64"`` and velocities / accelerations float32 cannot hold (3.05, 1.1, ...), on the
  history and on the current ego;
* no ``scene_type`` (original: the block has a human trajectory).

    python dev/navsim_parity/v2/make_converter_scene.py --scenes tests/fixtures/navsim_v2/scenes \
        --out tests/fixtures/navsim_v2/converter

then NAVSIM's numbers with make_v2_fixtures.py (README.md) into the same folder.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os

NAME = "v2_converter_red_light"
#: (dt [s], speed [m/s], lateral speed, longitudinal / lateral acceleration [m/s^2]) of the past frames
PAST = ((-1.5, 1.65, 0.01, 1.3, -0.07), (-1.0, 2.35, 0.03, 0.7, 0.11), (-0.5, 2.55, -0.02, 1.9, 0.05))


def converter_scene(d: dict) -> dict:
    d = copy.deepcopy(d)
    d["name"] = d["token"] = NAME
    d["description"] = (
        "v2_red_light_stopline as a converter writes it: past-only ego history (the current frame comes from ego), "
        "float64 velocities / accelerations (ego_status_dtype float64), no scene_type"
    )
    ego = d["ego"]
    ego["velocity"] = {"x": 3.05, "y": 0.01}
    ego["acceleration"] = {"x": 1.1, "y": -0.03}
    t0 = int(ego["time_us"])
    x0, y0, h0 = (ego["rear_axle"][k] for k in ("x", "y", "heading"))
    block = d["navsim_v2"]
    block.pop("scene_type", None)
    block["ego_status_dtype"] = "float64"
    rows = []
    for dt, vx, vy, ax, ay in PAST:
        s = 3.05 * dt + 0.5 * 1.1 * dt * dt
        rows.append([t0 + round(dt * 1e6), x0 + s * math.cos(h0), y0 + s * math.sin(h0), h0, vx, vy, ax, ay])
    block["ego_history"] = {"columns": ["time_us", "x", "y", "heading", "vx", "vy", "ax", "ay"], "states": rows}
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", required=True, help="tests/fixtures/navsim_v2/scenes")
    ap.add_argument("--out", required=True, help="tests/fixtures/navsim_v2/converter")
    a = ap.parse_args()
    with open(os.path.join(a.scenes, "v2_red_light_stopline.json")) as f:
        d = json.load(f)
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, NAME + ".json")
    with open(path, "w") as f:
        json.dump(converter_scene(d), f, indent=1)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
