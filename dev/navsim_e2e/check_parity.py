"""Our per-anchor score cache against NAVSIM's own ``pdm_score`` on sampled anchors (v1.1: PDMS; v2: EPDMS).

``drivedpo cache build --navsim-metric-cache`` scores every anchor with our scorer, starting from NAVSIM's metric
cache. Here that cache was built by NAVSIM's ``run_metric_caching.py`` on a real nuPlan map API (the GPKG of
``drivedpo scenes export-navsim``) rather than on a JSON scene. This script draws ``--sample`` anchors per scene
(seeded), submits each of them alone to NAVSIM's ``pdm_score`` and compares the sub-scores with the cache's. It
prints the largest differences and exits 1 when a discrete metric differs or EP / the score differ by more than
``--tol``.

* ``--navsim-version v1.1`` (default): NAVSIM v1.1's ``PDMSimulator`` / ``PDMScorer`` as in
  ``default_scoring_parameters.yaml`` (40 poses at 0.1 s); NC, DAC, DDC, TTC, C, EP and the PDMS.
* ``--navsim-version v2``: the cache of ``cache build --metric-set v2`` against NAVSIM v2.2's ``pdm_score`` exactly
  as ``run_pdm_score_one_stage.py`` runs it: ``PDMSimulator`` / ``PDMScorer`` with the ``pdm_scorer.yaml`` config
  (``human_penalty_filter`` on), ``LogReplayTrafficAgents`` (``traffic_agents=non_reactive``), 40 poses at 0.1 s;
  the score is NAVSIM's own ``compute_final_scores`` of that script with no previous frame (EC NaN: EC and its
  weight left out, as in every per-anchor cache). NC, DAC, DDC, TLC, EP, TTC, LK, HC and the EPDMS, and how often
  NAVSIM's metric is 0 among the sampled anchors (coverage).

    python dev/navsim_e2e/check_parity.py --metric-cache $NAVSIM_EXP_ROOT/metric_cache_navtrain \\
        --pdms-cache $NAVSIM_EXP_ROOT/drivedpo_pdms_navtrain --anchors $NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy
    python dev/navsim_e2e/check_parity.py --navsim-version v2 --metric-cache $NAVSIM_EXP_ROOT/metric_cache_navtrain \\
        --pdms-cache $NAVSIM_EXP_ROOT/drivedpo_epdms_navtrain --anchors $NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy

NAVSIM (v1.1 or v2.2) and nuPlan must be importable (PYTHONPATH), as for the walk-through (v2.2 also hydra). The
metric-cache files are NAVSIM's pickles, written by the walk-through's step 1, and are read through NAVSIM's
``MetricCacheLoader``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Callable, Dict, Sequence

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from navsim_drivedpo.scoring.metric_sets import V1_1, V2  # noqa: E402

# (our cache's key, NAVSIM's PDMResults field / v2.2 score-row column): the metric sets' names
# (scoring/metric_sets.py), v1.1 in the order this check has always printed them
METRICS = {
    "v1.1": tuple((m, V1_1.navsim_names[m]) for m in ("nc", "dac", "ddc", "ttc", "c", "ep")) + (("pdms", "score"),),
    "v2": tuple((m, V2.navsim_names[m]) for m in V2.names) + (("epdms", "score"),),
}
SAMPLE = {"v1.1": 64, "v2": 32}  # default anchors per scene
STORED_EP = {"v1.1": "1/65535", "v2": "1/32767"}  # the cache's EP quantum (for --help)


def scorer_parts():
    """(proposal sampling, simulator, scorer, traffic policy) as run_pdm_score_one_stage.py's default config: the
    one construction of the v2 parity tools (dev/navsim_parity/v2/make_v2_fixtures.build_objects), human filter on."""
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "navsim_parity", "v2"))
    import make_v2_fixtures

    return make_v2_fixtures.build_objects(True)


def navsim_scorer(version: str) -> Callable:
    """``score(metric_cache, trajectory) -> {NAVSIM field: value}`` with NAVSIM ``version``'s own code."""
    from navsim.evaluate.pdm_score import pdm_score
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    fields = [f for _, f in METRICS[version]]
    if version == "v1.1":
        from navsim.planning.simulation.planner.pdm_planner.scoring.pdm_scorer import PDMScorer, PDMScorerConfig
        from navsim.planning.simulation.planner.pdm_planner.simulation.pdm_simulator import PDMSimulator

        proposal = TrajectorySampling(num_poses=40, interval_length=0.1)
        simulator, scorer = PDMSimulator(proposal), PDMScorer(proposal, PDMScorerConfig())

        def score(mc, trajectory) -> Dict[str, float]:
            res = pdm_score(mc, trajectory, proposal, simulator, scorer)
            return {f: float(getattr(res, f)) for f in fields}

        return score
    import pandas as pd
    from navsim.planning.script.run_pdm_score_one_stage import compute_final_scores

    proposal, simulator, scorer, policy = scorer_parts()

    def score_v2(mc, trajectory) -> Dict[str, float]:
        row, _ = pdm_score(mc, trajectory, proposal, simulator, scorer, policy)
        row = row.copy()
        row["two_frame_extended_comfort"] = np.nan  # no previous frame: compute_final_scores drops EC
        row = compute_final_scores(pd.DataFrame(row)).iloc[0]
        return {f: float(row[f]) for f in fields}

    return score_v2


