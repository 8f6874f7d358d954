#!/usr/bin/env python3
"""Time the REAL NAVSIM PDM score (v1.1 PDMS, or v2.2 EPDMS with ``--version v2``) on one scene.

    python dev/navsim_parity/navsim_timing.py --navsim NAVSIM_CHECKOUT \\
        --nuplan NUPLAN_CHECKOUT --scene tests/fixtures/scenes_json/straight_3lane_lead.json \\
        --candidates navtrain_vocab_8192.npy [--sample 100] [--interval 0.1] [--version v1.1|v2]

``--version v2`` (a NAVSIM v2.2 checkout; the scene needs its ``navsim_v2`` block): ``pdm_score`` with
``LogReplayTrafficAgents`` and ``human_penalty_filter=True`` (as ``run_pdm_score_one_stage.py`` and
``v2/make_v2_fixtures.py``), one call per candidate; the two-frame EC of the aggregation step is not timed (it
is computed once per row afterwards). The batched mode is v1.1 only.

1. per candidate: ``pdm_score`` once per candidate (reference + candidate) on ``--sample`` candidates spread
   over the set; the mean time per call is extrapolated to all N (``per_candidate_total_s``).
2. batched: every candidate converted like ``pdm_score`` does (``transform_trajectory`` +
   ``get_trajectory_as_array``), the reference prepended, then ONE ``PDMSimulator.simulate_proposals`` and ONE
   ``PDMScorer.score_proposals`` over all N + 1 proposals. ``batched_s`` is the total of the three stages.
   (These batched scores are not NAVSIM's per-submission scores: EP is normalised over the whole batch.)

Prints one JSON line: {"navsim_version", "per_candidate_s", "per_candidate_cpu_s" (CPU seconds: steady under load),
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
    ap.add_argument("--version", default="v1.1", choices=["v1.1", "v2"], help="NAVSIM v1.1 PDMS or v2.2 EPDMS")
    args = ap.parse_args()

    nfj.setup_reference_paths(args.navsim, args.nuplan)
    import make_fixtures as mf
    from navsim.common.dataclasses import Trajectory
    from navsim.evaluate.pdm_score import pdm_score

    cands = np.load(args.candidates)
    n = cands.shape[0]
    interval = args.interval or {8: 0.5, 40: 0.1}[cands.shape[1]]
    sampling = mf.candidate_sampling(cands, interval)

    t = time.perf_counter()
    if args.version == "v2":
        sys.path.insert(0, os.path.join(HERE, "v2"))
        import warnings

        import make_v2_fixtures as mv2
        import navsim_v2_from_json as nv2

        warnings.filterwarnings("ignore")
        mc = nv2.build_metric_cache_v2(args.scene)
        proposal_sampling, simulator, scorer, policy = mv2.build_objects(human_filter=True)
        extra = (policy,)
    else:
        simulator, scorer = mf.build_scoring_objects()
        mc = nfj.build_metric_cache(args.scene)
        proposal_sampling, extra = simulator.proposal_sampling, ()
    build_s = time.perf_counter() - t

    def score_one(i: int) -> None:
        pdm_score(mc, Trajectory(cands[i], sampling), proposal_sampling, simulator, scorer, *extra)

    idx = np.unique(np.linspace(0, n - 1, min(args.sample, n)).round().astype(int))
    score_one(idx[0])  # warm-up
    t, c = time.perf_counter(), time.process_time()
    for i in idx:
        score_one(i)
    per = (time.perf_counter() - t) / len(idx)
    per_cpu = (time.process_time() - c) / len(idx)

    out = {
        "navsim_version": args.version,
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
    if not args.no_batched and args.version == "v1.1":
        from navsim.evaluate.pdm_score import get_trajectory_as_array, transform_trajectory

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
