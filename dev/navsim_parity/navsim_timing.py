#!/usr/bin/env python3
"""Time the REAL NAVSIM v1.1 PDM score on one scene.

    python dev/navsim_parity/navsim_timing.py --navsim /work/navsim_ref/navsim \\
        --nuplan /work/navsim_ref/nuplan-devkit --scene tests/fixtures/scenes_json/straight_3lane_lead.json \\
        --candidates /work/shared/data/navtrain_vocab_8192.npy [--sample 100] [--interval 0.1]

1. per candidate: ``pdm_score`` once per candidate (reference + candidate) on ``--sample`` candidates spread
   over the set; the mean time per call is extrapolated to all N (``per_candidate_total_s``).
2. batched: every candidate converted like ``pdm_score`` does (``transform_trajectory`` +
   ``get_trajectory_as_array``), the reference prepended, then ONE ``PDMSimulator.simulate_proposals`` and ONE
   ``PDMScorer.score_proposals`` over all N + 1 proposals. ``batched_s`` is the total of the three stages.
   (These batched scores are not NAVSIM's per-submission scores: EP is normalised over the whole batch.)

Prints one JSON line: {"per_candidate_s", "per_candidate_cpu_s" (CPU seconds: steady under load),
"per_candidate_total_s", "batched_s", "batched_convert_s",
"batched_simulate_s", "batched_score_s", "n", "sample", ...}.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import navsim_from_json as nfj  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--navsim", required=True)
    ap.add_argument("--nuplan", required=True)
    ap.add_argument("--scene", required=True)
    ap.add_argument("--candidates", required=True)
    ap.add_argument("--interval", type=float, default=None, choices=[0.5, 0.1])
    ap.add_argument("--sample", type=int, default=100, help="candidates timed one by one")
    ap.add_argument("--no-batched", action="store_true")
    args = ap.parse_args()

    nfj.setup_reference_paths(args.navsim, args.nuplan)
    import make_fixtures as mf
    from navsim.common.dataclasses import Trajectory
    from navsim.evaluate.pdm_score import get_trajectory_as_array, pdm_score, transform_trajectory

    cands = np.load(args.candidates)
    n = cands.shape[0]
    interval = args.interval or {8: 0.5, 40: 0.1}[cands.shape[1]]
    sampling = mf.candidate_sampling(cands, interval)
    simulator, scorer = mf.build_scoring_objects()

    t = time.perf_counter()
    mc = nfj.build_metric_cache(args.scene)
    build_s = time.perf_counter() - t

    idx = np.unique(np.linspace(0, n - 1, min(args.sample, n)).round().astype(int))
    pdm_score(mc, Trajectory(cands[idx[0]], sampling), simulator.proposal_sampling, simulator, scorer)  # warm-up
    t, c = time.perf_counter(), time.process_time()
    for i in idx:
        pdm_score(mc, Trajectory(cands[i], sampling), simulator.proposal_sampling, simulator, scorer)
    per = (time.perf_counter() - t) / len(idx)
    per_cpu = (time.process_time() - c) / len(idx)

    out = {
        "scene": os.path.basename(args.scene),
        "n": int(n),
        "interval": interval,
        "sample": int(len(idx)),
        "per_candidate_s": per,
        "per_candidate_cpu_s": per_cpu,
        "per_candidate_total_s": per * n,
        "metric_cache_build_s": build_s,
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    if not args.no_batched:
        t0 = time.perf_counter()
        ego = mc.ego_state
        ref_states = get_trajectory_as_array(mc.trajectory, simulator.proposal_sampling, ego.time_point)
        states = [ref_states]
        for i in range(n):
            pred = transform_trajectory(Trajectory(cands[i], sampling), ego)
            states.append(get_trajectory_as_array(pred, simulator.proposal_sampling, ego.time_point))
        states = np.stack(states)
        t1 = time.perf_counter()
        sim = simulator.simulate_proposals(states, ego)
        t2 = time.perf_counter()
        scorer.score_proposals(sim, mc.observation, mc.centerline, mc.route_lane_ids, mc.drivable_area_map)
        t3 = time.perf_counter()
        out.update(
            {
                "batched_s": t3 - t0,
                "batched_convert_s": t1 - t0,
                "batched_simulate_s": t2 - t1,
                "batched_score_s": t3 - t2,
            }
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
