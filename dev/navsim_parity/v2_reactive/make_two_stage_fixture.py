#!/usr/bin/env python3
"""Golden numbers of NAVSIM v2.2's two-stage aggregation (``run_pdm_score.py``) on a hand-made score table.

Builds a deterministic table (numpy, seed below): 3 original (now, previous) pairs 0.5 s apart, each with
second-stage (now, previous) synthetic pairs (2, 3 and 2 of them; one group far from every first-stage
endpoint so the Gaussian weights fall back to uniform), smooth simulated states with a jerky one, random
metric values. Runs NAVSIM's own ``create_scene_aggregators``, ``compute_final_scores`` and
``calculate_individual_mapping_scores`` (imported from ``navsim.planning.script.run_pdm_score``) and stores
inputs and outputs in ``tests/fixtures/navsim_v2_reactive/two_stage.npz``.

    $REF_V2/venv/bin/python dev/navsim_parity/v2_reactive/make_two_stage_fixture.py \\
        --navsim $REF_V2/navsim --nuplan $REF_V2/nuplan-devkit
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import fields

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "v2"))
ROOT = os.path.abspath(os.path.join(HERE, "..", "..", ".."))

import make_v2_fixtures as mv2  # noqa: E402
import navsim_v2_from_json as nv2  # noqa: E402

METRICS = list(mv2.METRICS.values())  # NAVSIM v2.2's score-row columns, in the order of the table's metrics


def states_series(rng, x0, y0, h0, v0, jerky=False):
    t = np.arange(41) * 0.1
    a = 0.3 * np.sin(t) + (rng.normal(0, 2.0, 41) if jerky else 0.0)
    v = v0 + np.cumsum(a) * 0.1
    h = h0 + 0.02 * t
    s = np.zeros((41, 11))
    s[:, 0] = x0 + np.cumsum(v * np.cos(h)) * 0.1
    s[:, 1] = y0 + np.cumsum(v * np.sin(h)) * 0.1
    s[:, 2] = h
    s[:, 3] = v
    s[:, 5] = a
    s[:, 9] = 0.02
    return s


def build_table(seed=20251215):
    rng = np.random.default_rng(seed)
    rows, mapping = [], []
    n_second = [2, 3, 2]
    for g in range(3):
        now, prev = f"orig_{g}_now", f"orig_{g}_prev"
        base = np.array([100.0 * g, 50.0 * g])
        pairs = []
        ends = {}
        for tok, t0, off in ((now, 10.0 + 20 * g, 0.0), (prev, 9.5 + 20 * g, -3.0)):
            end = base + np.array([30.0 + off, 1.0])
            ends[tok] = end
            rows.append(dict(token=tok, frame_type="original", start_time=t0, start=base + [off, 0], end=end))
        for j in range(n_second[g]):
            a, b = f"syn_{g}_{j}_now", f"syn_{g}_{j}_prev"
            far = 500.0 if g == 2 else 0.0
            for tok, first, t0 in ((a, now, 14.0 + 20 * g), (b, prev, 13.5 + 20 * g)):
                sp = ends[first] + rng.normal(0, 0.3, 2) + far
                rows.append(dict(token=tok, frame_type="synthetic", start_time=t0, start=sp, end=sp + [30.0, 0]))
            pairs.append((a, b))
        mapping.append((now, prev, pairs))
    for k, r in enumerate(rows):
        r["states"] = states_series(rng, r["start"][0], r["start"][1], 0.1, 8.0, jerky=(k % 5 == 3))
        r["m"] = np.array(
            [
                rng.choice([0.0, 0.5, 1.0], p=[0.1, 0.1, 0.8]),
                rng.choice([0.0, 1.0], p=[0.1, 0.9]),
                rng.choice([0.0, 0.5, 1.0], p=[0.05, 0.15, 0.8]),
                rng.choice([0.0, 1.0], p=[0.1, 0.9]),
                rng.uniform(0.3, 1.0),
                rng.choice([0.0, 1.0], p=[0.2, 0.8]),
                rng.choice([0.0, 1.0], p=[0.2, 0.8]),
                rng.choice([0.0, 1.0], p=[0.1, 0.9]),
            ]
        )
    return rows, mapping


def navsim_outputs(rows, mapping):
    import pandas as pd
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
    from navsim.planning.script import run_pdm_score as rps
    from navsim.planning.simulation.planner.pdm_planner.scoring.pdm_scorer import PDMResults

    recs = []
    for r in rows:
        m = r["m"]
        rec = {"token": r["token"], "valid": True, "frame_type": r["frame_type"], "start_time": r["start_time"]}
        rec.update({k: float(v) for k, v in zip(METRICS, m)})
        rec["multiplicative_metrics_prod"] = float(m[0] * m[1] * m[2] * m[3])
        rec["weighted_metrics"] = np.array([m[4], m[5], m[6], m[7], 0.0])
        rec["weighted_metrics_array"] = np.array([5.0, 5.0, 2.0, 2.0, 2.0])
        rec["pdm_score"] = 0.0
        rec["endpoint_x"], rec["endpoint_y"] = float(r["end"][0]), float(r["end"][1])
        rec["start_point_x"], rec["start_point_y"] = float(r["start"][0]), float(r["start"][1])
        rec["ego_simulated_states"] = r["states"]
        recs.append(rec)
    df = pd.DataFrame(recs)
    mappings = {(a, b): [tuple(p) for p in pairs] for a, b, pairs in mapping}
    df = rps.create_scene_aggregators(mappings, df, TrajectorySampling(num_poses=40, interval_length=0.1))
    df = rps.compute_final_scores(df)
    score_cols = [
        c
        for c in df.columns
        if (
            (any(s.name in c for s in fields(PDMResults)) or c == "two_frame_extended_comfort" or c == "score")
            and c != "pdm_score"
        )
    ]
    comb, s1, s2 = rps.calculate_individual_mapping_scores(df[score_cols + ["token", "weight"]], mappings)
    return df, score_cols, comb, s1, s2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--navsim", required=True)
    ap.add_argument("--nuplan", required=True)
    ap.add_argument("--out", default=os.path.join(ROOT, "tests/fixtures/navsim_v2_reactive/two_stage.npz"))
    a = ap.parse_args()
    nv2.setup_reference_paths(a.navsim, a.nuplan)
    rows, mapping = build_table()
    df, cols, comb, s1, s2 = navsim_outputs(rows, mapping)
    tokens = [r["token"] for r in rows]
    out = dict(
        tokens=np.array(tokens),
        frame_type=np.array([r["frame_type"] for r in rows]),
        start_time=np.array([r["start_time"] for r in rows]),
        start=np.array([r["start"] for r in rows]),
        end=np.array([r["end"] for r in rows]),
        states=np.array([r["states"] for r in rows]),
        metrics=np.array([r["m"] for r in rows]),
        map_now=np.array([m[0] for m in mapping]),
        map_prev=np.array([m[1] for m in mapping]),
        map_pairs=np.array([";".join(f"{p[0]},{p[1]}" for p in m[2]) for m in mapping]),
        score_cols=np.array(cols),
        ec=df.set_index("token").loc[tokens, "two_frame_extended_comfort"].to_numpy(float),
        weight=df.set_index("token").loc[tokens, "weight"].to_numpy(float),
        score=df.set_index("token").loc[tokens, "score"].to_numpy(float),
        combined=np.array([comb[c] for c in cols]),
        stage_one=np.array([s1[c] for c in cols]),
        stage_two=np.array([s2[c] for c in cols]),
    )
    tmp = a.out + ".tmp.npz"
    np.savez_compressed(tmp, **out)
    os.replace(tmp, a.out)
    print("cols", cols)
    print("ec", out["ec"], "weight", out["weight"])
    print("combined score", comb["score"], "stage one", s1["score"], "stage two", s2["score"])


if __name__ == "__main__":
    main()
