"""Parity of ``integrations.navsim_adapter`` on NAVSIM **v2.2** metric caches: cache -> MetricScene -> our EPDMS.

For every JSON scene of the v2 fixtures (``tests/fixtures/navsim_v2/scenes``) this builds the real NAVSIM v2.2
``MetricCache`` (``../v2/navsim_v2_from_json.py``), writes it and reads it back as NAVSIM does (lzma + pickle,
``metric_cache.pkl``), converts it with our adapter (``load_metric_cache``), scores the fixture candidates with
``scoring.v2.score_candidates_v2`` and compares with the numbers NAVSIM's own ``pdm_score`` gave on the same
cache (``tests/fixtures/navsim_v2/edge/<scene>.npz``). A metric cache holds no previous frame, so EC is not
compared and the score is compared with NAVSIM's one-stage score without EC (recomputed from its metrics with the
14 weights). Exit 0 when every discrete metric is equal on every candidate and |dEP|, |dEPDMS| <= 1e-9.

    $REF_V2/venv/bin/python dev/navsim_parity/v2_adapter/check_v2_adapter.py \\
        --navsim $REF_V2/navsim --nuplan $REF_V2/nuplan-devkit
"""

from __future__ import annotations

import argparse
import glob
import lzma
import os
import pickle
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(os.path.dirname(HERE)))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "v2"))
sys.path.insert(0, REPO)

import navsim_v2_from_json as nv2  # noqa: E402

DISCRETE = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc")


def one_stage(d):
    prod = d["nc"] * d["dac"] * d["tlc"] * d["ddc"]
    return prod * (5 * d["ep"] + 5 * d["ttc"] + 2 * d["lk"] + 2 * d["hc"]) / 14


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--navsim", required=True)
    ap.add_argument("--nuplan", required=True)
    ap.add_argument("--fixtures", default=os.path.join(REPO, "tests", "fixtures", "navsim_v2"))
    a = ap.parse_args()
    nv2.setup_reference_paths(a.navsim, a.nuplan)
    from navsim_drivedpo.integrations.navsim_adapter import load_metric_cache
    from navsim_drivedpo.scoring.v2 import score_candidates_v2

    worst = {"ep": 0.0, "score": 0.0}
    mismatches = 0
    scenes = sorted(glob.glob(os.path.join(a.fixtures, "scenes", "*.json")))
    tmp = tempfile.mkdtemp()
    for path in scenes:
        name = os.path.splitext(os.path.basename(path))[0]
        fx = os.path.join(a.fixtures, "edge", name + ".npz")
        if not os.path.exists(fx):
            continue
        ref = dict(np.load(fx))
        mc = nv2.build_metric_cache_v2(path)
        out = os.path.join(tmp, "log", "unknown", name, "metric_cache.pkl")
        os.makedirs(os.path.dirname(out), exist_ok=True)
        with lzma.open(out, "wb") as fh:
            pickle.dump(mc, fh, protocol=pickle.HIGHEST_PROTOCOL)
        scene = load_metric_cache(out)
        ok = ref["valid"].astype(bool)
        res = score_candidates_v2(scene, ref["candidates"], float(ref["interval"]) if "interval" in ref else 0.5)
        bad = []
        for m in DISCRETE:
            diff = ok & (getattr(res, m) != ref[m])
            if diff.any():
                bad.append(f"{m}@{np.flatnonzero(diff)[:5].tolist()}")
        d_ep = float(np.max(np.abs(res.ep[ok] - ref["ep"][ok]), initial=0.0))
        ours = one_stage({m: getattr(res, m) for m in DISCRETE + ("ep",)})
        d_s = float(np.max(np.abs(ours[ok] - one_stage(ref)[ok]), initial=0.0))
        worst["ep"], worst["score"] = max(worst["ep"], d_ep), max(worst["score"], d_s)
        mismatches += bool(bad) or d_ep > 1e-9 or d_s > 1e-9
        flag = "OK " if not bad and d_ep <= 1e-9 and d_s <= 1e-9 else "BAD"
        print(f"{flag} {name:<40} {int(ok.sum()):>3} candidates  dEP {d_ep:.1e}  dEPDMS {d_s:.1e}  {' '.join(bad)}")
    print(
        f"{len(scenes)} scenes, {mismatches} with differences; max |dEP| {worst['ep']:.1e}, "
        f"max |dEPDMS| {worst['score']:.1e}"
    )
    return 1 if mismatches else 0


if __name__ == "__main__":
    sys.exit(main())
