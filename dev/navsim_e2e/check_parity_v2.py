"""Our per-anchor EPDMS cache (``--metric-set v2``) against NAVSIM v2.2's own ``pdm_score``, on the v2 walk-through.

``drivedpo cache build --navsim-metric-cache ... --metric-set v2`` scores every anchor with our EPDMS scorer,
starting from a NAVSIM v2.2 metric cache. Here that cache was written by NAVSIM v2.2's ``run_metric_caching.py``
on the tiny dataset of ``make_dataset.py --navsim-version v2`` (a real nuPlan map API on the GPKG, traffic lights
from the logs). This script draws ``--sample`` anchors per scene (seeded) and submits each alone to NAVSIM's
``pdm_score`` exactly as ``run_pdm_score_one_stage.py`` runs it: ``PDMSimulator`` / ``PDMScorer`` with the
``pdm_scorer.yaml`` config (``human_penalty_filter`` on), ``LogReplayTrafficAgents`` (``traffic_agents=
non_reactive``), 40 poses at 0.1 s; the score is NAVSIM's own ``compute_final_scores`` of that script with no
previous frame (EC NaN: EC and its weight left out, as in every per-anchor cache). It compares NC, DAC, DDC, TLC,
EP, TTC, LK, HC and the score with the cache's, prints the largest differences and exits 1 when a discrete metric
differs or EP / EPDMS differ by more than ``--tol``.

    python dev/navsim_e2e/check_parity_v2.py --metric-cache $NAVSIM_EXP_ROOT/metric_cache_navtrain \\
        --pdms-cache $NAVSIM_EXP_ROOT/drivedpo_epdms_navtrain --anchors $NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy

NAVSIM v2.2, nuPlan and hydra must be importable (PYTHONPATH), as for the walk-through.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from navsim_drivedpo.scoring.metric_sets import V2  # noqa: E402

# (our cache's key, NAVSIM v2.2's score-row column): the v2 metric set's names (scoring/metric_sets.py)
METRICS = tuple((m, V2.navsim_names[m]) for m in V2.names) + (("epdms", "score"),)


def scorer_parts():
    """(proposal sampling, simulator, scorer, traffic policy) as run_pdm_score_one_stage.py's default config: the
    one construction of the v2 parity tools (dev/navsim_parity/v2/make_v2_fixtures.build_objects), human filter on."""
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "navsim_parity", "v2"))
    import make_v2_fixtures

    return make_v2_fixtures.build_objects(True)


def main(argv: Sequence[str] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--metric-cache", required=True)
    ap.add_argument("--pdms-cache", required=True)
    ap.add_argument("--anchors", required=True)
    ap.add_argument("--sample", type=int, default=32, help="anchors per scene")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tol", type=float, default=1e-4, help="EP / EPDMS tolerance (the cache stores EP at 1/32767)")
    args = ap.parse_args(argv)

    import pandas as pd
    from navsim.common.dataclasses import Trajectory
    from navsim.common.dataloader import MetricCacheLoader
    from navsim.evaluate.pdm_score import pdm_score
    from navsim.planning.script.run_pdm_score_one_stage import compute_final_scores
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    from navsim_drivedpo.caches import PDMSCache

    anchors = np.load(args.anchors)
    sampling = TrajectorySampling(num_poses=anchors.shape[1], interval_length=4.0 / anchors.shape[1])
    proposal, simulator, scorer, policy = scorer_parts()
    loader = MetricCacheLoader(Path(args.metric_cache))
    cache = PDMSCache(args.pdms_cache)
    if cache.metric_set != "v2":
        print(f"{args.pdms_cache}: metric set {cache.metric_set}, expected v2 (cache build --metric-set v2)")
        return 2
    rng = np.random.default_rng(args.seed)
    worst = {m: 0.0 for m, _ in METRICS}
    zeros = {m: 0 for m, _ in METRICS}  # how often NAVSIM's metric is 0 among the sampled anchors (coverage)
    mismatches = 0
    calls = 0
    t0 = time.time()
    for token in sorted(loader.tokens):
        mc = loader.get_from_token(token)
        ours = cache.get(token)
        idx = np.sort(rng.choice(len(anchors), size=min(args.sample, len(anchors)), replace=False))
        for i in idx:
            row, _ = pdm_score(
                mc, Trajectory(anchors[i].astype(np.float32), sampling), proposal, simulator, scorer, policy
            )
            row = row.copy()
            row["two_frame_extended_comfort"] = np.nan  # no previous frame: compute_final_scores drops EC
            row = compute_final_scores(pd.DataFrame(row)).iloc[0]
            calls += 1
            for m, field in METRICS:
                theirs = float(row[field])
                zeros[m] += theirs == 0.0
                d = abs(theirs - float(ours[m][i]))
                worst[m] = max(worst[m], d)
                if d > (args.tol if m in ("ep", "epdms") else 1e-9):
                    mismatches += 1
                    print(f"  {token} anchor {i} {m}: NAVSIM {theirs:.6f} ours {float(ours[m][i]):.6f}")
    dt = time.time() - t0
    print(
        f"parity v2: {len(loader.tokens)} scenes x {args.sample} anchors = {calls} NAVSIM v2.2 pdm_score calls "
        f"({dt:.0f} s): {mismatches} mismatches; max |diff| " + ", ".join(f"{m} {worst[m]:.2g}" for m, _ in METRICS)
    )
    print(
        "parity v2 coverage (NAVSIM metric = 0 among the sampled anchors): "
        + ", ".join(f"{m} {zeros[m]}" for m, _ in METRICS)
    )
    return 1 if mismatches else 0


if __name__ == "__main__":
    sys.exit(main())
