#!/usr/bin/env python3
"""Golden fixture of NAVSIM v2.2's two-stage aggregation (``run_pdm_score.py`` after scoring).

Builds seeded random per-frame rows (metrics from their value sets, smooth simulated state series, endpoints,
start points, times 0.5 s apart) for several (now, previous) original pairs with second-stage pairs, runs
NAVSIM's own ``create_scene_aggregators`` (SceneAggregator: EC of every pair, Gaussian weights),
``compute_final_scores`` and ``calculate_individual_mapping_scores`` from ``run_pdm_score.py`` (needs hydra-core,
omegaconf, pytorch_lightning in the reference env for the import), and writes inputs and outputs to an npz.

    python dev/navsim_parity/v2/make_two_stage_fixture.py --navsim $REF_V2/navsim \\
        --nuplan $REF_V2/nuplan-devkit --out tests/fixtures/navsim_v2/two_stage.npz
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import navsim_v2_from_json as nv2  # noqa: E402
from make_v2_fixtures import METRICS as COLS  # noqa: E402  (our key -> NAVSIM v2.2's score-row column)


def _states(rng, base=None, noise=0.0):
    t = np.arange(41) * 0.1
    s = np.zeros((41, 11))
    if base is None:
        v0, a = rng.uniform(2, 12), rng.uniform(-1.5, 1.5)
        yaw = rng.uniform(-0.2, 0.2)
        s[:, 2] = yaw * t + rng.uniform(-3, 3)
        s[:, 3] = v0 + a * t
        s[:, 5] = a + 0.3 * np.sin(rng.uniform(0.5, 2.0) * t)
        s[:, 9] = yaw
        s[:, 0] = rng.uniform(-50, 50) + np.cumsum(s[:, 3] * 0.1 * np.cos(s[:, 2]))
        s[:, 1] = rng.uniform(-50, 50) + np.cumsum(s[:, 3] * 0.1 * np.sin(s[:, 2]))
        return s
    s[:] = base
    s[:, 5] += noise * rng.normal(size=41).cumsum() * 0.3
    s[:, 2] += noise * 0.02 * rng.normal(size=41).cumsum()
    return s


def build(seed: int = 7, n_pairs: int = 4, n_second: int = 3):
    rng = np.random.default_rng(seed)
    frames, mappings = {}, {}
    t0 = 1630000000123456

    def frame(tok, time_us, states, start):
        m = {k: float(rng.choice([0.0, 0.5, 1.0] if k in ("nc", "ddc") else [0.0, 1.0], p=None)) for k in COLS}
        for k in ("nc", "dac", "ddc", "tlc"):
            if rng.uniform() < 0.75:
                m[k] = 1.0
        m["ep"] = float(rng.uniform())
        end = start + rng.normal(0, 3, 2) + np.array([20.0, 0.0])
        frames[tok] = dict(metrics=m, states=states, time_us=int(time_us), endpoint=end, start_point=np.asarray(start))

    for p in range(n_pairs):
        t_now = t0 + p * 10_000_000
        now_states = _states(rng)
        prev_states = np.zeros_like(now_states)
        prev_states[5:] = now_states[:36]
        prev_states[:5] = now_states[0]
        prev_states = _states(rng, prev_states, noise=rng.uniform(0.0, 0.5))
        start = now_states[0, :2]
        frame(f"o{p}_now", t_now, now_states, start)
        frame(f"o{p}_prev", t_now - 500000, prev_states, start - np.array([5.0, 0.0]))
        second = []
        for k in range(n_second):
            s_now = _states(rng)
            s_prev = np.zeros_like(s_now)
            s_prev[5:] = s_now[:36]
            s_prev[:5] = s_now[0]
            s_prev = _states(rng, s_prev, noise=rng.uniform(0.0, 0.5))
            base_now = frames[f"o{p}_now"]["endpoint"] + rng.normal(0, 0.6, 2)
            base_prev = frames[f"o{p}_prev"]["endpoint"] + rng.normal(0, 0.6, 2)
            frame(f"s{p}_{k}_now", t_now + 4_000_000, s_now, base_now)
            frame(f"s{p}_{k}_prev", t_now + 3_500000, s_prev, base_prev)
            second.append((f"s{p}_{k}_now", f"s{p}_{k}_prev"))
        mappings[(f"o{p}_now", f"o{p}_prev")] = second
    return frames, mappings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--navsim", required=True)
    ap.add_argument("--nuplan", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    nv2.setup_reference_paths(a.navsim, a.nuplan)
    import warnings

    warnings.filterwarnings("ignore")
    import pandas as pd
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
    from navsim.planning.script.run_pdm_score import (
        calculate_individual_mapping_scores,
        compute_final_scores,
        create_scene_aggregators,
    )

    frames, mappings = build(a.seed)
    tokens = list(frames)
    rows = []
    for tok in tokens:
        f = frames[tok]
        m = f["metrics"]
        wm = np.array([m["ep"], m["ttc"], m["lk"], m["hc"], 0.0])
        row = {v: m[k] for k, v in COLS.items()}
        row.update(
            token=tok,
            valid=True,
            multiplicative_metrics_prod=m["nc"] * m["dac"] * m["tlc"] * m["ddc"],
            weighted_metrics=wm,
            weighted_metrics_array=np.array([5.0, 5.0, 2.0, 2.0, 2.0]),
            pdm_score=np.nan,
            start_time=f["time_us"] * 1e-6,
            endpoint_x=f["endpoint"][0],
            endpoint_y=f["endpoint"][1],
            start_point_x=f["start_point"][0],
            start_point_y=f["start_point"][1],
            ego_simulated_states=f["states"],
        )
        rows.append(row)
    df = pd.DataFrame(rows)
    df = create_scene_aggregators(mappings, df, TrajectorySampling(num_poses=40, interval_length=0.1))
    df = compute_final_scores(df)
    score_cols = list(COLS.values()) + ["two_frame_extended_comfort", "score"]
    combined, stage1, stage2 = calculate_individual_mapping_scores(df[score_cols + ["token", "weight"]], mappings)
    df = df.set_index("token")
    out = {
        "tokens": np.array(tokens),
        "metrics": np.array([[frames[t]["metrics"][k] for k in COLS] for t in tokens]),
        "states": np.stack([frames[t]["states"] for t in tokens]),
        "time_us": np.array([frames[t]["time_us"] for t in tokens], dtype=np.int64),
        "endpoint": np.stack([frames[t]["endpoint"] for t in tokens]),
        "start_point": np.stack([frames[t]["start_point"] for t in tokens]),
        "mapping_now": np.array([k[0] for k in mappings]),
        "mapping_prev": np.array([k[1] for k in mappings]),
        "second_now": np.array([[p[0] for p in v] for v in mappings.values()]),
        "second_prev": np.array([[p[1] for p in v] for v in mappings.values()]),
        "ec": df.loc[tokens, "two_frame_extended_comfort"].to_numpy(dtype=np.float64),
        "weight": df.loc[tokens, "weight"].to_numpy(dtype=np.float64),
        "score": df.loc[tokens, "score"].to_numpy(dtype=np.float64),
        "summary_columns": np.array(score_cols),
        "combined": combined[score_cols].to_numpy(dtype=np.float64),
        "stage_one": stage1[score_cols].to_numpy(dtype=np.float64),
        "stage_two": stage2[score_cols].to_numpy(dtype=np.float64),
    }
    tmp = a.out + ".tmp.npz"
    np.savez_compressed(tmp, **out)
    os.replace(tmp, a.out)
    print("ec", out["ec"], "\nweights", out["weight"].round(4), "\ncombined score", out["combined"][-1])


if __name__ == "__main__":
    main()