def main(argv: Sequence[str] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--navsim-version", choices=tuple(METRICS), default="v1.1")
    ap.add_argument("--metric-cache", required=True)
    ap.add_argument("--pdms-cache", required=True)
    ap.add_argument("--anchors", required=True)
    ap.add_argument("--sample", type=int, help=f"anchors per scene (default {SAMPLE['v1.1']}, v2: {SAMPLE['v2']})")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--tol",
        type=float,
        default=1e-4,
        help=f"EP / score tolerance (the cache stores EP at {STORED_EP['v1.1']}, v2: {STORED_EP['v2']})",
    )
    args = ap.parse_args(argv)
    version = args.navsim_version
    metrics, sample = METRICS[version], SAMPLE[version] if args.sample is None else args.sample
    v2 = version == "v2"

    from navsim.common.dataclasses import Trajectory
    from navsim.common.dataloader import MetricCacheLoader
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    from navsim_drivedpo.caches import PDMSCache

    anchors = np.load(args.anchors)
    sampling = TrajectorySampling(num_poses=anchors.shape[1], interval_length=4.0 / anchors.shape[1])
    score = navsim_scorer(version)
    loader = MetricCacheLoader(Path(args.metric_cache))
    cache = PDMSCache(args.pdms_cache)
    if v2 and cache.metric_set != "v2":
        print(f"{args.pdms_cache}: metric set {cache.metric_set}, expected v2 (cache build --metric-set v2)")
        return 2
    rng = np.random.default_rng(args.seed)
    worst = {m: 0.0 for m, _ in metrics}
    zeros = {m: 0 for m, _ in metrics}  # how often NAVSIM's metric is 0 among the sampled anchors (coverage)
    mismatches = 0
    calls = 0
    t0 = time.time()
    for token in sorted(loader.tokens):
        mc = loader.get_from_token(token)
        ours = cache.get(token)
        idx = np.sort(rng.choice(len(anchors), size=min(sample, len(anchors)), replace=False))
        for i in idx:
            row = score(mc, Trajectory(anchors[i].astype(np.float32), sampling))
            calls += 1
            for m, field in metrics:
                theirs = row[field]
                zeros[m] += theirs == 0.0
                d = abs(theirs - float(ours[m][i]))
                worst[m] = max(worst[m], d)
                if d > (args.tol if m in ("ep", V1_1.score_name, V2.score_name) else 1e-9):
                    mismatches += 1
                    print(f"  {token} anchor {i} {m}: NAVSIM {theirs:.6f} ours {float(ours[m][i]):.6f}")
    dt = time.time() - t0
    label, navsim = ("parity v2", "NAVSIM v2.2") if v2 else ("parity", "NAVSIM")
    print(
        f"{label}: {len(loader.tokens)} scenes x {sample} anchors = {calls} {navsim} pdm_score calls "
        f"({dt:.0f} s): {mismatches} mismatches; max |diff| " + ", ".join(f"{m} {worst[m]:.2g}" for m, _ in metrics)
    )
    if v2:
        print(
            "parity v2 coverage (NAVSIM metric = 0 among the sampled anchors): "
            + ", ".join(f"{m} {zeros[m]}" for m, _ in metrics)
        )
    return 1 if mismatches else 0


if __name__ == "__main__":
    sys.exit(main())
