"""The agent's EPDMS from NAVSIM v2.2's ``run_pdm_score_one_stage.py`` CSV against our per-anchor EPDMS cache.

With ``agent.trajectory_sampling=null`` the DriveDPO agent submits the selected anchor's own 40 poses at 0.1 s, so
each trajectory it produced is one row of the vocabulary, and our cache (``drivedpo cache build --metric-set v2`` on
the same NAVSIM v2 metric cache) holds its sub-scores. This script reads the trajectories the agent produced from a
submission pickle of ``run_create_submission_pickle.py`` (same agent, checkpoint and sampling, so the same
trajectories), finds each one's anchor (exact match of the float32 poses), and compares NC, DAC, DDC, TLC, EP, TTC,
LK, HC with NAVSIM's CSV row of the token. The score: where NAVSIM's EC is NaN (no previous frame) the CSV's score
is the one-stage EPDMS, compared with the cache's directly; where the token has a previous frame NAVSIM adds its
two-frame extended comfort (weight 2, a property of two frames, not in a per-anchor cache), so the cache's metrics
are combined with NAVSIM's EC the way ``compute_final_scores`` does and then compared. Exit 1 when a discrete
metric differs, EP / score differ by more than ``--tol``, or a trajectory is not an anchor.

    python dev/navsim_e2e/compare_csv_v2.py --csv $NAVSIM_EXP_ROOT/drivedpo_eval_40/<date>/<time>.csv \\
        --submission $NAVSIM_EXP_ROOT/drivedpo_submission_40/<date>/submission.pkl \\
        --pdms-cache $NAVSIM_EXP_ROOT/drivedpo_epdms_navtest --anchors $NAVSIM_EXP_ROOT/navtrain_vocab_8192.npy
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import pickle
import sys
from typing import Sequence

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from navsim_drivedpo.scoring.metric_sets import V2  # noqa: E402

# (our cache's key, NAVSIM v2.2's CSV column): the v2 metric set's names (scoring/metric_sets.py)
METRICS = tuple((m, V2.navsim_names[m]) for m in V2.names)


def score_with_ec(m, ec: float) -> float:
    """NAVSIM v2.2's final score of one row (compute_final_scores): the one-stage EPDMS of the v2 metric set, with
    EC and its weight (2) added to the weighted average when EC is known (not NaN)."""
    prod = 1.0
    for k in V2.multipliers:
        prod = prod * m[k]
    num, den = 0.0, V2.total_weight
    for k, w in V2.weights.items():
        num = num + m[k] * w
    if not math.isnan(ec):
        num, den = num + ec * V2.optional_weights["ec"], den + V2.optional_weights["ec"]
    return prod * num / den


def main(argv: Sequence[str] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--csv", required=True, help="run_pdm_score_one_stage.py's CSV (agent.trajectory_sampling=null)")
    ap.add_argument("--submission", required=True, help="run_create_submission_pickle.py's pickle, same agent")
    ap.add_argument("--pdms-cache", required=True, help="our v2 cache of the same metric cache")
    ap.add_argument("--anchors", required=True)
    ap.add_argument("--tol", type=float, default=1e-4)
    args = ap.parse_args(argv)

    from navsim_drivedpo.caches import PDMSCache

    anchors = np.load(args.anchors).astype(np.float32)
    cache = PDMSCache(args.pdms_cache)
    with open(args.submission, "rb") as fh:
        sub = pickle.load(fh)
    preds = sub["first_stage_predictions"][0]
    rows = {r["token"]: r for r in csv.DictReader(open(args.csv)) if r["token"] != "average_all_frames"}
    flat = anchors.reshape(len(anchors), -1)
    bad, worst, n_ec = 0, {m: 0.0 for m, _ in METRICS + (("score", ""),)}, 0
    print(f"{'token':18s} anchor  EC    NAVSIM score  ours     " + " ".join(m.upper() for m, _ in METRICS))
    for token in sorted(rows):
        row = rows[token]
        poses = np.asarray(preds[token].poses, np.float32).reshape(-1)
        hit = np.flatnonzero(np.all(flat == poses, axis=1)) if poses.size == flat.shape[1] else []
        if len(hit) == 0:
            print(f"{token}: the submitted trajectory is not an anchor (agent.trajectory_sampling=null?)")
            bad += 1
            continue
        i = int(hit[0])
        s = cache.get(token)
        ours = {m: float(s[m][i]) for m, _ in METRICS}
        ec = (
            float(row["two_frame_extended_comfort"]) if row["two_frame_extended_comfort"] not in ("", "nan") else np.nan
        )
        n_ec += not math.isnan(ec)
        theirs_score, ours_score = float(row["score"]), score_with_ec(ours, ec)
        diffs = {m: abs(float(row[f]) - ours[m]) for m, f in METRICS}
        diffs["score"] = abs(theirs_score - ours_score)
        for m, d in diffs.items():
            worst[m] = max(worst[m], d)
            bad += d > (args.tol if m in ("ep", "score") else 1e-9)
        flags = " ".join("=" if diffs[m] <= (args.tol if m == "ep" else 1e-9) else "X" for m, _ in METRICS)
        print(f"{token:18s} {i:6d}  {ec:4.2f}  {theirs_score:.6f}      {ours_score:.6f} {flags}")
    print(
        f"compare v2: {len(rows)} tokens ({n_ec} with NAVSIM's EC): {bad} mismatches; max |diff| "
        + ", ".join(f"{m} {v:.2g}" for m, v in worst.items())
    )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
