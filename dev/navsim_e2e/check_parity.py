"""Our per-anchor PDMS cache against NAVSIM v1.1's own ``pdm_score``, on the walk-through's metric cache.

``drivedpo cache build --navsim-metric-cache`` scores every anchor with our scorer, starting from NAVSIM's metric
cache. Here that cache was built on a real nuPlan map API (the GPKG of make_dataset.py) rather than on a JSON
scene. This script draws ``--sample`` anchors per scene (seeded). It submits each of them alone to NAVSIM's
``pdm_score`` (``PDMSimulator`` / ``PDMScorer`` as in ``default_scoring_parameters.yaml``: 40 poses at 0.1 s)
and compares the sub-scores with the cache's. It prints the largest differences and exits 1 when a discrete
metric differs or EP / PDMS differ by more than ``--tol``.

    python dev/navsim_e2e/check_parity.py --metric-cache $NAVSIM_EXP_ROOT/metric_cache_navtrain \\
        --pdms-cache $NAVSIM_EXP_ROOT/drivedpo_pdms_navtrain --anchors $NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy

NAVSIM and nuPlan must be importable (PYTHONPATH), as for the walk-through. The metric-cache files are
NAVSIM's pickles, written by this machine's run of step 1, and are read through NAVSIM's ``MetricCacheLoader``.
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

# (our cache's key, NAVSIM's PDMResults field)
METRICS = (
    ("nc", "no_at_fault_collisions"),
    ("dac", "drivable_area_compliance"),
    ("ddc", "driving_direction_compliance"),
    ("ttc", "time_to_collision_within_bound"),
    ("c", "comfort"),
    ("ep", "ego_progress"),
    ("pdms", "score"),
)


def main(argv: Sequence[str] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--metric-cache", required=True)
    ap.add_argument("--pdms-cache", required=True)
    ap.add_argument("--anchors", required=True)
    ap.add_argument("--sample", type=int, default=64, help="anchors per scene")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tol", type=float, default=1e-4, help="EP / PDMS tolerance (the cache stores EP at 1/65535)")
    args = ap.parse_args(argv)

    from navsim.common.dataclasses import Trajectory
    from navsim.common.dataloader import MetricCacheLoader
    from navsim.evaluate.pdm_score import pdm_score
    from navsim.planning.simulation.planner.pdm_planner.scoring.pdm_scorer import PDMScorer, PDMScorerConfig
    from navsim.planning.simulation.planner.pdm_planner.simulation.pdm_simulator import PDMSimulator
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    from navsim_drivedpo.caches import PDMSCache

    anchors = np.load(args.anchors)
    sampling = TrajectorySampling(num_poses=anchors.shape[1], interval_length=4.0 / anchors.shape[1])
    proposal = TrajectorySampling(num_poses=40, interval_length=0.1)
    simulator, scorer = PDMSimulator(proposal), PDMScorer(proposal, PDMScorerConfig())
    loader = MetricCacheLoader(Path(args.metric_cache))
    cache = PDMSCache(args.pdms_cache)
    rng = np.random.default_rng(args.seed)
    worst = {m: 0.0 for m, _ in METRICS}
    mismatches = 0
    calls = 0
    t0 = time.time()
    for token in sorted(loader.tokens):
        mc = loader.get_from_token(token)
        ours = cache.get(token)
        idx = np.sort(rng.choice(len(anchors), size=min(args.sample, len(anchors)), replace=False))
        for i in idx:
            res = pdm_score(mc, Trajectory(anchors[i].astype(np.float32), sampling), proposal, simulator, scorer)
            calls += 1
            for m, field in METRICS:
                d = abs(float(getattr(res, field)) - float(ours[m][i]))
                worst[m] = max(worst[m], d)
                if d > (args.tol if m in ("ep", "pdms") else 1e-9):
                    mismatches += 1
                    print(f"  {token} anchor {i} {m}: NAVSIM {getattr(res, field):.6f} ours {ours[m][i]:.6f}")
    dt = time.time() - t0
    print(
        f"parity: {len(loader.tokens)} scenes x {args.sample} anchors = {calls} NAVSIM pdm_score calls "
        f"({dt:.0f} s): {mismatches} mismatches; max |diff| " + ", ".join(f"{m} {worst[m]:.2g}" for m, _ in METRICS)
    )
    return 1 if mismatches else 0


if __name__ == "__main__":
    sys.exit(main())
