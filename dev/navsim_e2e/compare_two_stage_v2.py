"""NAVSIM v2.2's two-stage CSV (``run_pdm_score.py``) against ours (``drivedpo evaluate --two-stage``), same frames.

Both CSVs have NAVSIM's layout: per token ``<metric>_stage_one`` (original frames) or ``<metric>_stage_two``
(synthetic frames) and ``score``, then the rows ``extended_pdm_score_stage_one``, ``_stage_two`` and ``_combined``.
Per token every discrete metric (NC, DAC, DDC, TLC, TTC, LK, HC and the two-frame EC, each 0 / 0.5 / 1) must be
equal; EP within ``--tol-ep``, score and every column of the three summary rows within ``--tol``. Tokens are
matched through ``--token-map`` ({NAVSIM token: our token}, ``make_two_stage_suite_v2.py`` writes it; without it
the identity). Prints the numbers; exit 1 when a token is missing, a discrete metric differs or a difference
exceeds the tolerance.

    python dev/navsim_e2e/compare_two_stage_v2.py --navsim NAVSIM.csv --ours OUT/pdm_scores.csv \\
        [--token-map DATA/token_map.json] [--tol 1e-4]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from typing import Dict, List, Sequence

SUMMARY = ("extended_pdm_score_stage_one", "extended_pdm_score_stage_two", "extended_pdm_score_combined")
DISCRETE = (
    "no_at_fault_collisions",
    "drivable_area_compliance",
    "driving_direction_compliance",
    "traffic_light_compliance",
    "time_to_collision_within_bound",
    "lane_keeping",
    "history_comfort",
    "two_frame_extended_comfort",
)
CONTINUOUS = ("ego_progress",)
SHORT = {
    "no_at_fault_collisions": "NC",
    "drivable_area_compliance": "DAC",
    "driving_direction_compliance": "DDC",
    "traffic_light_compliance": "TLC",
    "time_to_collision_within_bound": "TTC",
    "lane_keeping": "LK",
    "history_comfort": "HC",
    "two_frame_extended_comfort": "EC",
    "ego_progress": "EP",
    "score": "score",
}


def read(path: str) -> Dict[str, Dict[str, str]]:
    with open(path, newline="") as fh:
        return {r["token"]: r for r in csv.DictReader(fh)}


def num(v: str) -> float:
    return float("nan") if v in ("", None) else float(v)


def same(a: float, b: float, tol: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol


def main(argv: Sequence[str] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--navsim", required=True, help="NAVSIM v2.2 run_pdm_score.py's CSV")
    ap.add_argument("--ours", required=True, help="drivedpo evaluate --two-stage's pdm_scores.csv")
    ap.add_argument("--token-map", help="JSON {NAVSIM token: our token}")
    ap.add_argument("--tol", type=float, default=1e-4, help="score and every column of the summary rows")
    ap.add_argument("--tol-ep", type=float, default=None, help="EP per token (default: --tol)")
    ap.add_argument("--show", type=int, default=10, help="differing tokens to list")
    args = ap.parse_args(argv)

    tol_ep = args.tol if args.tol_ep is None else args.tol_ep
    nav, ours = read(args.navsim), read(args.ours)
    tmap = {t: t for t in nav}
    if args.token_map:
        with open(args.token_map) as fh:
            tmap.update(json.load(fh))
    tokens = [t for t in nav if t not in SUMMARY]
    missing = [t for t in tokens if tmap.get(t) not in ours]
    extra = sorted(set(ours) - set(SUMMARY) - {tmap.get(t) for t in tokens})
    cols = [c for c in next(iter(nav.values())) if c.endswith(("_stage_one", "_stage_two"))] + ["score"]
    maxd: Dict[str, float] = {}
    bad: List[str] = []
    n_disc = 0
    for t in tokens:
        if t in missing:
            continue
        a, b = nav[t], ours[tmap[t]]
        if a.get("valid") != b.get("valid"):
            bad.append(f"{t}: valid {a.get('valid')} vs {b.get('valid')}")
        for c in cols:
            x, y = num(a[c]), num(b[c])
            base = c.rsplit("_stage_", 1)[0]
            if math.isnan(x) != math.isnan(y):
                bad.append(f"{t} {c}: {x} vs {y}")
                continue
            if math.isnan(x):
                continue
            d = abs(x - y)
            key = SHORT.get(base, base)
            maxd[key] = max(maxd.get(key, 0.0), d)
            if base in DISCRETE:
                n_disc += 1
                if x != y:
                    bad.append(f"{t} {c}: NAVSIM {x:g} ours {y:g}")
            elif d > (tol_ep if base in CONTINUOUS else args.tol):
                bad.append(f"{t} {c}: NAVSIM {x:.6f} ours {y:.6f} (|diff| {d:.2e})")
    summ = {}
    for s in SUMMARY:
        if s not in nav or s not in ours:
            bad.append(f"{s}: missing")
            continue
        d = max((abs(num(nav[s][c]) - num(ours[s][c])) for c in cols if not math.isnan(num(nav[s][c]))), default=0.0)
        summ[s] = (num(nav[s]["score"]), num(ours[s]["score"]), d)
        if d > args.tol:
            bad.append(f"{s}: max |diff| {d:.2e} over its columns")
    n1 = sum(1 for t in tokens if len(t) == 16)
    print(
        f"compare two-stage: {len(tokens)} NAVSIM tokens ({n1} original, {len(tokens) - n1} synthetic), "
        f"{len(missing)} missing in ours, {len(extra)} extra in ours; {n_disc} discrete values compared; "
        f"{len(bad)} mismatches (tol {args.tol:g}, EP {tol_ep:g})"
    )
    print("max |diff| per metric: " + ", ".join(f"{k} {v:.2g}" for k, v in maxd.items()))
    for s, (x, y, d) in summ.items():
        print(f"{s}: NAVSIM {x:.6f} ours {y:.6f} (max |diff| over the row {d:.2g})")
    for line in bad[: args.show]:
        print("  " + line)
    if len(bad) > args.show:
        print(f"  ... {len(bad) - args.show} more")
    return 1 if (bad or missing) else 0


if __name__ == "__main__":
    sys.exit(main())
